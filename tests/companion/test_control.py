"""One control step: its share of the team certificate (issue 11), its nominal velocity, and the take-off gate."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

from gammawatch.companion.companion import Companion
from gammawatch.companion.control import SearchGlobals, Situation, control_step
from gammawatch.config import Deployment, ResponseSection
from gammawatch.controller import CbfQp
from gammawatch.errors import ConfigError
from gammawatch.protocol import Fsm
from gammawatch.sitl.demo import demo_deployment
from helpers.states import Clock, drone_state

CFG = Deployment()


def _step(counted: str, previous=(0.0, 0.0, 0.0), qp: CbfQp | None = None, sum_xi: float = 1.0):
    field, search = CFG.field.grid(), CFG.search.params()
    phi = np.random.default_rng(1).uniform(0.2, 0.9, field.shape)
    p = np.array([0.2, -0.1])
    team = SearchGlobals(n=2, phi_total=float(phi.sum()) * field.res**2, gamma=search.gamma, sum_xi=sum_xi, sum_a2=0.5)
    w = field.window(p, search.R)
    situation = Situation(
        p=p, E=3000.0, K_chg=25.0, pad=np.array([-1.0, 0.0]), avoid=np.zeros((0, 2)), cut=np.zeros((0, 2)),
        ties=np.zeros(0, dtype=bool), phi=(w, phi[w.slices]), counted=counted,
        previous_xi=previous[0], previous_a2=previous[1], previous_au=previous[2],
    )
    return control_step(qp or CbfQp(CFG.controller.qp()), field, search, team, situation, CFG.controller.certify_margin)


@pytest.mark.parametrize(
    ("counted", "previous", "own_xi", "own_a2"),
    [
        ("searching", (0.1, 0.2, 0.05), 0.1, 0.2),  # its last ξ and ‖a‖² are in the sums: swapped
        ("covering", (0.1, 0.2, 0.05), 0.15, 0.0),  # counted as not searching: its ξ and aᵀu, no ‖a‖²
        ("none", (0.1, 0.2, 0.05), 0.0, 0.0),  # just up: not in the sums at all
    ],
)
def test_a_searching_drone_swaps_in_its_own_terms_as_the_station_counted_them(counted, previous, own_xi, own_a2) -> None:
    step = _step(counted, previous)
    sum_xi = 1.0 - own_xi + step.xi
    sum_a2 = 0.5 - own_a2 + step.a2
    u = step.solution.u
    c = step.certificate.h_J_share - float(step.a @ u)  # the shared ξ its row certified with
    assert c == pytest.approx(step.a2 / sum_a2 * sum_xi, rel=1e-9)


@pytest.mark.parametrize("offset", [0.4, 0.2, 0.12])
def test_a_surveilling_drone_flies_into_the_d_sur_disc_not_to_its_edge(offset: float) -> None:
    """The minimum norm asks just enough to reach the disc's edge, ever more slowly (7 s from
    0.8 m to within 0.1 m after a hand-over); the nominal velocity flies gain · offset toward the
    object, at most u_max, and the surveillance row holds either way."""
    field, search, prm = CFG.field.grid(), CFG.search.params(), CFG.controller.qp()
    p = np.array([0.2, -0.1])
    target = p + np.array([offset, 0.0])
    situation = Situation(
        p=p, E=3000.0, K_chg=25.0, pad=np.array([-1.0, 0.0]), avoid=np.zeros((0, 2)), cut=np.zeros((0, 2)),
        ties=np.zeros(0, dtype=bool), phi=None, target=target,
    )
    team = SearchGlobals(n=1, phi_total=1.0, gamma=search.gamma)

    def fly(gain: float) -> np.ndarray:
        qp = CbfQp(dataclasses.replace(prm, surveillance_gain=gain))
        step = control_step(qp, field, search, team, situation, CFG.controller.certify_margin)
        assert step.solution.ok
        u = step.solution.u
        # the surveillance row (eq. 14/17b): −2(p − p_o)ᵀu + β₁ h_sur ≥ ε_λ λ
        h_sur = prm.d_sur**2 - offset**2
        assert -2.0 * (p - target) @ u + prm.beta_sur * h_sur >= prm.eps_lambda * step.solution.slack_lambda - 1e-6
        return u

    paper, nominal = fly(0.0), fly(1.0)
    along_x = prm.u_max * np.cos(np.pi / 8)  # the speed limit's octagon, inscribed in the u_max disk
    assert nominal[0] == pytest.approx(min(along_x, offset), rel=0.02) and abs(nominal[1]) < 1e-6
    edge = prm.beta_sur * (offset**2 - prm.d_sur**2) / (2 * offset)  # just enough for the disc's edge
    assert paper[0] <= edge * 1.001 and nominal[0] > paper[0] * 1.4


def test_a_returning_drone_flies_home_at_the_speed_limit_and_one_over_its_pad_is_not_pulled() -> None:
    """The way home's row (eq. 14 with the pad as target) asks less and less as the pad nears: a
    holder 0.2 m from its pad crawled off its object at 0.05 m/s and kept its heir out of d_sur
    for 5 s. With ``home_gain`` it flies at the gain times its offset (at most u_max), the row
    holding either way; a take-off or a landing held over the pad (``over_pad``) gets no pull."""
    field, search, prm = CFG.field.grid(), CFG.search.params(), CFG.controller.qp()
    pad, radius = np.array([1.25, 0.9]), 0.1
    p = pad + np.array([-0.2, -0.15])  # 0.25 m from its pad
    situation = Situation(
        p=p, E=1800.0, K_chg=25.0, pad=pad, avoid=np.zeros((0, 2)), cut=np.zeros((0, 2)),
        ties=np.zeros(0, dtype=bool), phi=None, target=pad,
    )
    team = SearchGlobals(n=1, phi_total=1.0, gamma=search.gamma)

    def fly(gain: float, over_pad: bool = False) -> np.ndarray:
        qp = CbfQp(dataclasses.replace(prm, home_gain=gain))
        step = control_step(qp, field, search, team, situation, CFG.controller.certify_margin, home_radius=radius, over_pad=over_pad)
        assert step.solution.ok
        u = step.solution.u
        offset = p - pad
        assert -2.0 * offset @ u + prm.beta_sur * (radius**2 - offset @ offset) >= prm.eps_lambda * step.solution.slack_lambda - 1e-6
        return u

    rows_alone, pulled, held = fly(0.0), fly(1.0), fly(1.0, over_pad=True)
    home = (pad - p) / np.hypot(*(pad - p))
    assert np.hypot(*pulled) == pytest.approx(0.25, rel=0.02)  # 1 /s times 0.25 m, within u_max
    assert pulled @ home == pytest.approx(np.hypot(*pulled), rel=1e-3)  # straight at the pad
    edge = prm.beta_sur * (0.25**2 - radius**2) / (2 * 0.25)  # what the row alone asks: 0.105 m/s
    assert np.hypot(*rows_alone) <= edge * 1.001
    assert held == pytest.approx(rows_alone, abs=1e-6)
    with pytest.raises(ConfigError, match="home_gain"):
        dataclasses.replace(prm, home_gain=-1.0)


def test_a_searching_drone_flies_its_search_share_up_the_gradient_and_still_holds_its_row() -> None:
    """J well above γ (a large shared ξ): the paper's minimum-norm QP hovers, the nominal
    velocity flies search_share · u_max along ∂J/∂p_i; the row holds either way."""
    u_max = CFG.controller.qp().u_max
    paper = _step("searching", qp=CbfQp(dataclasses.replace(CFG.controller.qp(), search_share=0.0)), sum_xi=50.0)
    assert np.linalg.norm(paper.solution.u) < 1e-6
    for share in (0.5, 1.0):
        step = _step("searching", qp=CbfQp(dataclasses.replace(CFG.controller.qp(), search_share=share)), sum_xi=50.0)
        u = step.solution.u
        # the octagon of the speed limit clips a diagonal gradient to its apothem
        assert share * u_max * np.cos(np.pi / 8) - 1e-6 <= np.linalg.norm(u) <= share * u_max + 1e-6
        assert float(u @ step.a) / (np.linalg.norm(u) * np.linalg.norm(step.a)) > 0.99  # along the gradient
        assert step.certificate.h_J_share >= 0.0 and step.solution.slack_lambda == pytest.approx(0.0, abs=1e-6)


def test_the_search_share_must_be_a_share_of_u_max() -> None:
    from gammawatch.errors import ConfigError

    with pytest.raises(ConfigError, match="search_share"):
        dataclasses.replace(CFG.controller.qp(), search_share=1.5)


def test_a_drone_takes_off_only_clear_of_flying_neighbours_measured_from_where_it_sits(tmp_path: Path) -> None:
    """The five-drone demo (pads 0.625 m apart then): d3 sat 0.24 m off its pad and climbed 0.38 m
    from d2 landing by the next pad, which was 0.61 m from d3's pad centre (beyond d_avd + margin = 0.6)."""
    cfg = demo_deployment(5, tmp_path, 4.0)
    c = Companion(cfg, "d3")
    pad = np.array(cfg.drones[2].pad)
    landing = pad + np.array([-0.61, 0.0])
    c.neighbours.put(drone_state(cfg, Clock(), id="d2", pos=tuple(landing), alt=0.32, fsm=Fsm.LANDING), time.monotonic())
    assert c.pad_clear(pad, time.monotonic())  # what the pad's centre showed
    assert not c.pad_clear(pad + np.array([-0.24, 0.0]), time.monotonic())  # where the drone is


