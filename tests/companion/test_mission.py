"""Algorithm 1 and its failsafes as a transition function: every path a drone can take."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from gammawatch.companion.mission import Action, Orders, Rules, Seen, State, advance, obey
from gammawatch.config import Deployment
from gammawatch.protocol import Fsm, Refusal, Verb

RULES = Rules.of(Deployment())  # E_min 1500, E_max 4000, d_chg 0.3, altitude 1.2, ground 1 s, hold 5 s
GROUND = Seen(t=0.0, link_ok=True, on_ground=True, armed=False, commanded=False, alt=0.0, E=4000, pad_distance=0.0, ground_age=0.1)
AIR = replace(GROUND, on_ground=False, armed=True, commanded=True, alt=1.2, E=3000, pad_distance=1.0, speed=0.0)  # hovering


def run(state: State, *seen: Seen) -> tuple[State, list[Action | None]]:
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
    assert commands == [None, Action.TAKE_OFF, None, Action.START_OFFBOARD]


def test_a_take_off_is_over_in_the_air_not_at_an_altitude_read_on_the_ground() -> None:
    """A PX4 SITL instance whose home was not yet set read the mission altitude on its pad."""
    state, commands = run(State(), GROUND, GROUND, replace(GROUND, t=1, alt=1.2, armed=True))
    assert state.fsm is Fsm.TAKING_OFF and commands == [None, Action.TAKE_OFF, None]
    state, commands = run(state, replace(AIR, t=2, commanded=False))
    assert state.fsm is Fsm.AIRBORNE and commands == [Action.START_OFFBOARD]


def test_a_drone_whose_autopilot_gives_no_position_inside_the_field_waits_on_its_pad_and_says_why() -> None:
    """A PX4 SITL instance not yet settled put its pad 0.47 m outside Q; it took off and was lost to a failsafe."""
    unsettled = replace(GROUND, position_ok=False)
    state, commands = run(State(), unsettled, replace(unsettled, t=1))
    assert state.fsm is Fsm.CHARGING and commands == [None, None]
    assert state.reason == "charged, not taking off: the autopilot gives no position inside the field yet"
    state, commands = run(state, replace(GROUND, t=2))
    assert state.fsm is Fsm.TAKING_OFF and commands == [Action.TAKE_OFF]


def test_a_take_off_that_never_happens_is_tried_again() -> None:
    state, commands = run(State(), GROUND, replace(GROUND, t=1))
    assert state.fsm is Fsm.TAKING_OFF
    state, commands = run(state, replace(GROUND, t=60), replace(GROUND, t=121.5))
    assert state.fsm is Fsm.CHARGING and commands == [None, None]
    state, commands = run(state, replace(GROUND, t=122))
    assert state.fsm is Fsm.TAKING_OFF and commands == [Action.TAKE_OFF]


def test_an_empty_drone_charges_until_E_max() -> None:
    state, commands = run(State(), replace(GROUND, E=3000), replace(GROUND, t=1, E=3999))
    assert state.fsm is Fsm.CHARGING and commands == [None, None]
    state, commands = run(state, replace(GROUND, t=2, E=4000))
    assert state.fsm is Fsm.TAKING_OFF and commands == [Action.TAKE_OFF]


def test_a_drone_whose_charge_does_not_rise_says_so_and_waits() -> None:
    """Landed off its pad (the soak: 0.45 m from its centre), it waited in silence for good."""
    rules = replace(RULES, charge_stall_s=30.0)
    off_pad = replace(GROUND, E=1600, pad_distance=0.45)
    state, commands = State(fsm=Fsm.CHARGING), []
    for seen in (off_pad, replace(off_pad, t=20), replace(off_pad, t=29.9)):
        state, command = advance(state, seen, rules)
        commands.append(command)
    assert state.fsm is Fsm.CHARGING and not state.reason.startswith("not charging") and commands == [None] * 3
    state, command = advance(state, replace(off_pad, t=30.1), rules)
    assert state.fsm is Fsm.CHARGING and command is None
    assert state.reason == "not charging: E = 1600 for 30 s, 0.45 m from its pad's centre (d_chg 0.3 m)"
    state, _ = advance(state, replace(off_pad, t=35, E=math.nan), rules)  # the gauge falls silent: nothing new said
    assert state.reason.startswith("not charging")
    state, _ = advance(state, replace(off_pad, t=36), rules)
    state, _ = advance(state, replace(off_pad, t=41, E=1640), rules)  # moved onto its pad, or the charger is back
    assert state.fsm is Fsm.CHARGING and state.reason == "charging again"
    # a silent gauge is never a stalled charge
    state = State(fsm=Fsm.CHARGING)
    for t in (0, 20, 40, 60):
        state, _ = advance(state, replace(off_pad, t=t, E=math.nan), rules)
    state, _ = advance(state, replace(off_pad, t=61), rules)
    assert "not charging" not in state.reason
    # a full pack that waits for the station is charged, not stalled
    state = State(fsm=Fsm.CHARGING)
    for t in (0, 20, 40, 60):
        state, command = advance(state, replace(GROUND, t=t, ground_age=5.0), rules)
        assert command is None
    assert "not charging" not in state.reason


def test_no_take_off_under_another_drone() -> None:
    state, _ = run(State(), GROUND, replace(GROUND, t=1, pad_clear=False))
    assert state.fsm is Fsm.CHARGING
    state, commands = run(state, replace(GROUND, t=2))
    assert state.fsm is Fsm.TAKING_OFF and commands == [Action.TAKE_OFF]


def test_no_take_off_without_the_ground_station() -> None:
    state, _ = run(State(), GROUND, replace(GROUND, t=1, ground_age=5.0))
    assert state.fsm is Fsm.CHARGING


def test_a_pack_draining_faster_than_the_config_keeps_its_landing_above_E_min() -> None:
    airborne = State(fsm=Fsm.AIRBORNE)
    state, commands = run(airborne, replace(AIR, E=1600, pad_distance=0.2, landing_reserve=150.0))
    assert state.fsm is Fsm.LANDING and commands == [Action.LAND]
    assert "E_min + 150 for a landing at the drain measured" in state.reason
    state, commands = run(airborne, replace(AIR, E=1700, pad_distance=0.2, landing_reserve=150.0))
    assert state.fsm is Fsm.AIRBORNE and commands == [None]


def test_low_battery_over_the_pad_lands_then_charges() -> None:
    airborne = State(fsm=Fsm.AIRBORNE)
    state, commands = run(airborne, replace(AIR, E=1500, pad_distance=0.2))
    assert state.fsm is Fsm.LANDING and commands == [Action.LAND]  # Algorithm 1, line 9
    state, _ = run(state, replace(GROUND, t=3, E=1490))
    assert state.fsm is Fsm.CHARGING


def test_low_battery_away_from_the_pad_returns_first() -> None:
    state, commands = run(State(fsm=Fsm.AIRBORNE), replace(AIR, E=1490, pad_distance=1.5))
    assert state.fsm is Fsm.RETURNING and commands == [None]
    state, commands = run(state, replace(AIR, t=5, E=1400, pad_distance=0.31))
    assert state.fsm is Fsm.RETURNING and commands == [None]
    state, commands = run(state, replace(AIR, t=6, E=1380, pad_distance=0.25))
    assert state.fsm is Fsm.LANDING and commands == [Action.LAND]


def test_the_landing_starts_within_half_d_chg_or_where_the_drone_has_settled() -> None:
    """The autopilot's landing drifts on (PX4: 0.2–0.3 m): one begun at d_chg came down outside Q.
    Within d_chg and still moving, it flies on towards the pad; settled there (as near as its rows
    let it come), it lands."""
    assert RULES.home_radius < RULES.d_chg / 2  # the way home crosses d_chg / 2
    assert GROUND.speed == float("inf")  # a caller that says nothing of its speed is not settled
    returning = State(fsm=Fsm.RETURNING)
    for distance, speed, lands in ((0.25, 0.12, False), (0.14, 0.12, True), (0.25, 0.03, True), (0.31, 0.0, False)):
        state, commands = run(returning, replace(AIR, E=1400, pad_distance=distance, speed=speed))
        assert (state.fsm is Fsm.LANDING) is lands and commands == [Action.LAND if lands else None], (distance, speed)
    # low on charge over the pad while searching: the same rule, else home first
    state, commands = run(State(fsm=Fsm.AIRBORNE), replace(AIR, E=1490, pad_distance=0.25, speed=0.2))
    assert state.fsm is Fsm.RETURNING and commands == [None]
    state, commands = run(State(fsm=Fsm.AIRBORNE), replace(AIR, E=1490, pad_distance=0.1, speed=0.2))
    assert state.fsm is Fsm.LANDING and commands == [Action.LAND]


def test_a_commanded_landing_descends_in_our_mode_then_hands_the_touchdown_to_the_autopilot() -> None:
    """PX4's AUTO.LAND flew its biased estimate 0.40 m sideways, out of Q: a landing descends under
    the QP to the touchdown altitude first, and only there asks for the autopilot's landing."""
    ours = replace(AIR, E=1400, pad_distance=0.1, commanded_landing=True)
    state, commands = run(State(fsm=Fsm.RETURNING), ours)
    assert state.fsm is Fsm.LANDING and not state.touchdown and commands == [None]
    state, commands = run(state, replace(ours, t=1, alt=0.8), replace(ours, t=2, alt=0.45))
    assert not state.touchdown and commands == [None, None]  # still ours, descending
    state, commands = run(state, replace(ours, t=3, alt=0.29), replace(ours, t=3.1, alt=0.28, commanded=False, landing=True))
    assert state.touchdown and commands == [Action.LAND, None] and "0.29 m" in state.reason  # asked once
    state, _ = run(state, replace(GROUND, t=5, E=1390))
    assert state.fsm is Fsm.CHARGING
    # an autopilot that lands in its own mode, or a vehicle not in ours: its landing at once
    for seen in (replace(ours, commanded_landing=False), replace(ours, commanded=False)):
        state, commands = run(State(fsm=Fsm.RETURNING), seen)
        assert state.fsm is Fsm.LANDING and state.touchdown and commands == [Action.LAND]


