"""Avoidance counts what a neighbour's own motion opens (docs/design.md §4): faster behind one
flying away, and no closer when it turns back."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gammawatch.companion.control import SearchGlobals, Situation, control_step, opening
from gammawatch.config import Deployment
from gammawatch.controller import CbfQp
from gammawatch.response import Response

CFG = Deployment()
TAU, DT = 0.45, 0.05  # the built-in vehicles' identified time constant; the control period


def test_only_what_a_neighbour_opens_is_counted_at_most_at_u_max() -> None:
    p = np.zeros(2)
    others = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    vel = np.array([[0.2, 0.5], [0.0, -0.2], [0.0, 0.0]])  # away (and across), towards, still
    assert opening(p, others, vel, 0.3) == pytest.approx([0.4, 0.0, 0.0])
    assert opening(p, others[:1], np.array([[2.0, 0.0]]), 0.3) == pytest.approx([0.6])  # a state's claim, capped


def _chase(credit: bool, turn_at: float | None, seconds: float = 6.0, claim: np.ndarray | None = None) -> tuple[float, float]:
    """A leader flies east from its object at its speed limit, a chaser 0.8 m behind flies to the
    object (an heir after a hand-over); at ``turn_at`` the leader turns back west into the
    chaser. Both first-order vehicles (τ 0.45 s), each stepping on the other's state of the
    previous tick; ``claim``: what the leader's states say its velocity and command are,
    whatever it flies. When the chaser came within d_sur of the object, and the closest pair."""
    field, search = CFG.field.grid(), CFG.search.params()
    prm = dataclasses.replace(CFG.controller.qp(), credit_receding=credit)
    phi = np.full(field.shape, 0.5)
    team = SearchGlobals(n=2, phi_total=float(phi.sum()) * field.res**2, gamma=search.gamma, sum_xi=1.0, sum_a2=0.5)
    p = {"lead": np.array([-0.6, 0.0]), "chase": np.array([-1.4, 0.0])}
    v = {k: np.zeros(2) for k in p}
    cmd = {k: np.zeros(2) for k in p}
    qps = {k: CbfQp(prm) for k in p}
    goal = {"lead": np.array([1.4, 0.0]), "chase": np.array([-0.6, 0.0])}  # where the leader was
    reached, closest = np.inf, np.inf
    for k in range(int(seconds / DT)):
        if turn_at is not None and k * DT >= turn_at:
            goal["lead"] = np.array([-1.6, 0.0])
        heard = {n: (p[n].copy(), v[n].copy(), cmd[n].copy()) for n in p}  # last tick's states
        if claim is not None:
            heard["lead"] = (p["lead"].copy(), claim, claim)
        for me, other in (("lead", "chase"), ("chase", "lead")):
            q, qv, qcmd = heard[other]
            window = field.window(p[me], search.R)
            situation = Situation(
                p=p[me], E=4000.0, K_chg=25.0, pad=goal[me], avoid=q[None], cut=np.zeros((0, 2)), ties=np.zeros(0, dtype=bool),
                phi=(window, phi[window.slices]), target=goal[me], v=v[me], response=Response(TAU),
                avoid_stops=(q + TAU * qv)[None], avoid_vel=qv[None], avoid_cmd=qcmd[None],
            )
            cmd[me] = control_step(qps[me], field, search, team, situation, CFG.controller.certify_margin).solution.u
        for n in p:
            v[n] = v[n] + (cmd[n] - v[n]) * DT / TAU
            p[n] = p[n] + v[n] * DT
        closest = min(closest, float(np.hypot(*(p["lead"] - p["chase"]))))
        if reached == np.inf and np.hypot(*(p["chase"] - goal["chase"])) <= prm.d_sur:
            reached = round(k * DT, 2)
    return reached, closest


def test_a_drone_behind_one_flying_away_follows_it_sooner() -> None:
    still, _ = _chase(credit=False, turn_at=None)
    counted, closest = _chase(credit=True, turn_at=None)
    assert counted < still - 0.3, (counted, still)
    assert closest >= CFG.controller.d_avd + CFG.controller.avoid_margin - 0.01


@pytest.mark.parametrize("turn_at", [1.0, 2.0, 3.0])
def test_a_leader_turning_back_into_its_follower_comes_no_closer_than_the_certified_distance(turn_at: float) -> None:
    """Measured: 0.612–0.652 m counted, 0.627–0.652 m with the paper's rows (turning at 1–4 s)."""
    _, paper = _chase(credit=False, turn_at=turn_at)
    _, closest = _chase(credit=True, turn_at=turn_at)
    assert closest >= CFG.controller.d_avd + CFG.controller.avoid_margin - 0.01, (closest, paper)


@pytest.mark.parametrize("turn_at", [1.0, 2.0, 3.0])
def test_a_leader_that_claims_to_fly_away_while_it_turns_back_brings_no_pair_inside_d_avd(turn_at: float) -> None:
    """The credit is at most β₂h: the row holds ḣ ≥ −2β₂h whatever a state claims (uncapped, a
    claimed u_max away brought the pair to 0.55 m a tick late, 0.51 m eight ticks late)."""
    _, closest = _chase(credit=True, turn_at=turn_at, claim=np.array([0.3, 0.0]))
    assert closest >= CFG.controller.d_avd + CFG.controller.avoid_margin / 2  # measured 0.590–0.647 m
