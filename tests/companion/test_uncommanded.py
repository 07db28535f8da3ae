"""A neighbour nobody flies (a pilot's, or an autopilot's failsafe: OVERRIDDEN) is kept clear of
as it moves (docs/design.md §4): no row of its own keeps it from us, so the velocity its state
reports counts where it closes the pair, not only where it opens it. On PX4 SITL a drone whose
failsafe flew it home (Return) came to 0.25 m of a searcher, taken as still (issue 10)."""

from __future__ import annotations

import numpy as np
import pytest

from gammawatch.companion.control import SearchGlobals, Situation, control_step, opening
from gammawatch.companion.neighbours import Neighbours, avoided
from gammawatch.config import Deployment, DroneSection
from gammawatch.controller import CbfQp
from gammawatch.protocol import Fsm, SenderOrder
from helpers.states import Clock, drone_state

PADS = {"d1": (-1.25, -0.9), "d2": (1.25, -0.9)}
CFG = Deployment(drones=[DroneSection(id=k, pad=v, mavlink=f"udpin://127.0.0.1:{14540 + i}") for i, (k, v) in enumerate(PADS.items())])


def _closest(speed: float, fsm: Fsm, closing_counts: bool = True, seconds: float = 12.0) -> float:
    """d1 holds over (0, 0.3) (its task pulls it there); d2 flies west at ``speed`` along y = 0.3
    from x = 1.2, straight through it, in state ``fsm``. Lock-step, ṗ = u, 20 Hz; the least distance."""
    prm, field, search = CFG.controller.qp(), CFG.field.grid(), CFG.search.params()
    table = Neighbours("d1", R=search.R, max_age=CFG.ground.drone_timeout, coast_s=1.0,
                       order=SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0),
                       pads={k: np.array(v) for k, v in PADS.items()})
    qp, phi, clock = CbfQp(prm), np.full(field.shape, 0.5), Clock()
    team = SearchGlobals(n=1, phi_total=float(phi.sum()) * field.res**2, gamma=search.gamma, sum_xi=0.0, sum_a2=0.5)
    home, intruder, dt, closest = np.array([0.0, 0.3]), np.array([1.2, 0.3]), 0.05, np.inf
    p, t0 = home.copy(), clock.t
    for k in range(int(seconds / dt)):
        now = k * dt
        clock.t = t0 + now
        table.put(drone_state(CFG, clock, id="d2", seq=k + 1, pos=tuple(intruder), vel=(-speed, 0.0), fsm=fsm), received=now)
        kept = avoided(table.near(p, now), table.pads)
        window = field.window(p, search.R)
        situation = Situation(
            p=p, E=3500.0, K_chg=25.0, pad=np.array(PADS["d1"]), avoid=kept.positions, avoid_stops=kept.stops,
            avoid_vel=kept.velocities, avoid_cmd=kept.commands, avoid_closing=kept.closing if closing_counts else None,
            cut=np.zeros((0, 2)), ties=np.zeros(0, dtype=bool), phi=(window, phi[window.slices]), target=home,
        )
        u = control_step(qp, field, search, team, situation, CFG.controller.certify_margin).solution.u
        p, intruder = p + u * dt, intruder + np.array([-speed, 0.0]) * dt
        closest = min(closest, float(np.hypot(*(p - intruder))))
    return closest


def test_a_neighbour_a_failsafe_flies_at_us_is_kept_at_the_certified_distance() -> None:
    prm = CFG.controller.qp()
    certified = prm.d_avd + prm.avoid_margin
    # taken as still, as a drone its companion flies is (its own row would stop it), it flies
    # through the certified distance and d_avd: only the way back, once inside, pushes us out
    # (0.49 m at 0.12 m/s, 0.17 at 0.25, 0.10 at u_max)
    assert _closest(0.12, Fsm.OVERRIDDEN, closing_counts=False) < prm.d_avd
    assert _closest(0.25, Fsm.OVERRIDDEN, closing_counts=False) < prm.d_avd - 0.3
    # its closing counted, we give way ahead of it, up to the octagon's apothem (0.277 m/s), and
    # keep the certified distance from an intruder slower than that; at u_max, nearly
    assert _closest(0.12, Fsm.OVERRIDDEN) >= certified - 0.01
    assert _closest(0.25, Fsm.OVERRIDDEN) >= certified - 0.01
    assert _closest(prm.u_max, Fsm.OVERRIDDEN) >= certified - 0.02


def test_only_a_drone_nobody_flies_has_its_closing_counted() -> None:
    e = np.array([[1.0, 0.0], [1.0, 0.0]])
    towards = np.array([[-0.2, 0.0], [-0.2, 0.0]])
    rate = opening(np.zeros(2), e, towards, 0.3, np.array([True, False]))
    assert rate[0] == pytest.approx(2 * 1.0 * -0.2) and rate[1] == 0.0
    assert opening(np.zeros(2), e, np.array([[-2.0, 0.0], [2.0, 0.0]]), 0.3, np.array([True, True])) == pytest.approx([-0.6, 0.6])
    # a drone its companion flies, closing, is taken as still: its own row stops it
    assert _closest(0.12, Fsm.AIRBORNE) == pytest.approx(_closest(0.12, Fsm.OVERRIDDEN, closing_counts=False), abs=1e-6)
