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


def test_an_early_take_off_is_called_only_while_the_team_is_below_what_it_sustains() -> None:
    rota = RotaPlanner(Duty(drones=3, t_flight=100, t_charge=50, t_turnaround=15), E_min=1500, E_go=3000, K_chg=25)
    # ⌊3 · 100/165⌋ = 1: with nobody searching, the most charged drone on a pad from E_go is called
    empty = _team(d1=(Fsm.CHARGING, 3100), d2=(Fsm.CHARGING, 3500), d3=(Fsm.CHARGING, 2000))
    assert rota.calls(0.0, empty).take_off == ["d2"]
    assert rota.calls(1.0, empty).take_off == ["d2"]  # the call stands (a lost message loses nothing)
    # and stands when d1 has charged past d2 meanwhile: the call is d2's, nobody else is called
    # (on the same team any planner that forgot its calls would call d2 again: a test audit's)
    overtaken = _team(d1=(Fsm.CHARGING, 3600), d2=(Fsm.CHARGING, 3550), d3=(Fsm.CHARGING, 2000))
    assert rota.calls(1.5, overtaken).take_off == ["d2"]
    climbing = _team(d1=(Fsm.CHARGING, 3100), d2=(Fsm.TAKING_OFF, 3500), d3=(Fsm.CHARGING, 2000))
    assert rota.calls(2.0, climbing).take_off == []  # one up: nothing to fill
    surveilling = [drone_state(CFG, id="d1", fsm=Fsm.AIRBORNE, E=3000, delta=1),
                   *_team(d2=(Fsm.CHARGING, 3200), d3=(Fsm.CHARGING, 2000))]
    assert rota.calls(3.0, surveilling).take_off == ["d2"]  # the one up surveils: nobody searches
    low = _team(d1=(Fsm.CHARGING, 2900), d2=(Fsm.CHARGING, 2500), d3=(Fsm.CHARGING, 2000))
    assert rota.calls(10.0, low).take_off == []  # nobody at E_go yet


def test_two_drones_that_would_land_together_are_split_by_an_early_return() -> None:
    rota = RotaPlanner(Duty(drones=3, t_flight=100, t_charge=50, t_turnaround=15), E_min=1500, E_go=3000, K_chg=25)
    # 20 s and 28 s of flight left: they would charge together; d1, a quarter flight from E_min, goes home
    team = _team(d1=(Fsm.AIRBORNE, 2000), d2=(Fsm.AIRBORNE, 2200), d3=(Fsm.CHARGING, 3000))
    assert rota.calls(0.0, team).go_home == ["d1"]
    apart = _team(d1=(Fsm.AIRBORNE, 1600), d2=(Fsm.AIRBORNE, 3500), d3=(Fsm.CHARGING, 3000))
    assert rota.calls(0.0, apart).go_home == []  # 80 s apart: nothing to do
    early = _team(d1=(Fsm.AIRBORNE, 2500), d2=(Fsm.AIRBORNE, 2700), d3=(Fsm.CHARGING, 3000))
    assert rota.calls(0.0, early).go_home == []  # close, but 40 s of flight would be lost: not yet