def test_a_drone_taking_off_is_avoided_before_it_leaves_the_ground(tmp_path: Path) -> None:
    """The five-drone demo: one flew over a neighbour's pad while it armed there, and the
    neighbour climbed to 0.30 m of it."""
    cfg = demo_deployment(5, tmp_path, 4.0)
    c = Companion(cfg, "d5")
    pad = tuple(cfg.drones[2].pad)
    for fsm, flying in ((Fsm.CHARGING, False), (Fsm.TAKING_OFF, True)):
        c.neighbours.put(drone_state(cfg, Clock(), id="d3", seq=1 + int(flying), pos=pad, alt=0.0, fsm=fsm), time.monotonic())
        near = c.neighbours.near(np.array(pad) + np.array([0.0, 0.3]), time.monotonic())
        assert list(near.flying) == [flying], fsm


def test_the_pad_of_a_neighbour_going_home_is_kept_clear(tmp_path: Path) -> None:
    """The five-drone demo: a searcher over d2's pad walled d2 off it, 260 below E_min when it landed."""
    from gammawatch.companion.mission import State

    cfg = demo_deployment(5, tmp_path, 4.0)
    c = Companion(cfg, "d3")
    c.state = State(fsm=Fsm.RETURNING)  # its QP runs without φ: only the rows matter here
    pad2 = np.array(cfg.drones[1].pad)
    p = pad2 + np.array([0.4, 0.0])  # d3, 0.4 m from d2's pad
    d2 = tuple(p + np.array([0.0, 1.0]))  # d2, 1 m off
    for seq, fsm in enumerate((Fsm.AIRBORNE, Fsm.RETURNING), start=1):
        c.neighbours.put(drone_state(cfg, Clock(), id="d2", seq=seq, pos=d2, fsm=fsm), time.monotonic())
        c.velocity(p, np.zeros(2), 3000.0, cfg.controller.K_chg, time.monotonic(), None)
        reach = cfg.controller.d_avd + cfg.controller.avoid_margin
        h_avd = c.last_step.certificate.h_avd
        if fsm is Fsm.AIRBORNE:
            assert h_avd == pytest.approx(1.0 - reach**2, abs=0.02)  # d2 itself, 1 m off
        else:
            assert h_avd == pytest.approx(0.4**2 - reach**2, abs=0.02)  # d2's pad, 0.4 m off: kept clear