def test_a_commanded_descent_that_does_not_reach_the_touchdown_altitude_is_still_handed_over() -> None:
    """An altitude estimate that rose (PX4 SIH's barometer timed out) reads high on the ground:
    ground contact, or the descent's timeout, hands it to the autopilot all the same."""
    ours = replace(AIR, E=1400, pad_distance=0.1, commanded_landing=True)
    state, _ = run(State(fsm=Fsm.RETURNING), ours)
    touched, commands = run(state, replace(ours, t=2, alt=0.9, on_ground=True))
    assert touched.touchdown and commands == [Action.LAND] and "on the ground" in touched.reason
    late = state.since + RULES.descent_timeout
    assert RULES.descent_timeout >= 2 * (1.2 - RULES.touchdown_altitude) / 0.5  # twice the descent at max_climb
    waited, commands = run(state, replace(ours, t=late - 0.1, alt=0.9), replace(ours, t=late, alt=0.9))
    assert waited.touchdown and commands == [None, Action.LAND]


def test_a_pilot_taking_over_a_commanded_descent_is_never_fought() -> None:
    ours = replace(AIR, E=1400, pad_distance=0.1, commanded_landing=True)
    state, _ = run(State(fsm=Fsm.RETURNING), ours)
    state, commands = run(state, replace(ours, t=1, alt=0.9, commanded=False), replace(ours, t=2.1, alt=0.8, commanded=False))
    assert state.fsm is Fsm.OVERRIDDEN and commands == [None, None]
    # the autopilot's own landing, once asked for, leaves our mode as it must: no take-over
    handed = replace(state, fsm=Fsm.LANDING, touchdown=True)
    autopilots = replace(ours, commanded=False, landing=True)
    state, commands = run(handed, replace(autopilots, t=3, alt=0.2), replace(autopilots, t=5, alt=0.1))
    assert state.fsm is Fsm.LANDING and commands == [None, None]


