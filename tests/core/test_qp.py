"""The CBF-QP (eq. 17) on PIQP: KKT conditions, an independent solver, priorities, braking."""

from __future__ import annotations

import numpy as np
import piqp
import pytest
import quadprog
from scipy.optimize import nnls

from gammawatch.certificate import fence_distances, h_avd, h_chg
from gammawatch.controller import CbfQp, QpInputs, QpParams, TaskRow
from gammawatch.controller.qp import _least_slacks
from gammawatch.controller.tasks import surveillance_row
from gammawatch.field import Field

FIELD = Field(-2, 2, -2, 2, 0.02)


def random_problem(rng: np.random.Generator, prm: QpParams) -> tuple[TaskRow, QpInputs]:
    p = rng.uniform(-1.5, 1.5, size=2)
    k = rng.integers(0, 4)
    neighbours = p + rng.uniform(0.55, 1.2, size=(k, 1)) * np.stack(
        [np.cos(a := rng.uniform(0, 2 * np.pi, size=k)), np.sin(a)], axis=1
    )
    pad = rng.uniform(-1.9, 1.9, size=2)
    E = rng.uniform(prm.E_min, 4000.0)
    inputs = QpInputs(
        p=p,
        neighbours=neighbours,
        h_avd=h_avd(p, neighbours, prm.d_avd),
        pad=pad,
        h_chg=h_chg(p, pad, E, prm.E_min, prm.K_chg, prm.k_chg, prm.d_chg),
        fence=fence_distances(p, FIELD, prm.fence_margin),
    )
    return TaskRow(a=rng.normal(size=2) * rng.uniform(0.01, 3), c=rng.normal() * 2), inputs


def kkt_residual(x: np.ndarray, G: np.ndarray, h: np.ndarray) -> float:
    """Stationarity of min ‖x‖² s.t. G x ≤ h, relative to ‖2x‖.

    ``2x + G_actᵀ z = 0`` with ``z ≥ 0`` on the active rows (rows scaled to unit norm, so
    that one tolerance suits an energy row in battery units and a box row in m/s).
    """
    norm = np.linalg.norm(G, axis=1)
    rows = norm > 0  # the unused rows 0·x ≤ 1
    Gn, hn = G[rows] / norm[rows, None], h[rows] / norm[rows]
    active = Gn @ x >= hn - 1e-7 * (1 + np.abs(x).max())
    if not active.any():
        return float(np.linalg.norm(2 * x))
    _, residual = nnls(Gn[active].T, -2 * x)
    return float(residual / (1 + np.linalg.norm(2 * x)))


@pytest.mark.parametrize("seed", range(100))
def test_solution_satisfies_kkt_and_matches_quadprog(seed: int) -> None:
    rng = np.random.default_rng(seed)
    prm = QpParams()
    qp = CbfQp(prm)
    task, inputs = random_problem(rng, prm)
    sol = qp.solve(task, inputs)
    assert sol.ok, sol.status
    x = np.r_[sol.u, sol.slack_lambda, sol.slack_mu, sol.slack_nu]
    G, h = qp.matrices(task, inputs)  # the speed limit's rows included
    assert np.all(G @ x <= h + 1e-7 * (1 + np.abs(h)))  # primal feasible, hard rows included
    assert kkt_residual(x, G, h) < 5e-6  # PIQP stops at its tolerance: ~1e-6 m/s off an optimum of 0
    # quadprog: min ½xᵀ(2I)x s.t. −G x ≥ −h; μ has no row weight (ε_μ = 0) and stays 0
    ref = quadprog.solve_qp(2 * np.eye(5) + 1e-12 * np.eye(5), np.zeros(5), -G.T, -h)[0]
    assert x @ x == pytest.approx(ref @ ref, rel=1e-5, abs=1e-8)
    np.testing.assert_allclose(sol.u, ref[:2], atol=1e-5)
    # PIQP stops on a duality gap relative to the objective: beside an energy slack of 10⁴
    # (a drone far from its pad on a low battery) the small slacks are loose by ~1e-7 of it
    np.testing.assert_allclose(x[2:], ref[2:], rtol=1e-5, atol=1e-3 + 2e-7 * np.abs(ref).max())


