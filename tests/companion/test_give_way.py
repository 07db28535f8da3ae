"""Giving way to a drone whose energy certificate fails (docs/design.md §4, the hour's soak of issue 13)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gammawatch.companion.control import SearchGlobals, Situation, clear_of, control_step
from gammawatch.companion.energy import gauge_step
from gammawatch.companion.neighbours import Neighbours, avoided
from gammawatch.config import Deployment, DroneSection
from gammawatch.controller import CbfQp
from gammawatch.protocol import Certificate, Fsm, SenderOrder
from gammawatch.response import Response
from helpers.states import Clock, drone_state

REACH = 0.6 + 0.1  # d_avd + avoid_margin + give_way_beyond, the defaults


def test_a_drone_ahead_on_a_way_home_leaves_it_sideways_and_one_behind_or_beside_stays() -> None:
    way = np.array([[[0.0, 0.0], [0.0, -2.0]]])  # a neighbour at the origin flying south to its pad
    assert clear_of(np.array([0.2, -0.5]), way, REACH, 1.0) == pytest.approx([1.0, 0.0])  # east of its line: east
    assert clear_of(np.array([-0.3, -0.8]), way, REACH, 1.0) == pytest.approx([-1.0, 0.0])
    # squarely on the line: to the neighbour's right (west, flying south), the same side for both of a pair
    assert clear_of(np.array([0.0, -0.5]), way, REACH, 1.0) == pytest.approx([-1.0, 0.0])
    # on its end (over its pad): straight on
    assert clear_of(np.array([0.0, -0.8]), np.array([[[0.0, 0.0], [0.0, -0.8]]]), REACH, 1.0) == pytest.approx([0.0, -1.0])
    assert clear_of(np.array([0.0, 0.5]), way, REACH, 1.0) is None  # behind it
    assert clear_of(np.array([0.75, -0.5]), way, REACH, 1.0) is None  # wide of the corridor
    assert clear_of(np.array([0.2, -1.5]), way, REACH, 1.0) is None  # beyond the first metre of it
    two = np.array([[[0.0, 0.0], [0.0, -2.0]], [[1.0, -0.5], [-2.0, -0.5]]])  # and one flying west
    away = clear_of(np.array([0.2, -0.6]), two, REACH, 1.0)
    assert away is not None and away[0] > 0 and away[1] < 0 and np.hypot(*away) == pytest.approx(1.0)


def _deadlock(give_way: bool, seconds: float = 30.0) -> tuple[dict[str, float], float]:
    """The soak's three (issue 13, 3062 s): d4 and d5 pulled home, each way home walled off by
    the other and by d8 over its object. Lock-step, ṗ = u; when each reached its pad, and the
    closest pair."""
    pads = {"d4": (1.36, -0.9), "d5": (-1.36, 0.9), "d8": (1.36, 0.9)}
    cfg = Deployment(drones=[DroneSection(id=k, pad=v, mavlink=f"udpin://127.0.0.1:{14540 + i}") for i, (k, v) in enumerate(pads.items())])
    prm = dataclasses.replace(cfg.controller.qp(), give_way=give_way)
    field, search = cfg.field.grid(), cfg.search.params()
    pos = {"d4": np.array([1.18, 1.00]), "d5": np.array([1.50, 0.48]), "d8": np.array([0.89, 0.45])}
    E = {"d4": 1900.0, "d5": 2060.0, "d8": 3500.0}  # h_chg ≈ +7 each: their energy rows just bind
    K, dt, obj = 25.0, 0.05, np.array([0.8, 0.5])
    phi = np.full(field.shape, 0.5)
    team = SearchGlobals(n=3, phi_total=float(phi.sum()) * field.res**2, gamma=search.gamma, sum_xi=1.0, sum_a2=0.5)
    qps = {k: CbfQp(prm) for k in pos}
    home: dict[str, float] = {}
    closest = np.inf
    for step in range(int(seconds / dt)):
        moved = {}
        for me, p in pos.items():
            if me in home:
                moved[me] = p
                continue
            others = [o for o in pos if o != me and o not in home]
            hc = {  # eq. 10 as each broadcasts it
                o: E[o] - prm.E_min - K * prm.energy_margin_s - K / prm.k_chg * (np.hypot(*(pos[o] - pads[o])) - prm.d_chg)
                for o in others
            }
            window = field.window(p, search.R)
            situation = Situation(
                p=p, E=E[me], K_chg=K, pad=np.array(pads[me]), avoid=np.array([pos[o] for o in others]).reshape(-1, 2),
                cut=np.zeros((0, 2)), ties=np.zeros(0, dtype=bool), phi=(window, phi[window.slices]),
                target=obj if me == "d8" else None,
                # as Neighbours gives them: those whose energy certificate fails (h_chg below a gauge step)
                ways_home=np.array([[pos[o], pads[o]] for o in others if hc[o] < -gauge_step(cfg.companion.E_full)]).reshape(-1, 2, 2),
            )
            moved[me] = p + control_step(qps[me], field, search, team, situation, cfg.controller.certify_margin).solution.u * dt
            E[me] -= K * dt
            if me != "d8" and np.hypot(*(moved[me] - pads[me])) <= prm.d_chg:
                home[me] = round(step * dt, 2)
        pos = moved
        up = [k for k in pos if k not in home]
        closest = min([closest] + [float(np.hypot(*(pos[a] - pos[b]))) for a in up for b in up if a < b])
        if len(home) == 2:
            break
    return home, closest


def test_the_soaks_deadlock_of_three_is_broken_by_the_holder_giving_way() -> None:
    stuck, _ = _deadlock(give_way=False)
    assert len(stuck) < 2, "the scenario no longer deadlocks without giving way: it tests nothing"
    home, closest = _deadlock(give_way=True)
    assert set(home) == {"d4", "d5"}, f"not both home in 30 s: {home}"
    assert closest >= 0.6 - 0.01  # d_avd + avoid_margin, to the discrete step's error


def test_a_drone_sent_home_itself_does_not_give_way_and_the_task_yields_only_while_in_the_way() -> None:
    cfg = Deployment()
    field, search, prm = cfg.field.grid(), cfg.search.params(), cfg.controller.qp()
    phi = np.full(field.shape, 0.5)
    team = SearchGlobals(n=2, phi_total=float(phi.sum()) * field.res**2, gamma=search.gamma, sum_xi=1.0, sum_a2=0.5)
    p = np.array([0.0, -0.4])
    window = field.window(p, search.R)

    def step(E: float, way: tuple, given: bool = True) -> np.ndarray:
        situation = Situation(
            p=p, E=E, K_chg=25.0, pad=np.array([-1.0, -1.0]), avoid=np.array([way[0]]), cut=np.zeros((0, 2)),
            ties=np.zeros(0, dtype=bool), phi=(window, phi[window.slices]), target=np.array([0.0, -0.4]),
            ways_home=np.array([way]) if given else None,
        )
        return control_step(CbfQp(prm), field, search, team, situation, cfg.controller.certify_margin).solution.u

    ahead = ((0.05, 0.4), (0.05, -1.2))  # a neighbour 0.8 m north flying south, just east of p's line
    u = step(4000.0, ahead)
    assert u[0] < -0.2  # the holder leaves its object westward, at nearly u_max
    assert np.hypot(*step(4000.0, ((0.05, 0.4), (0.05, 1.2)))) < 0.05  # flying away from it: holds its object
    # its own energy row binds (h_chg = 10 ≤ K/β₃): it flies as if the neighbour's way were not given
    low = 1500.0 + 25.0 * 5.0 + 25.0 / 0.15 * (np.hypot(1.0, 0.6) - 0.3) + 10.0
    assert step(low, ahead) == pytest.approx(step(low, ahead, given=False), abs=1e-6)
    assert not np.allclose(step(4000.0, ahead), step(4000.0, ahead, given=False), atol=0.1)


def test_neighbours_lists_the_ways_home_of_the_drones_whose_energy_certificate_fails() -> None:
    cfg, clock = Deployment(), Clock()
    pads = {f"d{k}": np.array([k - 4.0, -1.0]) for k in range(2, 9)}
    order = SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0)
    q = cfg.controller

    def prior(p: np.ndarray, pad: np.ndarray, E: float) -> float:
        return E - q.E_min - q.K_chg * q.energy_margin_s - q.K_chg / q.k_chg * (float(np.hypot(*(p - pad))) - q.d_chg)

    table = Neighbours("d1", R=0.6, max_age=1.0, order=order, pads=pads, h_chg=prior, failing_below=-40.0)

    def heard(drone: str, pos: tuple[float, float], h_chg: float | None, E: float = 1500.0, **change) -> None:
        state = drone_state(cfg, clock, id=drone, pos=pos, E=E, cert=Certificate(h_J_share=0.0, h_chg=h_chg), **change)
        table.put(state, received=0.0)

    heard("d2", (0.3, 0.0), -45.0, fsm=Fsm.RETURNING)
    heard("d3", (-0.3, 0.0), -80.0)  # searching still, its row violated: walled off its way home
    heard("d8", (0.25, -0.25), -20.0)  # riding h_chg = 0, a gauge step down: it climbs back by itself
    heard("d4", (0.0, 0.3), 10.0, fsm=Fsm.RETURNING)  # sent home early by the rota: no hurry
    heard("d5", (0.0, -0.3), -80.0, alt=0.0, fsm=Fsm.LANDING)  # on the ground
    heard("d6", (0.2, 0.2), None)  # a tick without a step says nothing
    heard("d7", (-0.2, 0.2), -300.0, E=3900.0)  # a claim its charge belies (a forged state)
    ways = table.near(np.zeros(2), now=0.0).ways_home
    assert ways.tolist() == [[[0.3, 0.0], [-2.0, -1.0]], [[-0.3, 0.0], [-1.0, -1.0]]]  # d2 and d3, by id


def _yields(p: tuple[float, float], way: tuple, giving_way: bool = False, velocity_error: float = 0.0) -> bool:
    cfg = Deployment()
    field, search, prm = cfg.field.grid(), cfg.search.params(), cfg.controller.qp()
    phi = np.full(field.shape, 0.5)
    team = SearchGlobals(n=2, phi_total=float(phi.sum()) * field.res**2, gamma=search.gamma, sum_xi=1.0, sum_a2=0.5)
    window = field.window(np.array(p), search.R)
    situation = Situation(
        p=np.array(p), E=4000.0, K_chg=25.0, pad=np.array([-1.0, -1.0]), avoid=np.array([way[0]]), cut=np.zeros((0, 2)),
        ties=np.zeros(0, dtype=bool), phi=(window, phi[window.slices]), ways_home=np.array([way]), giving_way=giving_way,
        response=Response(0.0, velocity_error=velocity_error),
    )
    return control_step(CbfQp(prm), field, search, team, situation, cfg.controller.certify_margin).gave_way


def test_a_drone_pinned_at_the_fence_keeps_its_task_and_one_giving_way_leaves_by_a_wider_corridor() -> None:
    x_max = Deployment().field.grid().x_max
    south = ((x_max - 0.5, 0.8), (x_max - 0.5, -1.0))  # a neighbour flying south 0.5 m inside the east side
    assert _yields((x_max - 0.8, 0.0), south)  # west of its line, room to the west: it gives way
    assert not _yields((x_max - 0.1, 0.0), south)  # east of it, 5 cm from the fence row: nowhere to go
    # 0.75 m off the line: outside the corridor (0.7 m), inside the one it leaves by (0.8 m)
    assert not _yields((x_max - 1.25, 0.0), south)
    assert _yields((x_max - 1.25, 0.0), south, giving_way=True)


def test_the_room_to_give_way_is_measured_to_the_set_the_fence_rows_hold() -> None:
    """0.3 m east of the line, 0.2 m from the east side: 0.15 m of room past the fence margin,
    but 0.05 m past the margin and a velocity error's δ/β₄ = 0.1 m, where its rows let it go no further."""
    x_max = Deployment().field.grid().x_max
    south = ((x_max - 0.5, 0.8), (x_max - 0.5, -1.0))
    assert _yields((x_max - 0.2, 0.0), south)
    assert not _yields((x_max - 0.2, 0.0), south, velocity_error=0.1)


