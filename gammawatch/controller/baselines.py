"""The controllers the paper compares against (Section 5).

* gradient ascent of J (Sugimoto et al. 2015): ``u_i = κ ∂J/∂p_i``;
* Santos et al. 2019, minimum-energy centroid tracking: ``min ‖u‖²`` s.t. ``ḣ_i ≥ −α h_i``
  with ``h_i = −‖p_i − c_i‖²`` and ``c_i`` the φ-weighted centroid of drone i's Voronoi cell
  ``V_i`` in Q, as Santos et al. define it. The derivative of ``c_i`` in ``p_i`` is a finite
  difference, as the paper computed it.

The paper restricted Santos et al. to r-limited cells ``S_i = B_i ∩ V_i`` (Section 5). From
the figures' φ ≡ 0 that controller never moves: φ only decays on ``∪ S_i`` (eq. 6), so
``S_i`` carries no mass, ``c_i = p_i`` and ``u_i = 0`` for good; from a uniform φ > 0 only a
disk cut by a neighbour or by the edge of Q puts the centroid off the drone. It is kept
(``R=...``) to reproduce that; ``python -m gammawatch.sitl paper`` flies the Voronoi cell.
"""

from __future__ import annotations

import numpy as np

from ..cells import CellIntegrals
from ..certificate import dJ_dp
from ..field import Field
from ..params import SearchParams
from .qp import TaskRow


def gradient(cell: CellIntegrals, search: SearchParams, kappa: float = 5.0) -> np.ndarray:
    """``u_i = κ ∂J/∂p_i``."""
    return kappa * dJ_dp(cell, search)


def voronoi_cells(
    field: Field,
    probes: np.ndarray,
    neighbours: np.ndarray,
    *,
    ties: np.ndarray | None = None,
    R: float | None = None,
) -> np.ndarray:
    """Masks over the grid, ``(k, ny, nx)``, of the drone's cell with the drone at each probe.

    ``V = {q ∈ Q : ‖q − P‖ ≤ ‖q − p_j‖ ∀j}`` for a drone at ``P`` (a row of ``probes``,
    ``(k, 2)``) against the fixed ``neighbours`` (``(m, 2)``). Santos et al.'s cell has no
    radius, so it is computed on the whole grid; ``R`` intersects it with ``B(P, R)``, the
    paper's r-limited ``S_i``. ``ties[j]``: cells equidistant from ``P`` and neighbour j are
    j's, so that a team's cells are a partition (as in ``cells.cell_integrals``).
    """
    probes = np.asarray(probes, dtype=float).reshape(-1, 2)
    neighbours = np.asarray(neighbours, dtype=float).reshape(-1, 2)
    ties = np.zeros(len(neighbours), dtype=bool) if ties is None else np.asarray(ties, dtype=bool)
    dx = field.xs()[None, :] - probes[:, :1]  # (k, nx): q_x − P_x
    dy = field.ys()[None, :] - probes[:, 1:]  # (k, ny)
    inside = np.ones((len(probes), field.ny, field.nx), dtype=bool)
    if R is not None:
        inside &= dx[:, None, :] ** 2 + dy[:, :, None] ** 2 <= R * R
    for p_j, neighbour_wins in zip(neighbours, ties, strict=True):
        # ‖q − P‖ ≤ ‖q − p_j‖ ⟺ (q − P)·a ≤ ‖a‖²/2 with a = p_j − P
        a = p_j - probes  # (k, 2)
        half = 0.5 * (a * a).sum(axis=1)[:, None, None]
        along = dy[:, :, None] * a[:, 1, None, None] + dx[:, None, :] * a[:, 0, None, None]
        inside &= (along < half) if neighbour_wins else (along <= half)
    return inside


def mass_first(field: Field, density: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``mass(V) = ∫_V density dq`` (``(k,)``) and ``∫_V q density dq`` (``(k, 2)``) per cell."""
    w = density * cells  # (k, ny, nx)
    cols, rows = w.sum(axis=1), w.sum(axis=2)  # (k, nx), (k, ny)
    A = field.cell_area
    return cols.sum(axis=1) * A, np.stack([cols @ field.xs(), rows @ field.ys()], axis=1) * A


def centroid(mass: np.ndarray, first: np.ndarray, probes: np.ndarray) -> np.ndarray:
    """``cent(V) = ∫_V q φ dq / mass(V)``; the probe itself where the cell carries no density."""
    carries = mass > 1e-300
    return np.where(carries[:, None], first / np.where(carries, mass, 1.0)[:, None], probes)


def santos_row(
    field: Field,
    phi: np.ndarray,
    phi_dot: np.ndarray,
    p: np.ndarray,
    neighbours: np.ndarray,
    *,
    alpha: float = 1.0,
    ties: np.ndarray | None = None,
    R: float | None = None,
    step: float | None = None,
) -> TaskRow:
    """Santos et al.'s ``ḣ_i + α h_i ≥ 0`` as a task row ``aᵀu + c ≥ 0``.

    ``h_i = −‖e‖²`` with ``e = p_i − c_i`` and ``c_i = cent(V_i)`` weighted by φ over the
    whole field; ``ḣ_i = −2 eᵀ((I − ∂c/∂p_i) u − ∂c/∂t)``. ``phi`` and ``phi_dot`` (∂φ/∂t,
    eq. 6) are arrays over the field. The neighbours are held still (no ``∂c_i/∂p_j ṗ_j``
    term): each drone's row uses only what it knows, as before. ``R`` gives the paper's
    r-limited variant (see the module).

    ∂c/∂p_i is a central difference of one cell by default: a smaller step only sees the
    grid's staircase. ∂c/∂t is exact: the cell does not depend on t, so
    ``∂c/∂t = (∫_V q φ̇ dq − c mass_φ̇(V)) / mass(V)`` (the quotient rule).
    """
    p = np.asarray(p, dtype=float)
    h = field.res if step is None else step
    # the drone itself, then ±h along x and along y: one vectorised pass over the grid
    probes = p + np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
    cells = voronoi_cells(field, probes, neighbours, ties=ties, R=R)
    mass, first = mass_first(field, phi, cells)
    cent = centroid(mass, first, probes)
    c = cent[0]
    jac = np.stack([cent[1] - cent[2], cent[3] - cent[4]], axis=1) / (2 * h)  # ∂c/∂p_i
    mass_dot, first_dot = mass_first(field, phi_dot, cells[:1])
    c_dot = (first_dot[0] - c * mass_dot[0]) / mass[0] if mass[0] > 1e-300 else np.zeros(2)
    e = p - c
    # c is a ratio of sums over the grid: a drone on its centroid sees e of rounding size
    # (~1e-16 m), and where c moves with p (∂c/∂p_i ≈ I, as on a uniform r-limited disk)
    # the least u meeting the row would be that noise divided by I − ∂c/∂p_i ≈ 0
    if e @ e <= (1e-9 * h) ** 2:
        e = np.zeros(2)
    return TaskRow(a=-2.0 * (np.eye(2) - jac).T @ e, c=float(2.0 * e @ c_dot - alpha * (e @ e)))