def test_simplified_controller_is_the_minimal_norm_law() -> None:
    """Eq. 18: u = max(0, −c) a/‖a‖², with no box and no slack."""
    qp = CbfQp(QpParams.simplified())
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, c = rng.normal(size=2) * 2, rng.normal() * 5
        sol = qp.solve(TaskRow(a, c), QpInputs(p=np.zeros(2)))
        np.testing.assert_allclose(sol.u, max(0.0, -c) * a / (a @ a), atol=1e-6)
        assert sol.slack_lambda == 0.0


def test_infeasible_hard_row_brakes_and_says_so() -> None:
    qp = CbfQp(QpParams.simplified())
    sol = qp.solve(TaskRow(np.zeros(2), -1.0), QpInputs(p=np.zeros(2)))
    assert not sol.ok and "infeasible" in sol.status
    assert np.array_equal(sol.u, np.zeros(2))
    nan = qp.solve(TaskRow(np.array([np.nan, 0.0]), 1.0), QpInputs(p=np.zeros(2)))
    assert not nan.ok and nan.status == "non_finite_input" and np.array_equal(nan.u, np.zeros(2))


def test_a_pair_inside_d_avd_at_the_fence_gives_way_to_the_fence_rather_than_braking() -> None:
    """East edge 1 cm away, a neighbour 0.4 m west (inside d_avd): the way back east asks
    u_x ≥ 0.11, the fence u_x ≤ 0.01. Hard, eq. 17 has no answer; braking would leave the drone
    to its vehicle's drift (outward, on PX4). The way back is eased, the fence is not, and the pair
    never closes, whatever the task row pulls towards."""
    prm = QpParams(energy=False)
    qp = CbfQp(prm)
    p = np.array([2.0 - prm.fence_margin - 0.01, 0.0])
    neighbour = np.array([[p[0] - 0.4, 0.0]])
    inputs = QpInputs(p=p, neighbours=neighbour, h_avd=h_avd(p, neighbour, prm.d_avd), fence=fence_distances(p, FIELD, prm.fence_margin))
    fence_and_box = slice(2 + 2 * prm.max_neighbours, None)
    north = TaskRow(a=np.array([0.0, 1.0]), c=-0.1)  # the search wants north at 0.1: along the edge
    home = surveillance_row(p, np.array([-1.0, 0.0]), prm.d_chg / 4, prm.beta_sur)  # the way home: west, through the neighbour
    for task in (north, home):
        sol = qp.solve(task, inputs)
        assert not sol.ok and sol.status == "avoidance_relaxed"
        x = np.r_[sol.u, sol.slack_lambda, sol.slack_mu, sol.slack_nu]
        G, h = qp.matrices(task, inputs)
        assert np.all(G[fence_and_box] @ x <= h[fence_and_box] + 1e-7)  # hard still
        assert sol.u[0] <= 0.01 + 1e-6  # the fence
        assert 2 * (p - neighbour[0]) @ sol.u >= -1e-6  # the pair does not close, however the task pulls
    sol = qp.solve(north, inputs)
    assert -1e-6 <= sol.u[0] <= 0.01 + 1e-6  # the way back eased to none (half of it does not fit beside the fence)
    assert sol.u[1] == pytest.approx(0.1, abs=1e-3)  # along the edge nothing conflicts: the search still gets its way
    assert np.linalg.norm(qp.solve(home, inputs).u) < 0.02  # home through the neighbour: nothing, rather than closing


