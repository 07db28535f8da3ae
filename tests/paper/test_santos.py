"""Santos et al. 2019 tracks the φ-weighted centroid of the drone's Voronoi cell in Q.

The paper ran it on r-limited cells, where a uniform φ puts the centroid on the drone and
the baseline never moved (mean speed 0.00 m/s in both figures). On the field's Voronoi cells
it has closed forms on a rectangle: a lone drone's cell is Q; two drones on a horizontal
line split Q at their bisector ``x = m``, so drone 1's cell is ``[−2, m] × [−2, 2]``.
"""

from __future__ import annotations

import numpy as np
import pytest

from gammawatch.controller import CbfQp, QpInputs, QpParams, santos_row
from gammawatch.controller.baselines import centroid, mass_first, voronoi_cells
from gammawatch.field import Field
from gammawatch.params import SearchParams
from gammawatch.sitl.paper import SCENARIOS, PaperConfig, simulate

FIELD = Field(-2.0, 2.0, -2.0, 2.0, 0.05)
UNIFORM = np.full(FIELD.shape, 0.5)
STILL = np.zeros(FIELD.shape)  # ∂φ/∂t = 0: the centroid moves only with the cell


def command(row, p: np.ndarray) -> np.ndarray:
    """Santos et al.'s ``min ‖u‖²`` s.t. the row: the same solver and settings as the paper run."""
    solution = CbfQp(QpParams.simplified()).solve(row, QpInputs(p=p))
    assert solution.ok
    return solution.u


def test_two_drones_close_together_fly_to_the_centroid_of_their_field_cell() -> None:
    p1, p2 = np.array([-0.3, 0.0]), np.array([0.325, 0.0])  # 0.625 m apart: the disks overlap
    alpha = 1.0
    m = 0.5 * (p1[0] + p2[0])
    c = np.array([0.5 * (-2.0 + m), 0.0])  # cent([−2, m] × [−2, 2])
    # ∂c_x/∂x_1 = ½ ∂m/∂x_1 = ¼ and e_y = 0, so ḣ + α h = 0 with the least u gives
    # u = α (c − p) / (2 (1 − ¼))
    expected = alpha * (c - p1) / 1.5
    u = command(santos_row(FIELD, UNIFORM, STILL, p1, p2[None], alpha=alpha), p1)
    assert np.linalg.norm(u) > 0.4
    assert u @ expected / (np.linalg.norm(u) * np.linalg.norm(expected)) > 0.9999
    # the grid puts the bisector within half a cell of m, the centroid within a quarter
    assert np.linalg.norm(u - expected) <= alpha * FIELD.res / 4 / 1.5 + 1e-9, (u, expected)


@pytest.mark.parametrize("x1", [-1.6, -1.3, -1.1, -1.0, -0.9, -0.6, -0.3])
def test_speed_is_zero_only_at_the_centroid(x1: float) -> None:
    """With p_2 = (1, 0) drone 1's cell is [−2, (x_1 + 1)/2]: its centroid is x_1 only at x_1 = −1."""
    p1, p2 = np.array([x1, 0.0]), np.array([1.0, 0.0])
    c_x = 0.5 * (-2.0 + 0.5 * (x1 + 1.0))
    u = command(santos_row(FIELD, UNIFORM, STILL, p1, p2[None]), p1)
    if x1 == -1.0:
        assert np.linalg.norm(u) < 1e-6  # the interior-point solver's tolerance
    else:
        # |u| = α |c_x − x_1| / (2 (1 − ∂c_x/∂x_1)) ≥ α |c_x − x_1| / 2
        assert np.linalg.norm(u) >= 0.5 * abs(c_x - x1) - 1e-6 > 0.02, u
        assert np.sign(u[0]) == np.sign(c_x - x1) and abs(u[1]) < 1e-6, u


def test_a_lone_drone_heads_for_the_centre_of_Q_and_the_r_limited_cell_would_not() -> None:
    p = np.array([-1.0, 0.5])
    # V = Q does not depend on p: ∂c/∂p = 0, c = 0, and u = α (c − p) / 2
    u = command(santos_row(FIELD, UNIFORM, STILL, p, np.empty((0, 2)), alpha=1.0), p)
    np.testing.assert_allclose(u, -p / 2, atol=1e-6)
    # the paper's variant: a disk inside Q with a uniform φ has its centroid on the drone
    r_limited = santos_row(FIELD, UNIFORM, STILL, p, np.empty((0, 2)), R=0.6)
    np.testing.assert_allclose(command(r_limited, p), 0.0, atol=1e-6)


def test_the_time_derivative_of_the_centroid_is_the_quotient_rule() -> None:
    rng = np.random.default_rng(1)
    phi, phi_dot = rng.uniform(0, 1, FIELD.shape), rng.uniform(-1, 1, FIELD.shape)
    p, others = np.array([0.3, -0.2]), np.array([[1.0, 1.0], [-1.0, 0.4]])
    row = santos_row(FIELD, phi, phi_dot, p, others, alpha=2.0)
    cells = voronoi_cells(FIELD, p[None], others)
    tau = 1e-6
    c0, c1 = (centroid(*mass_first(FIELD, phi + s * phi_dot, cells), p[None])[0] for s in (0.0, tau))
    e = p - c0
    np.testing.assert_allclose(row.c, 2.0 * e @ (c1 - c0) / tau - 2.0 * (e @ e), rtol=1e-4)


def test_santos_flies_from_the_papers_start() -> None:
    """Figure 5's start from φ ≡ 0: on r-limited cells this stood still, speed 0."""
    cfg = PaperConfig(
        field=FIELD, search=SearchParams(R=0.6, gamma=SCENARIOS["fig5"][0]),
        initial=np.array(SCENARIOS["fig5"][1]), duration=3.0, dt=0.02,
    )
    trace = simulate(cfg, "santos", progress=False)
    figures = trace.figures(cfg.search.gamma)
    assert figures["mean_speed"] > 0.05, figures
    assert np.all(np.linalg.norm(trace.p_end - cfg.initial, axis=1) > 0.05), trace.p_end
