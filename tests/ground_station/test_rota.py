"""The charging rota spreads the team's charging (issue 11, 3)."""

from __future__ import annotations

import math

from gammawatch.config import Deployment
from gammawatch.protocol import Fsm
from ground_station.rota import Duty, RotaPlanner
from helpers.hostile import drone_state

CFG = Deployment()


def test_the_duty_cycle_of_the_demo() -> None:
    rota = RotaPlanner.of(CFG)  # 2500 E of flight at 25 E/s, of charge at 50 E/s, 15 s turnaround
    assert rota.duty.t_flight == 100.0 and rota.duty.t_charge == 50.0
    assert math.isclose(rota.duty.airborne, 3 * 100 / 165) and math.isclose(rota.duty.min_gap, 55.0)


def _team(**fsm_E):
    return [drone_state(CFG, id=d, fsm=f, E=E) for d, (f, E) in fsm_E.items()]


def test_take_offs_are_called_one_per_slot_while_fewer_than_the_fleet_keeps_up() -> None:
    rota = RotaPlanner(Duty(drones=3, t_flight=100, t_charge=50, t_turnaround=15), E_min=1500, E_go=4000, K_chg=25)
    charged = _team(d1=(Fsm.CHARGING, 4000), d2=(Fsm.CHARGING, 4000), d3=(Fsm.CHARGING, 4000))
    assert rota.calls(0.0, charged).take_off == ["d1"]
    assert rota.calls(1.0, charged).take_off == ["d1"]  # the call stands (a lost message loses nothing)
    up = _team(d1=(Fsm.TAKING_OFF, 4000), d2=(Fsm.CHARGING, 4000), d3=(Fsm.CHARGING, 4000))
    assert rota.calls(30.0, up).take_off == []  # ⌊m⌋ = 1 is up: the next slot is min_gap = 55 s after
    assert rota.calls(56.0, up).take_off == ["d2"]
    fresh = RotaPlanner(rota.duty, E_min=1500, E_go=4000, K_chg=25)
    surveilling = _team(d1=(Fsm.AIRBORNE, 3000), d2=(Fsm.CHARGING, 4000), d3=(Fsm.CHARGING, 4000))
    surveilling[0] = drone_state(CFG, id="d1", fsm=Fsm.AIRBORNE, E=3000, delta=1)
    fresh.last_call = 50.0  # a take-off 10 s ago
    assert fresh.calls(60.0, surveilling).take_off == ["d2"]  # nobody searches: at once, no slot needed
    two_up = _team(d1=(Fsm.AIRBORNE, 3000), d2=(Fsm.AIRBORNE, 3900), d3=(Fsm.CHARGING, 4000))
    assert rota.calls(200.0, two_up).take_off == []  # ⌈3 · 100/165⌉ = 2 already up: d3 waits
    not_charged = _team(d1=(Fsm.AIRBORNE, 3000), d2=(Fsm.CHARGING, 3900), d3=(Fsm.CHARGING, 2000))
    assert rota.calls(300.0, not_charged).take_off == []  # below E_go


def test_two_drones_that_would_land_together_are_split_by_an_early_return() -> None:
    rota = RotaPlanner(Duty(drones=3, t_flight=100, t_charge=50, t_turnaround=15), E_min=1500, E_go=4000, K_chg=25)
    # 40 s and 48 s of flight left: they would charge together; d1 goes home now
    team = _team(d1=(Fsm.AIRBORNE, 2500), d2=(Fsm.AIRBORNE, 2700), d3=(Fsm.CHARGING, 3000))
    assert rota.calls(0.0, team).go_home == ["d1"]
    apart = _team(d1=(Fsm.AIRBORNE, 1600), d2=(Fsm.AIRBORNE, 3500), d3=(Fsm.CHARGING, 3000))
    assert rota.calls(0.0, apart).go_home == []  # 80 s apart: nothing to do
    early = _team(d1=(Fsm.AIRBORNE, 3800), d2=(Fsm.AIRBORNE, 3900), d3=(Fsm.CHARGING, 3000))
    assert rota.calls(0.0, early).go_home == []  # close, but far from E_min yet: not a whole flight lost