def test_a_velocity_error_keeps_the_drone_that_much_further_from_the_fence_and_its_neighbours() -> None:
    """The rows ask ‖∇h‖ δ more (input-to-state safe): what a vehicle flying u − b with ‖b‖ ≤ δ needs."""
    prm = QpParams(energy=False)
    qp = CbfQp(prm)
    p = np.array([2.0 - prm.fence_margin - 0.1, 0.0])  # 0.1 m inside the shrunk field, search pulling east
    east = TaskRow(a=np.array([1.0, 0.0]), c=-0.25)
    fence = fence_distances(p, FIELD, prm.fence_margin)
    for delta in (0.0, 0.04):
        sol = qp.solve(east, QpInputs(p=p, fence=fence, velocity_error=delta))
        assert sol.ok and sol.u[0] == pytest.approx(prm.beta_fence * 0.1 - delta, abs=1e-5)
    neighbour = np.array([[-0.7, 0.0]])  # 0.7 m west, search pulling west
    hv = h_avd(np.zeros(2), neighbour, prm.d_avd)
    for delta in (0.0, 0.04):
        west = TaskRow(a=np.array([-1.0, 0.0]), c=-0.25)
        sol = qp.solve(west, QpInputs(p=np.zeros(2), neighbours=neighbour, h_avd=hv, velocity_error=delta))
        closing = -sol.u[0]  # eq. 15: 2·0.7·u_x + β₂ h ≥ 2·0.7·δ
        assert sol.ok and closing == pytest.approx((prm.beta_avd * hv[0] - 2 * 0.7 * delta) / (2 * 0.7), abs=1e-5)
    # outside its set, a way back asks no more than without it, and inside, u = 0 stays feasible:
    # neighbours at the certified distance on both sides and δ at its cap still solve
    outside = fence_distances(np.array([2.1, 0.0]), FIELD, prm.fence_margin)
    assert qp.solve(east, QpInputs(p=np.array([2.1, 0.0]), fence=outside, velocity_error=0.1)).ok
    both = np.array([[-prm.d_avd, 0.0], [prm.d_avd, 0.0]])
    hv = h_avd(np.zeros(2), both, prm.d_avd)
    sol = qp.solve(east, QpInputs(p=np.zeros(2), neighbours=both, h_avd=hv, velocity_error=0.1))
    assert sol.ok and abs(sol.u[0]) < 1e-4


def test_avoidance_holds_and_the_search_slack_gives_way() -> None:
    """Search wants to fly east at 0.25 m/s; a neighbour sits just east at d_avd + 1 cm."""
    prm = QpParams(energy=False, fence=False)
    qp = CbfQp(prm)
    p = np.zeros(2)
    task = TaskRow(a=np.array([1.0, 0.0]), c=-0.25)  # needs u_x ≥ 0.25
    free = qp.solve(task, QpInputs(p=p))
    neighbour = np.array([[prm.d_avd + 0.01, 0.0]])
    hv = h_avd(p, neighbour, prm.d_avd)
    blocked = qp.solve(task, QpInputs(p=p, neighbours=neighbour, h_avd=hv))
    assert free.ok and blocked.ok
    assert free.u[0] == pytest.approx(0.25, abs=1e-3) and abs(free.slack_lambda) < 0.1
    # eq. 15: 2(p_i − p_j)ᵀu + β₂ h_avd ≥ 0 holds exactly (hard) ...
    assert 2 * (p - neighbour[0]) @ blocked.u + prm.beta_avd * hv[0] >= -1e-7
    assert blocked.u[0] <= prm.beta_avd * hv[0] / (2 * neighbour[0, 0]) + 1e-7
    # ... so the search row is met only through its slack: ε_λ λ ≤ aᵀu + c < 0
    assert blocked.slack_lambda < free.slack_lambda - 1.0
    assert prm.eps_lambda * blocked.slack_lambda <= blocked.u[0] - 0.25 + 1e-7


def test_energy_outranks_search() -> None:
    """Low battery far from the pad: the drone heads home although search pulls away."""
    prm = QpParams(fence=False)
    qp = CbfQp(prm)
    p, pad = np.array([1.0, 0.0]), np.array([-1.0, 0.0])
    E = prm.E_min + (prm.K_chg / prm.k_chg) * (2.0 - prm.d_chg) + 1.0  # h_chg ≈ 1: nearly due
    inputs = QpInputs(p=p, pad=pad, h_chg=h_chg(p, pad, E, prm.E_min, prm.K_chg, prm.k_chg, prm.d_chg))
    sol = qp.solve(TaskRow(a=np.array([1.0, 0.0]), c=-0.2), inputs)  # search wants east
    assert sol.ok and sol.u[0] < -0.1  # flies west, home


def test_fence_keeps_the_drone_in() -> None:
    prm = QpParams(energy=False)
    qp = CbfQp(prm)
    p = np.array([2.0 - prm.fence_margin - 0.01, 0.0])  # 1 cm inside the shrunk east side
    sol = qp.solve(TaskRow(a=np.array([1.0, 0.0]), c=-0.3), QpInputs(p=p, fence=fence_distances(p, FIELD, prm.fence_margin)))
    assert sol.ok and sol.u[0] <= prm.beta_fence * 0.01 + 1e-7