def test_a_pilot_taking_over_near_the_ground_is_given_no_land() -> None:
    """Out of our mode at 0.4 m, the descent reaches the touchdown altitude within the grace: no
    LAND goes to the pilot's vehicle, and the grace ends in OVERRIDDEN (then IDLE, not CHARGING)."""
    ours = replace(AIR, E=1400, pad_distance=0.1, commanded_landing=True)
    state, _ = run(State(fsm=Fsm.RETURNING), ours)
    pilot = replace(ours, commanded=False)
    state, commands = run(state, replace(pilot, t=1, alt=0.4), replace(pilot, t=1.5, alt=0.29), replace(pilot, t=2.1, alt=0.2))
    assert commands == [None, None, None] and state.fsm is Fsm.OVERRIDDEN
    state, _ = run(state, replace(GROUND, t=5, E=1390))
    assert state.fsm is Fsm.IDLE


def test_a_link_gap_during_the_commanded_descent_resumes_it_or_stands_aside() -> None:
    ours = replace(AIR, E=1400, pad_distance=0.1, commanded_landing=True, alt=0.7)
    descending, _ = run(State(fsm=Fsm.RETURNING), ours)
    lost, _ = run(descending, replace(ours, t=1, link_ok=False))
    assert lost.fsm is Fsm.LINK_LOST and lost.before is Fsm.LANDING
    resumed, commands = run(lost, replace(ours, t=2.5))
    assert resumed.fsm is Fsm.LANDING and not resumed.touchdown and commands == [None]  # not HOLDING, which climbs
    # the autopilot held it when our setpoints stopped (PX4: COM_OBL_RC_ACT): its failsafe, not fought
    held, commands = run(lost, replace(ours, t=2.5, commanded=False))
    assert held.fsm is Fsm.OVERRIDDEN and commands == [None]