def test_a_searcher_on_the_way_home_of_a_drone_fallen_silent_keeps_clear_of_its_vehicle() -> None:
    """The fault mission: d3 searched over d6's pad when d6's companion was killed, inside the
    corridor of d6's way home. There the row of the path's nearest point only asks it out, slowly,
    across the corridor; along it d3 flew to 0.45 m of d6's hovering vehicle (d_avd 0.5). Here,
    with the vehicle's lag (τ = 0.45 s, as identified in the demo) and nothing else kept clear,
    0.43 m; with the vehicle kept clear on its own, 0.609."""
    pads = {"d3": (-1.25, -0.9), "d6": (0.95, 0.9)}
    cfg = Deployment(drones=[DroneSection(id=k, pad=v, mavlink=f"udpin://127.0.0.1:{14540 + i}") for i, (k, v) in enumerate(pads.items())])
    prm, field, search = cfg.controller.qp(), cfg.field.grid(), cfg.search.params()
    table = Neighbours("d3", R=search.R, max_age=cfg.ground.drone_timeout, coast_s=1.0,
                       order=SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0),
                       pads={k: np.array(v) for k, v in pads.items()})
    vehicle = np.array([0.92, -0.39])  # hovering: its companion died a while ago
    table.put(drone_state(cfg, Clock(), id="d6", pos=tuple(vehicle)), received=0.0)
    p, v, tau, qp, closest = np.array([1.0, 0.4]), np.zeros(2), 0.45, CbfQp(prm), np.inf
    phi = np.full(field.shape, 0.5)
    team = SearchGlobals(n=2, phi_total=float(phi.sum()) * field.res**2, gamma=search.gamma, sum_xi=1.0, sum_a2=0.5)
    for k in range(200):  # 10 s, its surveillance target beyond the vehicle
        near = table.near(p, now=5.0 + 0.05 * k)
        assert near.silent.all()
        avoid, stops, vel, cmd, closing = avoided(near, table.pads)  # as the companion keeps them clear
        window = field.window(p, search.R)
        situation = Situation(
            p=p, E=3500.0, K_chg=25.0, pad=np.array(pads["d3"]), avoid=avoid, avoid_stops=stops, avoid_vel=vel,
            avoid_cmd=cmd, avoid_closing=closing, v=v, response=Response(tau),
            cut=np.zeros((0, 2)), ties=np.zeros(0, dtype=bool), phi=(window, phi[window.slices]), target=np.array([0.9, -0.9]),
        )
        u = control_step(qp, field, search, team, situation, cfg.controller.certify_margin).solution.u
        for _ in range(10):  # a first-order vehicle, at 200 Hz
            v = v + (u - v) * 0.005 / tau
            p = p + v * 0.005
        closest = min(closest, float(np.hypot(*(p - vehicle))))
    assert closest >= prm.d_avd + prm.avoid_margin - 0.01, closest