def test_many_neighbours_keep_the_nearest_rows() -> None:
    prm = QpParams(max_neighbours=2, energy=False, fence=False)
    qp = CbfQp(prm)
    p = np.zeros(2)
    neighbours = np.array([[1.1, 0.0], [0.0, 0.51], [-0.6, 0.0], [0.0, -1.0]])
    G, _ = qp.matrices(TaskRow(np.zeros(2), 1.0), QpInputs(p=p, neighbours=neighbours, h_avd=h_avd(p, neighbours, prm.d_avd)))
    np.testing.assert_allclose(G[1:3, :2], -2 * (p - neighbours[[1, 2]]))


@pytest.mark.parametrize("heading", np.linspace(0.0, 2 * np.pi, 17))
def test_no_command_is_faster_than_u_max_in_any_direction(heading: float) -> None:
    """The speed limit is a disk (the inscribed octagon), not the box whose diagonal is √2 u_max."""
    prm = QpParams()
    far = np.array([np.cos(heading), np.sin(heading)])
    sol = CbfQp(prm).solve(TaskRow(a=far, c=-10.0), QpInputs(p=np.zeros(2)))  # wants to go far that way
    assert sol.ok, sol.status
    assert np.linalg.norm(sol.u) <= prm.u_max + 1e-6
    assert np.linalg.norm(sol.u) >= prm.u_max * np.cos(np.pi / 8) - 1e-6  # and no slower than the octagon's sides
    slower = CbfQp(prm).solve(TaskRow(a=far, c=-10.0), QpInputs(p=np.zeros(2), u_max=0.2))  # an overshooting vehicle's
    assert np.linalg.norm(slower.u) <= 0.2 + 1e-6


@pytest.mark.parametrize("outside", [0.05, 0.3, 1.0])
def test_a_drone_outside_the_fence_is_brought_back_feasibly(outside: float) -> None:
    """Outside Q the fence row asks for a return no faster than half the speed limit, so the QP stays
    feasible with the speed limit (a row of β·distance would ask 1 m/s from 1 m out) and flies back."""
    prm = QpParams()
    p = np.array([FIELD.x_max + outside, FIELD.y_min - outside])  # outside a corner
    fence = fence_distances(p, FIELD, prm.fence_margin)
    sol = CbfQp(prm).solve(TaskRow(a=np.array([1.0, -1.0]), c=0.0), QpInputs(p=p, fence=fence))
    assert sol.ok, sol.status
    assert sol.u[0] < 0 and sol.u[1] > 0  # back towards Q on both axes
    assert np.linalg.norm(sol.u) <= prm.u_max + 1e-6


def test_a_drone_too_close_to_another_moves_away_instead_of_braking() -> None:
    """0.34 m from a neighbour (d_avd 0.5): eq. 15 as written asks for 0.37 m/s apart, above u_max;
    the row asks for half the speed limit instead, and the drone separates."""
    prm = QpParams(energy=False, fence=False)
    p, neighbour = np.zeros(2), np.array([[0.34, 0.0]])
    hv = h_avd(p, neighbour, prm.d_avd + prm.avoid_margin)
    sol = CbfQp(prm).solve(TaskRow(a=np.array([1.0, 0.0]), c=0.0), QpInputs(p=p, neighbours=neighbour, h_avd=hv))
    assert sol.ok, sol.status
    assert sol.u[0] < -0.1  # away from it


def test_avoidance_holds_on_positions_and_on_stopping_points() -> None:
    """The stopping points are far apart (a velocity, perhaps a noisy one, leads them away) while
    the positions are 0.61 m apart: the rows on positions still hold the drone back."""
    prm = QpParams(energy=False, fence=False)
    reach = prm.d_avd + prm.avoid_margin
    p, neighbour = np.zeros(2), np.array([[0.61, 0.0]])
    s, stop = np.array([-0.5, 0.0]), np.array([[1.5, 0.0]])
    inputs = QpInputs(
        p=p, neighbours=neighbour, h_avd=h_avd(p, neighbour, reach),
        s=s, stops=stop, h_avd_stop=h_avd(s, stop, reach),
    )
    sol = CbfQp(prm).solve(TaskRow(a=np.array([1.0, 0.0]), c=-0.25), inputs)  # search wants east
    assert sol.ok, sol.status
    assert sol.u[0] <= prm.beta_avd * (0.61**2 - reach**2) / (2 * 0.61) + 1e-7
    only_stops = CbfQp(prm).solve(TaskRow(a=np.array([1.0, 0.0]), c=-0.25), inputs._replace(neighbours=None, h_avd=None))
    assert only_stops.u[0] > 0.2  # which the stopping points alone would have let it fly


