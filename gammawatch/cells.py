"""The r-limited Voronoi cell ``S_i = B_i ∩ V_i`` of one drone and the integrals over it.

Everything here works in the local window around the drone (``Field.window``), so one
call costs O((R/res)²) whatever the size of the field. The companion hands in the φ it
assembled from tiles; the simulation and the ground station hand in a view of their map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .field import Field, Window


@dataclass(frozen=True, slots=True)
class CellIntegrals:
    """Integrals over ``S_i`` and its arc ``E_i`` for drone position ``p``."""

    p: np.ndarray  # p_i, shape (2,)
    mass: float  # ∫_{S_i} φ dq
    first: np.ndarray  # ∫_{S_i} (q − p_i) φ dq, shape (2,)
    second: float  # ∫_{S_i} ‖q − p_i‖² φ dq
    area: float  # |S_i|
    edge: np.ndarray  # ∫_{E_i} (q − p_i)/‖q − p_i‖ φ ds, shape (2,)

    @property
    def centroid(self) -> np.ndarray:
        """``cent(S_i)``; ``p_i`` itself when the cell carries no density."""
        if self.mass <= 1e-300:
            return self.p.copy()
        return self.p + self.first / self.mass


def default_arc_samples(R: float, res: float) -> int:
    """Samples on the circle ``‖q − p_i‖ = R``: spaced half a cell, at least 64."""
    return max(64, math.ceil(4.0 * math.pi * R / res))


def near_neighbours(p: np.ndarray, others: np.ndarray, R: float) -> np.ndarray:
    """Boolean mask of ``others`` within ``2R`` of ``p``: only they can share a border with ``S_i``."""
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    return np.sum((others - p) ** 2, axis=1) <= (2.0 * R) ** 2


def _owned(
    along: np.ndarray, offsets: np.ndarray, neighbours_rel: np.ndarray, ties: np.ndarray
) -> np.ndarray:
    """Where ``q`` is nearer to ``p_i`` than to every neighbour.

    ``‖q − p_i‖ ≤ ‖q − p_j‖  ⟺  (q − p_i)·a_j ≤ ‖a_j‖²/2`` with ``a_j = p_j − p_i``: each
    neighbour cuts a half-plane. ``along(a)`` gives ``(q − p_i)·a`` at every point;
    ``ties[j]`` hands the points exactly on the bisector to neighbour j.
    """
    mask = np.ones(offsets, dtype=bool)
    for a, neighbour_wins in zip(neighbours_rel, ties, strict=True):
        half = 0.5 * float(a @ a)
        s = along(a)
        mask &= (s < half) if neighbour_wins else (s <= half)
    return mask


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
    """Mass, first and second moments, area of ``S_i`` and the edge-arc integral over ``E_i``.

    ``neighbours`` are the positions (``(k, 2)``) of the other airborne drones the drone
    knows of; only those within 2R matter. ``ties[j]`` (default all False) says that
    cells equidistant from ``p`` and neighbour j are j's, so that a team's cells are a
    partition; pass ``id_j < id_i``.
    """
    p = np.asarray(p, dtype=float)
    neighbours = np.asarray(neighbours, dtype=float).reshape(-1, 2)
    ties = np.zeros(len(neighbours), dtype=bool) if ties is None else np.asarray(ties, dtype=bool)
    near = near_neighbours(p, neighbours, R)
    rel, ties = neighbours[near] - p, ties[near]
    A = field.cell_area
    R2 = R * R

    dx = field.xs(window.ix0, window.ix1) - p[0]
    dy = field.ys(window.iy0, window.iy1) - p[1]
    d2 = dy[:, None] ** 2 + dx[None, :] ** 2
    inside = (d2 <= R2) & _owned(
        lambda a: dy[:, None] * a[1] + dx[None, :] * a[0], d2.shape, rel, ties
    )
    w = np.where(inside, phi_window, 0.0)
    mass = float(w.sum()) * A
    first = np.array([w.sum(axis=0) @ dx, w.sum(axis=1) @ dy]) * A
    second = float(np.vdot(w, d2)) * A
    area = float(np.count_nonzero(inside)) * A

    # The arc E_i: the circle of radius R inside Q and nearer to p_i than to any neighbour.
    m = arc_samples or default_arc_samples(R, field.res)
    theta = np.arange(m) * (2.0 * math.pi / m)
    c, s = np.cos(theta), np.sin(theta)
    qx, qy = p[0] + R * c, p[1] + R * s
    on_arc = (
        (qx >= field.x_min) & (qx <= field.x_max) & (qy >= field.y_min) & (qy <= field.y_max)
    ) & _owned(lambda a: R * (c * a[0] + s * a[1]), theta.shape, rel, ties)
    if window.shape[0] == 0 or window.shape[1] == 0 or not on_arc.any():
        edge = np.zeros(2)
    else:
        phi_q = bilinear(field, window, phi_window, qx[on_arc], qy[on_arc])
        ds = 2.0 * math.pi * R / m
        edge = np.array([c[on_arc] @ phi_q, s[on_arc] @ phi_q]) * ds
    return CellIntegrals(p=p, mass=mass, first=first, second=second, area=area, edge=edge)


def bilinear(
    field: Field, window: Window, phi_window: np.ndarray, x: np.ndarray, y: np.ndarray
) -> np.ndarray:
    """φ between cell centres, interpolated bilinearly; held constant beyond the outer centres."""
    ny, nx = phi_window.shape
    fx = np.clip((x - field.x_min) / field.res - 0.5 - window.ix0, 0.0, nx - 1)
    fy = np.clip((y - field.y_min) / field.res - 0.5 - window.iy0, 0.0, ny - 1)
    ix = np.minimum(fx.astype(np.intp), max(nx - 2, 0))
    iy = np.minimum(fy.astype(np.intp), max(ny - 2, 0))
    tx, ty = fx - ix, fy - iy
    ix1, iy1 = np.minimum(ix + 1, nx - 1), np.minimum(iy + 1, ny - 1)
    top = phi_window[iy, ix] * (1 - tx) + phi_window[iy, ix1] * tx
    bottom = phi_window[iy1, ix] * (1 - tx) + phi_window[iy1, ix1] * tx
    return top * (1 - ty) + bottom * ty