def test_a_companion_flies_against_the_bias_it_measures_and_reports_what_its_position_does(tmp_path: Path) -> None:
    """docs/design.md §6: told u, it sends u + b̂ (b̂ at most max_bias_correction); the velocity it
    uses and publishes is the reported one less what it flies against, the position's frame."""
    base = demo_deployment(3, tmp_path, 4.0)
    response = msgspec.structs.replace(base.companion.response, max_bias_correction=0.1)
    cfg = msgspec.structs.replace(base, companion=msgspec.structs.replace(base.companion, response=response))
    c = Companion(cfg, "d1")
    b = np.array([0.06, -0.08])  # the estimate reports 0.06 east, 0.08 south more than the position moves
    for k in range(80):  # 4 s hovering: the position still, the estimate drifting
        c.velocity_error.update(0.05 * k, np.zeros(2), b)
    np.testing.assert_allclose(c.velocity_error.bias, b, atol=1e-9)
    u = np.array([0.1, 0.0])
    sent = c.corrected(u)
    np.testing.assert_allclose(sent, u + b * 0.1 / np.linalg.norm(b))  # cut to the limit: 0.1 of its 0.1
    # settled on the setpoint, the estimate reports it; the position moves at u
    np.testing.assert_allclose(c.moving(sent), u)
    assert c.autopilot_speed_limit() == pytest.approx(cfg.controller.u_max + 0.1)
    off = Companion(base, "d1")  # the default: none flown, the limit u_max
    np.testing.assert_allclose(off.corrected(u), u)
    assert off.autopilot_speed_limit() == base.controller.u_max
    with pytest.raises(ConfigError, match="must not exceed max_velocity_error"):
        ResponseSection(max_bias_correction=0.2)


def test_a_companion_told_its_vehicle_overshoots_limits_its_speed_from_the_first_step(tmp_path: Path) -> None:
    """``companion.response.overshoot``: before any step is read the QP's speed limit is
    u_max / (1 + overshoot), as it is once the vehicle's own steps show that much (§6)."""
    base = demo_deployment(3, tmp_path, 4.0)
    response = msgspec.structs.replace(base.companion.response, overshoot=0.3)
    cfg = msgspec.structs.replace(base, companion=msgspec.structs.replace(base.companion, response=response))
    told, unknown = Companion(cfg, "d1"), Companion(base, "d1")
    assert told.responder.value.overshoot == 0.3 and unknown.responder.value.overshoot == 0.0
    from gammawatch.companion.mission import State

    p = np.array(cfg.drones[0].pad) + np.array([1.0, 1.0])  # 1.4 m from its pad: home at full speed
    for c in (told, unknown):
        c.state = State(fsm=Fsm.RETURNING)  # its QP runs without φ: only the way home and the rows
        c.velocity(p, np.zeros(2), 3000.0, cfg.controller.K_chg, time.monotonic(), None)
    speeds = {id(c): float(np.linalg.norm(c.last_step.solution.u)) for c in (told, unknown)}
    assert speeds[id(told)] <= cfg.controller.u_max / 1.3 + 1e-9 < speeds[id(unknown)], speeds
    with pytest.raises(ConfigError, match="must not exceed max_overshoot"):
        ResponseSection(overshoot=0.6, max_overshoot=0.5)