def test_a_descent_that_finds_the_vehicle_landed_and_disarmed_charges_without_a_land() -> None:
    ours = replace(AIR, E=1400, pad_distance=0.1, commanded_landing=True)
    state, _ = run(State(fsm=Fsm.RETURNING), ours)
    down = replace(GROUND, t=2, E=1390, commanded=True, commanded_landing=True)
    state, commands = run(state, down)
    assert state.fsm is Fsm.CHARGING and commands == [None]
    # a LAND refused once down is moot: not sent again from the pad
    state, commands = run(state, replace(down, t=3, failed=(Action.LAND, "landed")))
    assert state.fsm is Fsm.CHARGING and state.attempts == 0 and commands == [None]


def test_ground_station_lost_hover_then_return_then_land() -> None:
    state, _ = run(State(fsm=Fsm.AIRBORNE), replace(AIR, t=10, ground_age=1.5))
    assert state.fsm is Fsm.HOLDING
    state, _ = run(state, replace(AIR, t=12, ground_age=3.5))
    assert state.fsm is Fsm.HOLDING  # hovering, waiting for it to come back
    state, _ = run(state, replace(AIR, t=15.1, ground_age=6.6))
    assert state.fsm is Fsm.RETURNING
    state, commands = run(state, replace(AIR, t=20, ground_age=11.5, pad_distance=0.2))
    assert state.fsm is Fsm.LANDING and commands == [Action.LAND]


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


# what a drone picks up as, after a MAVLink gap, in the air and on the ground
_AFTER_LINK_GAP = {
    Fsm.CHARGING: (Fsm.HOLDING, Fsm.CHARGING),
    Fsm.TAKING_OFF: (Fsm.HOLDING, Fsm.CHARGING),
    Fsm.AIRBORNE: (Fsm.HOLDING, Fsm.CHARGING),
    Fsm.RETURNING: (Fsm.HOLDING, Fsm.CHARGING),
    Fsm.HOLDING: (Fsm.HOLDING, Fsm.CHARGING),
    Fsm.LANDING: (Fsm.HOLDING, Fsm.CHARGING),
    # someone else flies or landed it: a link gap does not hand it back to Algorithm 1
    Fsm.OVERRIDDEN: (Fsm.OVERRIDDEN, Fsm.OVERRIDDEN),
    Fsm.IDLE: (Fsm.IDLE, Fsm.IDLE),
}


def test_every_state_is_in_the_link_gap_table() -> None:
    assert set(_AFTER_LINK_GAP) == set(Fsm) - {Fsm.LINK_LOST}


@pytest.mark.parametrize("fsm", list(_AFTER_LINK_GAP))
def test_mavlink_lost_is_reported_and_picked_up(fsm: Fsm) -> None:
    state, commands = run(State(fsm=fsm), replace(AIR, link_ok=False))
    assert state.fsm is Fsm.LINK_LOST and commands == [None]
    state, commands = run(state, replace(AIR, t=1, link_ok=False))  # still lost: stays so
    assert state.fsm is Fsm.LINK_LOST and commands == [None]
    in_air, on_ground = _AFTER_LINK_GAP[fsm]
    back_air, commands = run(state, replace(AIR, t=2))
    assert back_air.fsm is in_air and commands == [None]
    back_ground, commands = run(state, replace(GROUND, t=2))
    assert back_ground.fsm is on_ground and commands == [None]


