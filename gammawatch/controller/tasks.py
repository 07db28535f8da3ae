"""The task rows of eq. 17: persistent search (17b) and object surveillance (17c)."""

from __future__ import annotations

import numpy as np

from ..cells import CellIntegrals
from ..certificate import dJ_dp, dJ_dp_along, h_sur, xi
from ..params import SearchParams
from .qp import TaskRow


def search_row(
    cell: CellIntegrals, search: SearchParams, n: int, phi_total: float, area: float, level: float
) -> TaskRow:
    """``(∂J/∂p_i)ᵀu + ξ_i ≥ ε_λ λ``, certifying ``J ≥ level``: γ plus a margin (docs/design.md §6).

    The level is an argument because the operator may change γ in flight (the globals carry
    the one in force).

    ∂J/∂p_i is taken one-sided along the paper's gradient (``dJ_dp_along``): where the
    gradient vanishes in radially symmetric surroundings, along the normal that faces the
    most density, so the row stays satisfiable by moving onto fresh ground.
    """
    heading = dJ_dp(cell, search)
    if not (abs(heading[0]) > 1e-12 or abs(heading[1]) > 1e-12) and len(cell.arc_normals):
        heading = cell.arc_normals[np.argmax(cell.arc_phi_out)]
    return TaskRow(
        a=dJ_dp_along(cell, search, heading),
        c=xi(cell, search, n, phi_total, area, level),
    )


def team_share(row: TaskRow, sum_xi: float, sum_a2: float) -> TaskRow:
    """The search row with the team's ξ shared in proportion to ``‖∂J/∂p_i‖²`` (docs/design.md §3; not in the paper).

    The paper splits the global terms of ``ḣ_J + k h_J = Σ_i [(∂J/∂p_i)ᵀu_i + ξ_i]`` equally
    (the 1/n in ξ_i), so a drone on clean ground (∂J/∂p_i ≈ 0) must meet ``ξ_i ≥ 0`` alone:
    eq. 18 turns infeasible or asks for hundreds of m/s while its teammates idle. Any split
    with the same sum certifies h_J; ``ξ_i' = ‖a_i‖²/Σ_j‖a_j‖² · Σ_j ξ_j`` makes the per-drone
    minimal-norm answers those of the team's single QP (``u_i = λ a_i``, one λ for all). It
    needs two sums over the airborne team, which the ground station broadcasts like n and
    ∫_Q φ. With no gradient anywhere the paper's split is kept.
    """
    if not sum_a2 > 0.0:
        return row
    return TaskRow(a=row.a, c=float(row.a @ row.a) / sum_a2 * sum_xi)


def surveillance_row(p: np.ndarray, p_o: np.ndarray, d_sur: float, beta_sur: float) -> TaskRow:
    """``−2(p_i − p_o)ᵀu + β₁ h_sur ≥ ε_λ λ`` (eq. 14)."""
    return TaskRow(a=-2.0 * (np.asarray(p) - p_o), c=beta_sur * h_sur(p, p_o, d_sur))
