"""The fence rows hold Q shrunk by δ/β₄ more (docs/design.md §6): a velocity error of δ then
leaves the drone inside Q, where it carried it δ/β₄ beyond the row's boundary (issue 10)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gammawatch.companion.control import SearchGlobals, Situation, control_step
from gammawatch.config import Deployment
from gammawatch.controller import CbfQp
from gammawatch.response import Response, VelocityError, flown_against

CFG = Deployment()


def _farthest_east(error_margin: bool, delta: float = 0.1, seconds: float = 12.0) -> float:
    """A drone told to a point past the east side of Q, its vehicle flying δ east of what it is
    told (PX4's estimate bias: it reports less outward velocity than it flies), δ known."""
    field, search = CFG.field.grid(), CFG.search.params()
    prm = dataclasses.replace(CFG.controller.qp(), fence_error_margin=error_margin)
    qp, phi = CbfQp(prm), np.full(field.shape, 0.5)
    team = SearchGlobals(n=1, phi_total=float(phi.sum()) * field.res**2, gamma=search.gamma, sum_xi=0.0, sum_a2=0.5)
    p, dt, farthest = np.array([field.x_max - 0.6, 0.0]), 0.05, -np.inf
    for _ in range(int(seconds / dt)):
        window = field.window(p, search.R)
        situation = Situation(
            p=p, E=4000.0, K_chg=25.0, pad=np.array([0.0, 0.0]), avoid=np.zeros((0, 2)), cut=np.zeros((0, 2)),
            ties=np.zeros(0, dtype=bool), phi=(window, phi[window.slices]), target=np.array([field.x_max + 1.0, 0.0]),
            response=Response(0.0, velocity_error=delta),
        )
        u = control_step(qp, field, search, team, situation, CFG.controller.certify_margin).solution.u
        p = p + (u + np.array([delta, 0.0])) * dt
        farthest = max(farthest, float(p[0]))
    return farthest - field.x_max  # m beyond Q's east side (negative: inside)


def test_a_velocity_error_no_longer_carries_the_drone_out_of_q() -> None:
    beyond = _farthest_east(error_margin=False)
    assert beyond == pytest.approx(0.1 - CFG.controller.fence_margin, abs=0.01)  # δ/β₄ past the row's edge
    inside = _farthest_east(error_margin=True)
    assert inside == pytest.approx(-CFG.controller.fence_margin, abs=0.01)  # at the fence margin, in Q
    assert _farthest_east(error_margin=True, delta=0.0) == pytest.approx(-CFG.controller.fence_margin, abs=0.01)


BIAS = 0.13  # m/s: above δ's cap, below the way back (u_max / 2 on the octagon: 0.139)


def _farthest_east_wandering(hold_s: float, seconds: float = 16.0, correction: float = 0.0) -> float:
    """As above, with δ measured in the loop (``VelocityError``) from a bias that wanders as PX4
    SIH's does (docs/px4.md): 0.13 m/s while the drone is far from the fence, none as it nears it,
    0.13 again once there. The vehicle reports flying what it is told; it flies that plus the bias.
    ``correction``: up to this much of the bias measured is flown against (``flown_against``)."""
    field, search = CFG.field.grid(), CFG.search.params()
    qp, phi = CbfQp(CFG.controller.qp()), np.full(field.shape, 0.5)
    team = SearchGlobals(n=1, phi_total=float(phi.sum()) * field.res**2, gamma=search.gamma, sum_xi=0.0, sum_a2=0.5)
    r = CFG.companion.response
    est = VelocityError(r.velocity_error_window_s, r.max_velocity_error, hold_s)
    p, sent, c, dt, farthest = np.array([field.x_max - 2.0, 0.0]), np.zeros(2), np.zeros(2), 0.05, -np.inf
    for k in range(int(seconds / dt)):
        t = k * dt
        window = field.window(p, search.R)
        situation = Situation(
            p=p, E=4000.0, K_chg=25.0, pad=np.array([0.0, 0.0]), avoid=np.zeros((0, 2)), cut=np.zeros((0, 2)),
            ties=np.zeros(0, dtype=bool), phi=(window, phi[window.slices]), target=np.array([field.x_max + 1.0, 0.0]),
            response=Response(0.0, velocity_error=est.update(t, p, sent, c)),  # it reports flying what it was told
        )
        u = control_step(qp, field, search, team, situation, CFG.controller.certify_margin).solution.u
        sent = flown_against(u, est.bias, correction)
        c = sent - u
        bias = BIAS if t < 3.0 or t >= 9.0 else 0.0
        p = p + (sent + np.array([bias, 0.0])) * dt
        farthest = max(farthest, float(p[0]))
    return farthest - field.x_max


def test_the_largest_velocity_error_of_the_last_half_minute_keeps_a_wandering_bias_inside_q() -> None:
    # the latest window alone reads no error as the drone nears the fence, and the bias's return
    # carries it out before a window shows it
    assert _farthest_east_wandering(hold_s=0.0) > 0.01
    # the peak it showed earlier in the flight is held: it stays in Q throughout, and comes to rest
    # where the ISS bound puts it, e/β₄ beyond the rows' boundary at fence_margin + δ/β₄ (δ at its cap)
    q, r = CFG.controller, CFG.companion.response
    rest = -(q.fence_margin + (r.max_velocity_error - BIAS) / q.beta_fence)
    assert _farthest_east_wandering(hold_s=30.0) == pytest.approx(rest, abs=0.005)


def test_the_bias_flown_against_keeps_a_wandering_bias_inside_q_and_leaves_only_its_steps() -> None:
    # the bias above δ's cap: certified alone, the latest window lets it out (above); flown
    # against up to that cap (max_bias_correction ≤ max_velocity_error), the drone stays in Q
    # on the latest window alone
    assert _farthest_east_wandering(hold_s=0.0, correction=0.1) < 0.0
    # held, certified alone the drone comes to rest (bias − δ_cap)/β₄ beyond the rows' boundary;
    # flown against, only the bias's step carries it beyond (until a window shows the step), by
    # 4 cm here, and it rests on the boundary: its farthest is 8 cm further in
    alone, against = _farthest_east_wandering(hold_s=30.0), _farthest_east_wandering(hold_s=30.0, correction=0.1)
    q, r = CFG.controller, CFG.companion.response
    boundary = -(q.fence_margin + r.max_velocity_error / q.beta_fence)
    assert against > boundary  # the step is seen: the correction lags its window
    assert against < alone - 0.08