def test_a_telemetry_gap_during_our_landing_is_not_a_take_over() -> None:
    """Still in the landing mode when the link is back: the landing goes on, then charging;
    out of it (someone switched mode meanwhile), the vehicle is someone else's."""
    lost, _ = run(State(fsm=Fsm.LANDING), replace(AIR, link_ok=False))
    state, _ = run(lost, replace(AIR, t=1, commanded=False, landing=True))
    assert state.fsm is Fsm.LANDING
    state, _ = run(state, replace(GROUND, t=3))
    assert state.fsm is Fsm.CHARGING
    state, _ = run(lost, replace(AIR, t=1, commanded=False))
    assert state.fsm is Fsm.OVERRIDDEN


def test_a_drone_someone_else_landed_stays_down_after_a_link_gap() -> None:
    """Today: IDLE → LINK_LOST → CHARGING → TAKING_OFF at E_max, without the operator."""
    state, commands = run(
        State(fsm=Fsm.IDLE), replace(GROUND, link_ok=False), replace(GROUND, t=1), replace(GROUND, t=2, E=4000),
        replace(GROUND, t=60, E=4000),
    )
    assert state.fsm is Fsm.IDLE and commands == [None] * 4


def test_the_first_link_on_the_ground_charges() -> None:
    assert run(State(), GROUND)[0].fsm is Fsm.CHARGING  # not a drone someone landed: a fresh start


def test_a_drone_taken_off_by_a_pilot_from_idle_is_overridden() -> None:
    state, commands = run(State(fsm=Fsm.IDLE), AIR)
    assert state.fsm is Fsm.OVERRIDDEN and commands == [None]


@pytest.mark.parametrize("fsm", [Fsm.AIRBORNE, Fsm.HOLDING])
def test_a_silent_battery_gauge_sends_the_drone_home(fsm: Fsm) -> None:
    state, commands = run(State(fsm=fsm), replace(AIR, E=math.nan, pad_distance=1.5))
    assert state.fsm is Fsm.RETURNING and commands == [None]
    state, commands = run(State(fsm=fsm), replace(AIR, E=math.nan, pad_distance=0.1))
    expected = (Fsm.LANDING, [Action.LAND]) if fsm is Fsm.AIRBORNE else (Fsm.RETURNING, [None])
    assert (state.fsm, commands) == expected


def test_no_take_off_on_an_unknown_battery() -> None:
    state, _ = run(State(), GROUND, replace(GROUND, t=1, E=math.nan))
    assert state.fsm is Fsm.CHARGING


def test_tiles_that_stop_while_globals_go_on_hold_then_send_the_drone_home() -> None:
    state, _ = run(State(fsm=Fsm.AIRBORNE), replace(AIR, t=1, tiles_age=1.5))
    assert state.fsm is Fsm.HOLDING and "tiles" in state.reason
    state, _ = run(state, replace(AIR, t=3, tiles_age=3.5))
    assert state.fsm is Fsm.HOLDING  # globals alone do not resume the search
    state, _ = run(state, replace(AIR, t=6.1, tiles_age=6.6))
    assert state.fsm is Fsm.RETURNING


def test_a_refused_take_off_is_retried_then_waits_on_the_pad() -> None:
    state, commands = run(State(), GROUND, replace(GROUND, t=1))
    assert state.fsm is Fsm.TAKING_OFF and commands[-1] is Action.TAKE_OFF
    refused = (Action.TAKE_OFF, "ActionError: COMMAND_DENIED")
    state, commands = run(state, *(replace(GROUND, t=2 + k, failed=refused) for k in range(2)))
    assert state.fsm is Fsm.TAKING_OFF and commands == [Action.TAKE_OFF, Action.TAKE_OFF]
    assert "COMMAND_DENIED" in state.reason
    state, commands = run(state, replace(GROUND, t=5, failed=refused))
    assert state.fsm is Fsm.CHARGING and commands == [None] and "refused 3 times" in state.reason
    state, commands = run(state, replace(GROUND, t=20))
    assert state.fsm is Fsm.CHARGING and commands == [None]  # waits retry_after
    state, commands = run(state, replace(GROUND, t=36))
    assert state.fsm is Fsm.TAKING_OFF and commands == [Action.TAKE_OFF]


