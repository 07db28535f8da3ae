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
) -> CellIntegrals:
    """Mass, first and second moments, area of ``S_i`` and the edge-arc samples of ``E_i``.

    ``neighbours`` are the positions (``(k, 2)``) of the other airborne drones the drone
    knows of; only those within 2R matter. ``ties[j]`` (default all False) says that
    cells equidistant from ``p`` and neighbour j are j's, so that a team's cells are a
    partition; pass ``id_j < id_i``.

    Each neighbour j cuts a half-plane: ``‖q − p_i‖ ≤ ‖q − p_j‖ ⟺ (q − p_i)·a_j ≤ ‖a_j‖²/2``
    with ``a_j = p_j − p_i``.

    It runs once per drone per control step, where numpy's cost per call, not the arithmetic
    on a few thousand cells, is what takes the time: hence few calls, the arc's samples made
    once (``_arc``) and its cells looked up in cell units.
    """
    px, py = float(p[0]), float(p[1])
    p = np.array((px, py))
    res = field.res
    rel = np.asarray(neighbours, dtype=float).reshape(-1, 2) - p
    half = 0.5 * (rel * rel).sum(axis=1)
    if ties is not None:
        # a cell neighbour j wins is one with (q − p_i)·a_j < ‖a_j‖²/2, i.e. ≤ the float below
        half = np.where(ties, np.nextafter(half, -np.inf), half)
    near = half <= 2.0 * R * R  # ‖a_j‖ ≤ 2R: only these can share a border with S_i
    rel, half = rel[near], half[near]
    A = res * res

    ny, nx = phi_window.shape
    xs, ys = _centres(field)
    dx, dy = xs[window.ix0 : window.ix1] - px, ys[window.iy0 : window.iy1] - py  # q − p_i at the cell centres
    dx2, dy2 = dx * dx, dy * dy
    inside = dx2 <= (R * R - dy2)[:, None]
    for (ax, ay), h in zip(rel, half, strict=True):
        inside &= dx * ax <= (h - dy * ay)[:, None]
    w = phi_window * inside
    cols, rows = w.sum(axis=0), w.sum(axis=1)
    mass = float(cols.sum()) * A
    first = np.array((cols @ dx, rows @ dy)) * A
    second = float(cols @ dx2 + rows @ dy2) * A
    area = float(np.count_nonzero(inside)) * A

    # The arc E_i: the circle of radius R inside Q and nearer to p_i than to any neighbour.
    arc = _arc(R, res)
    # within R of Q's edge part of the circle lies outside Q; within R + 2 res the window is cut
    # by the edge too (Field.window), and a cell just outside the circle may lie beyond it
    reach = R + 2.0 * res
    by_edge = not (field.x_min + reach <= px <= field.x_max - reach and field.y_min + reach <= py <= field.y_max - reach)
    on_arc = field.contains(arc.points + p) if by_edge else None
    if len(rel):
        cut = (arc.points @ rel.T <= half).all(axis=1)
        on_arc = cut if on_arc is None else on_arc & cut
    # φ of the cells one cell inside and one cell outside the circle; their mean stands for φ
    # on the circle, which falls between cells. A point's cell is its offset from the window's
    # corner in cells, truncated: that is the floor but in (−1, 0), where the clamp to the
    # window gives the floor's 0 too
    corner = np.array(((px - field.x_min) / res - window.ix0, (py - field.y_min) / res - window.iy0))
    cells = (arc.cells + corner).astype(np.intp)
    if by_edge:
        np.minimum(np.maximum(cells, 0, out=cells), (nx - 1, ny - 1), out=cells)
    phi_in, phi_out = phi_window[cells[..., 1], cells[..., 0]]
    normals = arc.normals
    if on_arc is not None:
        normals, phi_in, phi_out = normals[on_arc], phi_in[on_arc], phi_out[on_arc]
    return CellIntegrals(
        p=p, mass=mass, first=first, second=second, area=area,
        edge=normals.T @ (phi_in + phi_out) * (0.5 * arc.ds),
        arc_normals=normals, arc_phi_in=phi_in, arc_phi_out=phi_out, ds=arc.ds,
    )


@functools.lru_cache(maxsize=4)
def _centres(field: Field) -> tuple[np.ndarray, np.ndarray]:
    """``Field.xs()`` and ``Field.ys()``, read-only: a window's are a slice of them."""
    xs, ys = field.xs(), field.ys()
    xs.flags.writeable = ys.flags.writeable = False
    return xs, ys


class _Arc(NamedTuple):
    """The arc samples of a circle of radius R on a grid of cells of side ``res``, read-only."""

    normals: np.ndarray  # (m, 2) unit outward normals
    points: np.ndarray  # (m, 2) R · normals: the samples relative to the centre
    cells: np.ndarray  # (2, m, 2): one cell inside and one outside the circle, in cells
    ds: float  # arc length per sample


@functools.lru_cache(maxsize=16)
def _arc(R: float, res: float) -> _Arc:
    normals = unit_normals(default_arc_samples(R, res))
    points = R * normals
    cells = np.multiply.outer(np.array((R - res, R + res)) / res, normals)
    for a in (points, cells):
        a.flags.writeable = False
    return _Arc(normals, points, cells, 2.0 * math.pi * R / len(normals))
