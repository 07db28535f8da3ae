"""The task rows of eq. 17: persistent search (17b) and object surveillance (17c)."""

from __future__ import annotations

import numpy as np

from ..cells import CellIntegrals
from ..certificate import dJ_dp, dJ_dp_along, h_sur, xi
from ..params import SearchParams
from .qp import TaskRow


def search_row(
    cell: CellIntegrals, search: SearchParams, n: int, phi_total: float, area: float, margin: float
) -> TaskRow:
    """``(∂J/∂p_i)ᵀu + ξ_i ≥ ε_λ λ``, certifying the level ``γ + margin`` (SPEC §3.5).

    ∂J/∂p_i is taken one-sided along the paper's gradient (``dJ_dp_along``): where the
    gradient vanishes in radially symmetric surroundings, along the normal that faces the
    most density, so the row stays satisfiable by moving onto fresh ground.
    """
    heading = dJ_dp(cell, search)
    if not np.any(np.abs(heading) > 1e-12) and len(cell.arc_normals):
        heading = cell.arc_normals[np.argmax(cell.arc_phi_out)]
    return TaskRow(
        a=dJ_dp_along(cell, search, heading),
        c=xi(cell, search, n, phi_total, area, search.gamma + margin),
    )


def surveillance_row(p: np.ndarray, p_o: np.ndarray, d_sur: float, beta_sur: float) -> TaskRow:
    """``−2(p_i − p_o)ᵀu + β₁ h_sur ≥ ε_λ λ`` (eq. 14)."""
    return TaskRow(a=-2.0 * (np.asarray(p) - p_o), c=beta_sur * h_sur(p, p_o, d_sur))