def test_a_refused_offboard_start_lands_and_says_why_instead_of_overridden() -> None:
    """Today: a refused START_OFFBOARD ended as OVERRIDDEN, "left the commanded mode"."""
    state, commands = run(State(fsm=Fsm.TAKING_OFF), replace(AIR, t=1, commanded=False, busy=False))
    assert state.fsm is Fsm.AIRBORNE and commands == [Action.START_OFFBOARD]
    refused = (Action.START_OFFBOARD, "OffboardError: NO_SETPOINT_SET")
    for k in range(3):
        # not commanded while the start runs; refused, and asked again
        state, commands = run(state, replace(AIR, t=1.5 + k, commanded=False, busy=True))
        assert state.fsm is Fsm.AIRBORNE
        state, commands = run(state, replace(AIR, t=2 + k, commanded=False, failed=refused))
    assert state.fsm is Fsm.LANDING and commands == [Action.LAND]
    assert "offboard refused 3 times" in state.reason and "NO_SETPOINT_SET" in state.reason


def test_a_refused_landing_is_asked_for_again() -> None:
    state = State(fsm=Fsm.LANDING)
    refused = (Action.LAND, "ActionError: TIMEOUT")
    for k in range(5):
        state, commands = run(state, replace(AIR, t=k, failed=refused))
        assert state.fsm is Fsm.LANDING and commands == [Action.LAND]
    assert "attempt 6" in state.reason


def test_a_rota_calls_a_drone_up_early_and_never_holds_a_charged_one() -> None:
    half = replace(GROUND, E=3200)  # above E_go (3000), below E_max
    state, commands = run(State(), half, replace(half, t=1, rota=(False, False)))
    assert state.fsm is Fsm.CHARGING and commands == [None, None]  # not called: charges on
    state, commands = run(state, replace(half, t=2, rota=(True, False)))
    assert state.fsm is Fsm.TAKING_OFF and commands == [Action.TAKE_OFF] and "early" in state.reason
    # charged, whatever the rota says: Algorithm 1 takes off at E_max
    state, commands = run(State(), GROUND, replace(GROUND, t=1, rota=(False, False)))
    assert state.fsm is Fsm.TAKING_OFF


def test_the_rota_calls_a_drone_home_early_never_late() -> None:
    state, _ = run(State(fsm=Fsm.AIRBORNE), replace(AIR, E=3000, rota=(False, True)))
    assert state.fsm is Fsm.RETURNING and "rota" in state.reason
    # at E_min the energy rule sends it home whatever the rota says
    state, commands = run(State(fsm=Fsm.AIRBORNE), replace(AIR, E=1500, pad_distance=0.1, rota=(False, False)))
    assert state.fsm is Fsm.LANDING and commands == [Action.LAND]


def test_a_pilot_taking_over_during_a_commanded_take_off_is_never_fought() -> None:
    """ArduPilot climbs in GUIDED, PX4 here in offboard: out of that mode in the air, past the grace,
    the vehicle is someone else's, and no START_OFFBOARD takes it back at the mission altitude."""
    climbing = replace(AIR, alt=0.6, takeoff_commanded=True)
    state, _ = run(State(), GROUND, replace(GROUND, t=0.5), replace(climbing, t=1))
    assert state.fsm is Fsm.TAKING_OFF
    state, commands = run(state, replace(climbing, t=2, commanded=False), replace(climbing, t=3.1, commanded=False, alt=1.2))
    assert state.fsm is Fsm.OVERRIDDEN and commands == [None, None]
    # while our own command runs the vehicle may be between modes: no take-over
    between = replace(climbing, commanded=False, busy=True)
    busy, _ = run(State(fsm=Fsm.TAKING_OFF), replace(between, t=5), replace(between, t=7))
    assert busy.fsm is Fsm.TAKING_OFF


# --- the operator's commands (mission.obey): standing orders that advance reads


def test_the_operators_land_brings_a_searching_drone_home_and_keeps_it_idle() -> None:
    airborne = State(fsm=Fsm.AIRBORNE)
    done = obey(airborne, Orders(), Verb.LAND, 10.0)
    assert done.ok and done.orders.home and done.state is airborne  # its effect is advance's
    home = replace(AIR, t=10, orders=done.orders)
    state, commands = run(
        airborne, home, replace(home, t=20, pad_distance=0.1), replace(home, t=30, on_ground=True, armed=False, alt=0.0),
        replace(home, t=40, on_ground=True, armed=False, alt=0.0, E=4000),
    )
    assert commands == [None, Action.LAND, None, None]
    assert state.fsm is Fsm.IDLE and "operator" in state.reason  # charged, and still on the ground


