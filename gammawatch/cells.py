"""The r-limited Voronoi cell ``S_i = B_i ∩ V_i`` of one drone and the integrals over it.

Everything here works in the local window around the drone (``Field.window``), so one
call costs O((R/res)²) whatever the size of the field. The companion hands in the φ it
assembled from tiles; the simulation and the ground station hand in a view of their map.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from .field import Field, Window


class CellIntegrals(NamedTuple):
    """Integrals over ``S_i`` and its arc ``E_i`` for drone position ``p``.

    A NamedTuple, immutable like a frozen dataclass but built several times faster: one is
    made per drone per control step.

    The arc is kept as samples (outward normal, φ just inside, on and just outside the
    circle) because φ jumps across it: the footprint has cleaned the inside. ``edge`` is the
    paper's integral with φ on the circle; the one-sided values give the directional
    derivative of J (``certificate.dJ_dp_along``).
    """

    p: np.ndarray  # p_i, shape (2,)
    mass: float  # ∫_{S_i} φ dq
    first: np.ndarray  # ∫_{S_i} (q − p_i) φ dq, shape (2,)
    second: float  # ∫_{S_i} ‖q − p_i‖² φ dq
    area: float  # |S_i|
    edge: np.ndarray  # ∫_{E_i} (q − p_i)/‖q − p_i‖ φ ds, shape (2,)
    arc_normals: np.ndarray  # (m, 2): (q − p_i)/R at the arc samples on E_i
    arc_phi_in: np.ndarray  # (m,): φ of the cell one cell inside the circle
    arc_phi_out: np.ndarray  # (m,): φ of the cell one cell outside the circle
    ds: float  # arc length per sample

    @property
    def centroid(self) -> np.ndarray:
        """``cent(S_i)``; ``p_i`` itself when the cell carries no density."""
        if self.mass <= 1e-300:
            return self.p.copy()
        return self.p + self.first / self.mass


def default_arc_samples(R: float, res: float) -> int:
    """Samples on the circle ``‖q − p_i‖ = R``: one per cell of arc length, at least 64.

    φ is known only per cell, so finer sampling of the arc adds no information.
    """
    return max(64, math.ceil(2.0 * math.pi * R / res))


@functools.lru_cache(maxsize=16)
def unit_normals(m: int) -> np.ndarray:
    """``(cos θ, sin θ)`` at ``m`` equally spaced angles, ``(m, 2)``, read-only and shared."""
    theta = np.arange(m) * (2.0 * math.pi / m)
    normals = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    normals.flags.writeable = False
    return normals


def cell_integrals(
    field: Field,
    window: Window,
    phi_window: np.ndarray,
    p: np.ndarray,
    neighbours: np.ndarray,
    R: float,
    *,
    ties: np.ndarray | None = None,
    arc_samples: int | None = None,
) -> CellIntegrals:
    """Mass, first and second moments, area of ``S_i`` and the edge-arc samples of ``E_i``.

    ``neighbours`` are the positions (``(k, 2)``) of the other airborne drones the drone
    knows of; only those within 2R matter. ``ties[j]`` (default all False) says that
    cells equidistant from ``p`` and neighbour j are j's, so that a team's cells are a
    partition; pass ``id_j < id_i``.

    Each neighbour j cuts a half-plane: ``‖q − p_i‖ ≤ ‖q − p_j‖ ⟺ (q − p_i)·a_j ≤ ‖a_j‖²/2``
    with ``a_j = p_j − p_i``.
    """
    p = np.asarray(p, dtype=float)
    neighbours = np.asarray(neighbours, dtype=float).reshape(-1, 2)
    ties = np.zeros(len(neighbours), dtype=bool) if ties is None else np.asarray(ties, dtype=bool)
    rel = neighbours - p
    half = 0.5 * (rel * rel).sum(axis=1)
    near = half <= 2.0 * R * R  # ‖a_j‖ ≤ 2R: only these can share a border with S_i
    rel, half, ties = rel[near], half[near], ties[near]
    A = field.cell_area

    dx = field.xs(window.ix0, window.ix1) - p[0]
    dy = field.ys(window.iy0, window.iy1) - p[1]
    dx2, dy2 = dx * dx, dy * dy
    inside = dx2[None, :] <= (R * R - dy2)[:, None]
    for a, h, neighbour_wins in zip(rel, half, ties, strict=True):
        along = dy[:, None] * a[1] + dx[None, :] * a[0]
        inside &= (along < h) if neighbour_wins else (along <= h)
    w = phi_window * inside
    cols, rows = w.sum(axis=0), w.sum(axis=1)
    mass = float(cols.sum()) * A
    first = np.array([cols @ dx, rows @ dy]) * A
    second = float(cols @ dx2 + rows @ dy2) * A
    area = float(np.count_nonzero(inside)) * A

    # The arc E_i: the circle of radius R inside Q and nearer to p_i than to any neighbour.
    normals = unit_normals(arc_samples or default_arc_samples(R, field.res))
    on_arc = np.ones(len(normals), dtype=bool)
    px, py = float(p[0]), float(p[1])
    if not (field.x_min + R <= px <= field.x_max - R and field.y_min + R <= py <= field.y_max - R):
        on_arc &= field.contains(p + R * normals)
    for a, h, neighbour_wins in zip(rel, half, ties, strict=True):
        along = R * (normals @ a)
        on_arc &= (along < h) if neighbour_wins else (along <= h)
    normals = normals[on_arc]
    # φ of the cells one cell inside and one cell outside the circle; their mean stands for
    # φ on the circle, which falls between cells.
    phi_in, phi_out = cell_values(
        field, window, phi_window, p + np.multiply.outer([R - field.res, R + field.res], normals)
    )
    ds = 2.0 * math.pi * R / len(on_arc)
    return CellIntegrals(
        p=p, mass=mass, first=first, second=second, area=area,
        edge=normals.T @ (0.5 * (phi_in + phi_out)) * ds,
        arc_normals=normals, arc_phi_in=phi_in, arc_phi_out=phi_out, ds=ds,
    )


def cell_values(field: Field, window: Window, phi_window: np.ndarray, q: np.ndarray) -> np.ndarray:
    """φ of the window cell holding each point ``q`` (``(..., 2)``); clamped to the window."""
    ny, nx = phi_window.shape
    if ny == 0 or nx == 0:
        return np.zeros(q.shape[:-1])
    origin = np.array([field.x_min + window.ix0 * field.res, field.y_min + window.iy0 * field.res])
    # truncation is floor but in (−1, 0), and there the clamp below gives the floor's 0 too
    ix, iy = ((q - origin) / field.res).astype(np.intp).T
    return phi_window[np.minimum(np.maximum(iy, 0), ny - 1), np.minimum(np.maximum(ix, 0), nx - 1)].T
