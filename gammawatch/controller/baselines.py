"""The controllers the paper compares against (Section 5).

* gradient ascent of J (Sugimoto et al. 2015): ``u_i = κ ∂J/∂p_i``;
* Santos et al. 2019, minimum-energy centroid tracking on r-limited cells:
  ``min ‖u‖²`` s.t. ``ḣ_i ≥ −α h_i`` with ``h_i = −‖p_i − c_i‖²``, where the derivatives of the
  centroid ``c_i`` in ``p_i`` and ``t`` are finite differences, as the paper computed them.
"""

from __future__ import annotations

import numpy as np

from ..cells import CellIntegrals, cell_integrals
from ..certificate import dJ_dp
from ..field import Field, Window
from ..params import SearchParams
from .qp import TaskRow


def gradient(cell: CellIntegrals, search: SearchParams, kappa: float = 5.0) -> np.ndarray:
    """``u_i = κ ∂J/∂p_i``."""
    return kappa * dJ_dp(cell, search)


def santos_row(
    field: Field,
    window: Window,
    phi_window: np.ndarray,
    phi_dot_window: np.ndarray,
    p: np.ndarray,
    neighbours: np.ndarray,
    R: float,
    *,
    alpha: float = 1.0,
    ties: np.ndarray | None = None,
    step: float | None = None,
    tau: float = 1e-2,
) -> TaskRow:
    """``ḣ_i + α h_i ≥ 0`` as a task row ``aᵀu + c ≥ 0``.

    ``ḣ_i = −2 eᵀ((I − ∂c/∂p_i) u − ∂c/∂t)`` with ``e = p_i − c_i``. ``window`` must reach
    ``R + step`` around ``p``; ``phi_dot_window`` is ∂φ/∂t there (eq. 6). The finite-difference
    step defaults to one cell: a smaller one only sees the grid's staircase.
    """
    h = field.res if step is None else step

    def centroid(q: np.ndarray, phi: np.ndarray) -> np.ndarray:
        return cell_integrals(field, window, phi, q, neighbours, R, ties=ties).centroid

    c = centroid(p, phi_window)
    jac = np.empty((2, 2))
    for axis in range(2):
        dp = np.zeros(2)
        dp[axis] = h
        jac[:, axis] = (centroid(p + dp, phi_window) - centroid(p - dp, phi_window)) / (2 * h)
    c_dot = (centroid(p, phi_window + tau * phi_dot_window) - c) / tau
    e = p - c
    return TaskRow(a=-2.0 * (np.eye(2) - jac).T @ e, c=float(2.0 * e @ c_dot - alpha * (e @ e)))