def test_a_drone_on_its_pad_stays_there_on_the_operators_land() -> None:
    orders = obey(State(fsm=Fsm.CHARGING), Orders(), Verb.RETURN_ALL, 0.0).orders
    state, commands = run(State(fsm=Fsm.CHARGING), replace(GROUND, orders=orders))
    assert state.fsm is Fsm.IDLE and commands == [None]


def test_the_operators_land_during_a_take_off_lands_at_once() -> None:
    orders = obey(State(fsm=Fsm.TAKING_OFF), Orders(), Verb.LAND, 0.0).orders
    state, commands = run(State(fsm=Fsm.TAKING_OFF), replace(AIR, alt=0.4, commanded=False, orders=orders))
    assert state.fsm is Fsm.LANDING and commands == [Action.LAND]


def test_the_operators_take_off_hands_an_idle_drone_back_to_algorithm_1() -> None:
    idle = State(fsm=Fsm.IDLE)
    assert run(idle, GROUND)[0].fsm is Fsm.IDLE  # IDLE is left only by the operator
    done = obey(idle, Orders(home=True), Verb.TAKE_OFF, 5.0)
    assert done.ok and not done.orders.home and done.state.fsm is Fsm.CHARGING
    state, commands = run(done.state, replace(GROUND, t=5, E=2000, orders=done.orders), replace(GROUND, t=6, orders=done.orders))
    assert commands == [None, Action.TAKE_OFF]  # once charged (E_max), not before
    assert state.fsm is Fsm.TAKING_OFF


def test_a_paused_drone_hovers_as_long_as_the_station_is_there_and_energy_still_wins() -> None:
    orders = obey(State(fsm=Fsm.AIRBORNE), Orders(), Verb.PAUSE, 0.0).orders
    paused = replace(AIR, orders=orders)
    state, _ = run(State(fsm=Fsm.AIRBORNE), paused, replace(paused, t=60))  # far beyond hold_timeout
    assert state.fsm is Fsm.HOLDING and "operator" in state.reason
    assert run(state, replace(paused, t=61, E=1400))[0].fsm is Fsm.RETURNING  # low battery: home, paused or not
    assert run(state, replace(paused, t=61, ground_age=10))[0].fsm is Fsm.RETURNING  # no station: the failsafe's rule
    resumed = obey(state, orders, Verb.RESUME, 62.0).orders
    assert run(state, replace(AIR, t=62, orders=resumed))[0].fsm is Fsm.AIRBORNE


def test_a_paused_fleet_does_not_take_off() -> None:
    orders = obey(State(fsm=Fsm.CHARGING), Orders(), Verb.PAUSE, 0.0).orders
    state, commands = run(State(fsm=Fsm.CHARGING), replace(GROUND, orders=orders))
    assert state.fsm is Fsm.CHARGING and commands == [None]


@pytest.mark.parametrize("verb", [Verb.LAND, Verb.TAKE_OFF])
def test_a_drone_a_pilot_flies_is_never_taken_back_by_a_command(verb: Verb) -> None:
    overridden = State(fsm=Fsm.OVERRIDDEN)
    done = obey(overridden, Orders(), verb, 0.0)
    assert not done.ok and "pilot" in done.detail and done.state is overridden
    state, commands = run(overridden, replace(AIR, commanded=False, orders=done.orders))
    assert state.fsm is Fsm.OVERRIDDEN and commands == [None]


def test_globals_refused_are_named_as_the_cause_and_keep_the_drone_on_its_pad() -> None:
    # the station is there and its globals are refused (this clock, or another deployment's):
    # the cause is said, not "no ground station", and the failsafes are those of no station
    refused = replace(GROUND, ground_age=math.inf, refused=Refusal.CLOCK)
    state, commands = run(State(fsm=Fsm.CHARGING), refused, replace(refused, t=1))
    assert state.fsm is Fsm.CHARGING and commands == [None, None]
    assert state.reason.endswith(
        "the station's globals are refused: the drone's clock is off the station's by more than a message may be (time sync)"
    )
    other = replace(AIR, ground_age=3.0, refused=Refusal.DRONES)
    state, _ = run(State(fsm=Fsm.AIRBORNE), other)
    assert state.fsm is Fsm.HOLDING and "the two deployments list other drones" in state.reason  # and the failsafe's path home, as ever
    state, _ = run(State(fsm=Fsm.AIRBORNE), replace(AIR, ground_age=3.0))
    assert state.fsm is Fsm.HOLDING and "no ground station for 3.0 s" in state.reason
