"""Task rows: the team share of ξ keeps the certificate's sum and gives the team's own QP."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from gammawatch.controller import CbfQp, QpInputs, QpParams, TaskRow, team_share


@pytest.mark.parametrize("seed", range(5))
def test_team_share_keeps_the_sum_and_solves_the_team_qp(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rows = [TaskRow(rng.normal(size=2) * rng.uniform(0.01, 2), rng.normal() - 0.5) for _ in range(4)]
    rows[0] = TaskRow(np.array([1e-9, 0.0]), -0.8)  # a drone on clean ground
    sum_xi, sum_a2 = sum(r.c for r in rows), sum(r.a @ r.a for r in rows)
    shared = [team_share(r, sum_xi, sum_a2) for r in rows]
    assert sum(r.c for r in shared) == pytest.approx(sum_xi)  # Σ ξ_i unchanged: h_J still certified
    qp = CbfQp(QpParams.simplified())
    u = np.array([qp.solve(r, QpInputs(p=np.zeros(2))).u for r in shared])
    # the team's QP: min Σ‖u_i‖² s.t. Σ (a_iᵀu_i + ξ_i) ≥ 0
    A = np.concatenate([r.a for r in rows])
    team = minimize(
        lambda x: x @ x, np.zeros(8), jac=lambda x: 2 * x, method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda x: A @ x + sum_xi, "jac": lambda x: A}],
        options={"ftol": 1e-14},
    ).x.reshape(4, 2)
    np.testing.assert_allclose(u, team, atol=1e-5)
    assert np.linalg.norm(u[0]) < 1e-5  # the drone with no gradient is not asked to fly


def test_team_share_without_any_gradient_keeps_the_paper_row() -> None:
    row = TaskRow(np.zeros(2), -1.0)
    assert team_share(row, -3.0, 0.0) is row