def test_a_solve_that_fails_with_the_nominal_velocity_is_tried_with_the_papers_objective_before_braking() -> None:
    qp = CbfQp(QpParams())
    real = qp.solve_matrices
    asked: list[object] = []

    def stalls_with_a_pull(G, h, u_nom=None):  # as PIQP's max_iter_reached did, once in a CI demo
        asked.append(u_nom)
        return real(G, h, u_nom=np.full(2, np.nan)) if u_nom is not None else real(G, h)

    qp.solve_matrices = stalls_with_a_pull  # type: ignore[method-assign]
    sol = qp.solve(TaskRow(np.array([1.0, 0.0]), 0.0), QpInputs(p=np.zeros(2), u_nom=np.array([0.3, 0.0])))
    assert len(asked) == 2 and asked[1] is None  # the nominal pull, then none
    assert sol.ok and sol.status == "solved"


def test_a_step_that_stalls_piqp_equilibrated_is_solved_unequilibrated() -> None:
    """A searcher's step from a CI demo's companion (a second-order vehicle, K_chg 100/s): the
    energy row pulls it home with a slack of about −2.8·10⁴, and PIQP with its Ruiz scaling
    stopped at max_iter (250). The rows and inputs are the recorded ones."""
    g = np.array([-71.92953955936098, -662.1528466590725])  # (K/k)(p − p̂)ᵀ/‖p − p̂‖, eq. 17e
    K = QpParams().k_chg * float(np.hypot(*g))
    p = np.array([-1.32, -1.05])
    task = TaskRow(np.array([0.029587725408365736, 0.0024584467182741324]), -0.0030021572375596058)
    inputs = QpInputs(
        p=p, pad=p - g / np.hypot(*g), h_chg=-438.23099443009215 + K, K_chg=K,
        fence=np.array([0.32979747434312146, 2.848801199814131, 0.2518292170497637, 2.2267694571074887]),
        fence_stop=np.array([0.41766394779803606, 2.6762979999887606, 0.19711229788407422, 2.1968496499027226]),
        u_max=0.2257872059659924 / np.cos(np.pi / 8), u_nom=np.array([0.29896973719607545, 0.024841421877774852]),
    )
    qp = CbfQp(QpParams())
    G, h = qp.matrices(task, inputs)
    sol = qp.solve_matrices(G, h, u_nom=inputs.u_nom)
    if qp._solver.result.info.status != piqp.PIQP_MAX_ITER_REACHED:
        pytest.skip(f"this PIQP ({piqp.__version__}) no longer stalls on the recorded step: the retry is not exercised")
    assert sol.ok and sol.status == "solved_unequilibrated", sol.status
    x = np.r_[sol.u, sol.slack_lambda, sol.slack_mu, sol.slack_nu]
    assert np.all(G @ x <= h + 1e-7 * (1 + np.abs(h)))
    # quadprog on the same rows (μ has none and is 0): min ‖u − u_nom‖² + λ² + ν²
    keep = [0, 1, 2, 4]
    ref = quadprog.solve_qp(2 * np.eye(4), np.r_[2 * inputs.u_nom, 0.0, 0.0], -G[:, keep].T, -h)[0]
    np.testing.assert_allclose(sol.u, ref[:2], atol=1e-6)
    # the slacks are the least their rows allow for that u: PIQP's own λ was −0.22, its optimum 0
    assert sol.slack_lambda == pytest.approx(ref[2], abs=1e-6)
    assert sol.slack_nu == pytest.approx(ref[3], rel=1e-6)


