"""The density φ: its exact per-step update (eq. 6 with the named rates of docs/design.md §2) and coverage.

This module holds the full-grid forms, used by the paper simulation, by tests as the
reference, and by the naive baseline of the ground-station benchmark. The ground station's
own integrator reaches the same values touching only the cells under footprints.
"""

from __future__ import annotations

import math

import numpy as np

from .field import Field
from .params import Rates


def step_phi(phi: np.ndarray, covered: np.ndarray, dt: float, rates: Rates) -> np.ndarray:
    """φ after ``dt`` seconds with ``covered`` held fixed, integrated exactly (eq. 6).

    Covered: ``φ e^(−δ_decay dt)``; uncovered: ``1 − (1 − φ) e^(−δ_growth dt)``.
    """
    decay = math.exp(-rates.decay * dt)
    regrow = math.exp(-rates.growth * dt)
    return np.where(covered, phi * decay, 1.0 - (1.0 - phi) * regrow)


def nearest_sq_distance(field: Field, positions: np.ndarray) -> np.ndarray:
    """``d(q)² = min_i ‖q − p_i‖²`` at every cell centre (``inf`` with no drone)."""
    xs, ys = field.xs(), field.ys()
    d2 = np.full(field.shape, np.inf)
    for p in np.asarray(positions, dtype=float).reshape(-1, 2):
        np.minimum(d2, (ys[:, None] - p[1]) ** 2 + (xs[None, :] - p[0]) ** 2, out=d2)
    return d2


def covered_mask(field: Field, positions: np.ndarray, R: float) -> np.ndarray:
    """``C = ∪ B_i``: cells whose centre lies within ``R`` of some drone."""
    return nearest_sq_distance(field, positions) <= R * R
