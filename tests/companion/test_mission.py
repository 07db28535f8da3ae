"""Algorithm 1 and its failsafes as a transition function: every path a drone can take."""

from __future__ import annotations

from dataclasses import replace

import pytest

from companion.mission import Command, Rules, Seen, State, advance
from gammawatch.protocol import Fsm

RULES = Rules(E_min=1500, E_max=4000, d_chg=0.3, altitude=1.2, ground_timeout=1.0, hold_timeout=5.0)
GROUND = Seen(t=0.0, link_ok=True, on_ground=True, armed=False, commanded=False, alt=0.0, E=4000, pad_distance=0.0, ground_age=0.1)
AIR = replace(GROUND, on_ground=False, armed=True, commanded=True, alt=1.2, E=3000, pad_distance=1.0)


def run(state: State, *seen: Seen) -> tuple[State, list[Command | None]]:
    commands = []
    for s in seen:
        state, c = advance(state, s, RULES)
        commands.append(c)
    return state, commands


def test_a_charged_drone_takes_off_and_starts_offboard_at_altitude() -> None:
    state, commands = run(
        State(), GROUND, GROUND, replace(AIR, t=1, alt=0.5, commanded=False), replace(AIR, t=2, alt=1.15, commanded=False),
    )
    assert state.fsm is Fsm.AIRBORNE
    assert commands == [None, Command.TAKE_OFF, None, Command.START_OFFBOARD]


def test_a_take_off_that_never_happens_is_tried_again() -> None:
    state, commands = run(State(), GROUND, replace(GROUND, t=1))
    assert state.fsm is Fsm.TAKING_OFF
    state, commands = run(state, replace(GROUND, t=60), replace(GROUND, t=121.5))
    assert state.fsm is Fsm.CHARGING and commands == [None, None]
    state, commands = run(state, replace(GROUND, t=122))
    assert state.fsm is Fsm.TAKING_OFF and commands == [Command.TAKE_OFF]


def test_an_empty_drone_charges_until_E_max() -> None:
    state, commands = run(State(), replace(GROUND, E=3000), replace(GROUND, t=1, E=3999))
    assert state.fsm is Fsm.CHARGING and commands == [None, None]
    state, commands = run(state, replace(GROUND, t=2, E=4000))
    assert state.fsm is Fsm.TAKING_OFF and commands == [Command.TAKE_OFF]


def test_no_take_off_under_another_drone() -> None:
    state, _ = run(State(), GROUND, replace(GROUND, t=1, pad_clear=False))
    assert state.fsm is Fsm.CHARGING
    state, commands = run(state, replace(GROUND, t=2))
    assert state.fsm is Fsm.TAKING_OFF and commands == [Command.TAKE_OFF]


def test_no_take_off_without_the_ground_station() -> None:
    state, _ = run(State(), GROUND, replace(GROUND, t=1, ground_age=5.0))
    assert state.fsm is Fsm.CHARGING


def test_low_battery_over_the_pad_lands_then_charges() -> None:
    airborne = State(fsm=Fsm.AIRBORNE)
    state, commands = run(airborne, replace(AIR, E=1500, pad_distance=0.2))
    assert state.fsm is Fsm.LANDING and commands == [Command.LAND]  # Algorithm 1, line 9
    state, _ = run(state, replace(GROUND, t=3, E=1490))
    assert state.fsm is Fsm.CHARGING


def test_low_battery_away_from_the_pad_returns_first() -> None:
    state, commands = run(State(fsm=Fsm.AIRBORNE), replace(AIR, E=1490, pad_distance=1.5))
    assert state.fsm is Fsm.RETURNING and commands == [None]
    state, commands = run(state, replace(AIR, t=5, E=1400, pad_distance=0.31))
    assert state.fsm is Fsm.RETURNING and commands == [None]
    state, commands = run(state, replace(AIR, t=6, E=1380, pad_distance=0.25))
    assert state.fsm is Fsm.LANDING and commands == [Command.LAND]


def test_ground_station_lost_hover_then_return_then_land() -> None:
    state, _ = run(State(fsm=Fsm.AIRBORNE), replace(AIR, t=10, ground_age=1.5))
    assert state.fsm is Fsm.HOLDING
    state, _ = run(state, replace(AIR, t=12, ground_age=3.5))
    assert state.fsm is Fsm.HOLDING  # hovering, waiting for it to come back
    state, _ = run(state, replace(AIR, t=15.1, ground_age=6.6))
    assert state.fsm is Fsm.RETURNING
    state, commands = run(state, replace(AIR, t=20, ground_age=11.5, pad_distance=0.2))
    assert state.fsm is Fsm.LANDING and commands == [Command.LAND]


def test_ground_station_back_while_holding_resumes_the_search() -> None:
    state, _ = run(State(fsm=Fsm.AIRBORNE), replace(AIR, t=10, ground_age=1.5), replace(AIR, t=11, ground_age=0.05))
    assert state.fsm is Fsm.AIRBORNE


def test_a_pilot_taking_over_is_never_fought() -> None:
    state, _ = run(State(fsm=Fsm.AIRBORNE), replace(AIR, t=1, commanded=False))
    assert state.fsm is Fsm.AIRBORNE  # a blip shorter than the grace: MAVSDK catching up
    state, commands = run(state, replace(AIR, t=2.1, commanded=False))
    assert state.fsm is Fsm.OVERRIDDEN and commands == [None]
    # whatever the battery says now, the companion does not command
    state, commands = run(state, replace(AIR, t=3, commanded=False, E=1000, pad_distance=0.1))
    assert state.fsm is Fsm.OVERRIDDEN and commands == [None]
    landed, _ = run(state, replace(GROUND, t=9, E=1000))
    assert landed.fsm is Fsm.IDLE
    idle, commands = run(landed, replace(GROUND, t=20, E=4000))
    assert idle.fsm is Fsm.IDLE and commands == [None]  # no take-off until the operator says so


def test_control_handed_back_in_the_air_resumes_holding() -> None:
    state, _ = run(State(fsm=Fsm.OVERRIDDEN), AIR)
    assert state.fsm is Fsm.HOLDING


@pytest.mark.parametrize("fsm", [Fsm.AIRBORNE, Fsm.CHARGING, Fsm.LANDING, Fsm.HOLDING])
def test_mavlink_lost_is_reported_and_picked_up(fsm: Fsm) -> None:
    state, commands = run(State(fsm=fsm), replace(AIR, link_ok=False))
    assert state.fsm is Fsm.LINK_LOST and commands == [None]
    back_air, _ = run(state, AIR)
    assert back_air.fsm is Fsm.HOLDING
    back_ground, _ = run(state, GROUND)
    assert back_ground.fsm is Fsm.CHARGING