def test_a_stalled_solve_is_retried_and_a_retried_answer_is_checked_before_it_flies() -> None:
    qp = CbfQp(QpParams())
    qp._solver.settings.max_iter = 1  # the equilibrated solver stalls on anything
    task, inputs = random_problem(np.random.default_rng(3), qp.params)
    sol = qp.solve(task, inputs)
    assert sol.ok and sol.status == "solved_unequilibrated", sol.status
    G, h = qp.matrices(task, inputs)
    ref = CbfQp(QpParams()).solve(task, inputs)
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-5)
    # the check: the slacks follow u, and a u that breaks a hard row (the speed limit) is refused
    scale = np.abs(G).max(axis=1)
    scale[scale == 0.0] = 1.0
    x = _least_slacks(G / scale[:, None], h / scale, sol.u)
    assert x is not None and np.all(G @ x <= h + 1e-7 * (1 + np.abs(h)))
    assert _least_slacks(G / scale[:, None], h / scale, np.array([1.0, 0.0])) is None
    assert _least_slacks(G / scale[:, None], h / scale, np.array([np.nan, 0.0])) is None


def test_a_way_back_that_the_velocity_errors_margin_leaves_no_room_for_is_flown_without_the_margin() -> None:
    """PX4 SITL: a drone 7 cm outside the fence rows' shrunk set, a neighbour 0.6 m inward. The
    fence asks 0.07 m/s back; the pair's row, tightened by 2‖Δp‖δ, lets it close at nothing. Hard,
    there is no answer, and braking drifted the drone out of Q at the estimate's bias. Without the
    margin (the rows as written for ṗ = u) both hold, and the drone heads back in."""
    prm = QpParams(energy=False)
    qp = CbfQp(prm)
    delta = 0.1
    p = np.array([2.0 - prm.fence_margin - delta / prm.beta_fence + 0.07, 0.0])
    neighbour = np.array([[p[0] - 0.6, 0.0]])
    hv = h_avd(p, neighbour, prm.d_avd)
    fence = fence_distances(p, FIELD, prm.fence_margin + delta / prm.beta_fence)
    east = TaskRow(a=np.array([1.0, 0.0]), c=-0.25)
    inputs = QpInputs(p=p, neighbours=neighbour, h_avd=hv, fence=fence, velocity_error=delta)
    assert not qp.solve_matrices(*qp.matrices(east, inputs)).ok  # eq. 17 with the margin: no answer
    sol = qp.solve(east, inputs)
    assert not sol.ok and sol.status == "velocity_error_relaxed"
    G, h = qp.matrices(east, inputs)
    fence_rows = slice(2 + 2 * prm.max_neighbours, 2 + 2 * prm.max_neighbours + 8)
    x = np.r_[sol.u, sol.slack_lambda, sol.slack_mu, sol.slack_nu]
    assert np.all(G[fence_rows] @ x <= h[fence_rows] + 1e-7)  # the fence rows as tightened: untouched
    assert sol.u[0] <= -0.07 + 1e-6  # the fence's way back, in full
    assert 2 * (p - neighbour[0]) @ sol.u + prm.beta_avd * hv[0] >= -1e-6  # eq. 15 as written
    assert qp.solve(east, QpInputs(p=p, neighbours=neighbour, h_avd=hv, fence=fence)).ok  # δ = 0: as before


def test_ways_back_are_eased_against_the_rows_as_tightened_by_the_velocity_error() -> None:
    """A pair inside d_avd at the fence, δ = 0.1: the way back is eased, and the fence row keeps
    asking its δ (1 cm inside its shrunk set, it lets the drone move out at nothing, not 1 cm/s)."""
    prm = QpParams(energy=False)
    qp = CbfQp(prm)
    delta = 0.1
    p = np.array([2.0 - prm.fence_margin - delta / prm.beta_fence - 0.01, 0.0])
    neighbour = np.array([[p[0] - 0.4, 0.0]])
    fence = fence_distances(p, FIELD, prm.fence_margin + delta / prm.beta_fence)
    inputs = QpInputs(p=p, neighbours=neighbour, h_avd=h_avd(p, neighbour, prm.d_avd), fence=fence, velocity_error=delta)
    sol = qp.solve(TaskRow(a=np.array([1.0, 0.0]), c=-0.25), inputs)
    assert not sol.ok and sol.status == "avoidance_relaxed"
    assert sol.u[0] <= 1e-6  # max(β₄·0.01 − δ, 0) = 0: the tightened fence row
    assert 2 * (p - neighbour[0]) @ sol.u >= -1e-6  # the pair does not close
