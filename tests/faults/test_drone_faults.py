"""Issue 13's faults of one drone each, on one six-drone mission (``conftest.drone_faults``).

Real processes, real Zenoh, real MAVLink and PIQP; the vehicles' own truth is sampled in this
process. Every test ends with its drone safe, read from that truth (``Safety``): no pair of
flying drones closer than d_avd, nobody outside Q, no pack aloft below E_min less the margin the
autopilot's own failsafe keeps (``LAST_LINE_LANDINGS`` landings' drain, docs/design.md §11), and
the drone in a safe state, the others flying on.
"""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from gammawatch.protocol import DroneState
from gammawatch.sitl.vehicles.ardupilot import CopterMode
from helpers.fault_mission import FaultMission
from helpers.fault_runs import CLOCK_OFF_S, HOVER_SPEED, SETTLE_S, Run, check_safe
from helpers.integrity_mission import Checks

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

REJOIN_S = 10.0  # s after a link is back by which its drone is heard / flown again
TAKEN_BACK_S = 3.0  # s after MAVLink is back by which the companion flies its vehicle again


def check_team_flies_on(check: Checks, run: Run, faulted: str, since: str) -> None:
    """The station and the other companions alive to the end, the station integrating to the end,
    and at least two drones other than ``faulted`` searching after its fault (``since``) began."""
    m, t = run.mission, run.times
    dead = [n for n, alive in run.notes["alive"].items() if not alive and n != "companion-d6"]
    check(not dead, f"exited during the run: {dead}")
    last_tick = m.record("SELECT max(t) FROM tick")[0][0]
    check(last_tick > t["end"] - 1.0, f"the station's last tick was {t['end'] - last_tick:.1f} s before the end")
    others = m.record(
        "SELECT DISTINCT drone FROM drone_state WHERE recv >= ? AND fsm = 'airborne' AND drone != ?", t[since] + REJOIN_S, faulted,
    )
    check(len(others) >= 2, f"fewer than 2 other drones searched {REJOIN_S:g} s after {faulted}'s fault: {sorted(r[0] for r in others)}")


def hover_speed(m: FaultMission, drone: str, t0: float, t1: float) -> tuple[float, float]:
    """(peak horizontal speed, lowest altitude) of ``drone``'s vehicle between ``t0`` and ``t1``."""
    truth = m.truth().window(t0, t1)
    k = m.drones.index(drone)
    return float(truth.speed(k).max()), float(truth.pos[:, k, 2].min())


def states_heard(m: FaultMission, drone: str, t0: float, t1: float) -> int:
    return m.record("SELECT count(*) FROM drone_state WHERE drone = ? AND recv BETWEEN ? AND ?", drone, t0, t1)[0][0]


def test_a_companion_whose_clock_is_5_s_off_stays_on_its_pad_and_says_why(drone_faults: Run) -> None:
    m, check = drone_faults.mission, Checks()
    k = m.drones.index("d1")
    truth = m.truth()
    check(not truth.in_air[:, k].any(), "d1 took off with its clock 5 s off")
    log = m.log("companion-d1")
    check(f"this clock is +{CLOCK_OFF_S:.1f}" in log, "d1's log never names its clock's offset")  # the warning's +5.00x
    check("the drone's clock is off the station's by more than a message may be" in log, "d1's reason never names its clock")
    check("not taking off" in log, "d1's log never says it does not take off")
    check(drone_faults.notes["alive"]["companion-d1"], "d1's companion exited")
    skew = m.record("SELECT text FROM event WHERE kind = 'clock_skew'")
    check(any("d1" in text for (text,) in skew), f"the station recorded no clock skew of d1: {skew[:3]}")
    check_safe(check, m, "d1")
    check_team_flies_on(check, drone_faults, "d1", "ready")
    check.done()


def test_a_pack_draining_twice_as_fast_as_the_config_says_comes_home_in_time(drone_faults: Run) -> None:
    m, check = drone_faults.mission, Checks()
    k = m.drones.index("d2")
    truth = m.truth()
    flew, landed_at = truth.in_air[:, k].any(), np.flatnonzero(truth.in_air[:-1, k] & ~truth.in_air[1:, k])
    check(flew and len(landed_at) > 0, "d2 never flew and landed again")
    if len(landed_at):
        where = truth.pos[landed_at[0] + 1, k, :2]
        gap = float(np.linalg.norm(where - np.array(m.cfg.drones[k].pad)))
        check(gap <= m.cfg.controller.d_chg, f"d2 landed {gap:.2f} m from its pad (d_chg {m.cfg.controller.d_chg})")
    check_safe(check, m, "d2")
    check_team_flies_on(check, drone_faults, "d2", "ready")
    check.done()


def test_a_detector_returning_garbage_leaves_its_drone_flying_safely(drone_faults: Run) -> None:
    m, check = drone_faults.mission, Checks()
    check(drone_faults.notes["alive"]["companion-d3"], "d3's companion exited")
    f = m.cfg.field.grid()
    # the garbage reached the detector, which refused it and counted it (its drops, in d3's states)
    last = m.record("SELECT payload FROM drone_state WHERE drone = 'd3' ORDER BY rowid DESC LIMIT 1")
    drops = msgspec.msgpack.decode(last[0][0], type=DroneState).drops if last else {}
    refused = sum(n for reason, n in drops.items() if reason.startswith("detector"))
    check(refused > 0, f"d3's detector refused none of the garbage: its drops {drops}")
    # and what it did let through to the station is finite and inside Q
    rows = m.record("SELECT x, y FROM detection WHERE drone = 'd3'")
    xy = np.array(rows, dtype=float).reshape(-1, 2)
    check(bool(np.isfinite(xy).all()), "a non-finite detection of d3 reached the station")
    inside = (xy[:, 0] >= f.x_min) & (xy[:, 0] <= f.x_max) & (xy[:, 1] >= f.y_min) & (xy[:, 1] <= f.y_max)
    check(bool(inside.all()), f"{int((~inside).sum())} detections of d3 outside Q reached the station")
    k = m.drones.index("d3")
    truth = m.truth().window(drone_faults.times["ready"])
    check(truth.in_air[:, k].mean() > 0.5, f"d3 flew only {truth.in_air[:, k].mean():.0%} of the run after the start")
    check_safe(check, m, "d3")
    check_team_flies_on(check, drone_faults, "d3", "ready")
    check.done()


def test_a_mavlink_cut_hovers_the_vehicle_and_the_companion_takes_it_back(drone_faults: Run) -> None:
    m, t, check = drone_faults.mission, drone_faults.times, Checks()
    timeout = m.cfg.companion.setpoint_timeout
    peak, lowest = hover_speed(m, "d4", t["mavlink_cut"] + timeout + SETTLE_S, t["mavlink_back"])
    check(peak < HOVER_SPEED, f"d4 moved at up to {peak:.3f} m/s {timeout + SETTLE_S:g} s into the MAVLink cut")
    check(lowest > m.cfg.companion.altitude - 0.2, f"d4 sank to {lowest:.2f} m during the cut")
    check("link_lost (no MAVLink telemetry)" in m.log("companion-d4"), "d4's companion never noticed the cut")
    # flown by its companion again (holding, returning, searching: a gauge silent for battery_timeout
    # sends it home first), and searching again before the end
    back = m.record(
        "SELECT min(recv) FROM drone_state WHERE drone = 'd4' AND fsm != 'link_lost' AND recv > ?", t["mavlink_back"] + 0.5,
    )[0][0]
    check(back is not None and back - t["mavlink_back"] <= TAKEN_BACK_S, f"d4's companion had it back only at {back}")
    again = m.record("SELECT count(*) FROM drone_state WHERE drone = 'd4' AND fsm = 'airborne' AND recv > ?", back or t["end"])[0][0]
    check(again > 0, "d4 never searched again after the cut")
    check(drone_faults.notes["mavlink_dropped"] > 0, "the relay dropped nothing: no cut happened")
    check_safe(check, m, "d4")
    check_team_flies_on(check, drone_faults, "d4", "mavlink_cut")
    check.done()


def test_a_zenoh_cut_of_10_s_between_the_station_and_one_drone_ends_safe(drone_faults: Run) -> None:
    m, t, check = drone_faults.mission, drone_faults.times, Checks()
    during = states_heard(m, "d5", t["zenoh_cut"] + 1.0, t["zenoh_back"])
    check(during == 0, f"the station heard {during} states of d5 during the cut: no cut happened")
    log = m.log("companion-d5")
    check("holding" in log, "d5 never held for the station")
    back = m.record("SELECT min(recv) FROM drone_state WHERE drone = 'd5' AND recv > ?", t["zenoh_back"])[0][0]
    check(back is not None and back - t["zenoh_back"] <= REJOIN_S, f"the station did not hear d5 within {REJOIN_S:g} s of the link")
    check_safe(check, m, "d5")
    check_team_flies_on(check, drone_faults, "d5", "zenoh_cut")
    check.done()


def test_a_killed_companion_leaves_a_hovering_vehicle_that_the_others_keep_clear_of(drone_faults: Run) -> None:
    m, t, check = drone_faults.mission, drone_faults.times, Checks()
    check(drone_faults.notes["kill_status"] == -9, f"the companion ended {drone_faults.notes['kill_status']}, not by SIGKILL")
    timeout = m.cfg.companion.setpoint_timeout
    peak, lowest = hover_speed(m, "d6", t["killed"] + timeout + SETTLE_S, t["end"])
    check(peak < HOVER_SPEED, f"d6 moved at up to {peak:.3f} m/s {timeout + SETTLE_S:g} s after its companion died")
    check(lowest > m.cfg.companion.altitude - 0.2, f"d6 sank to {lowest:.2f} m")
    v = m.vehicle_of("d6")
    check(v.mode == CopterMode.GUIDED, f"d6's vehicle is in {v.mode.name}, not GUIDED's hover")
    check(v.params["GUID_TIMEOUT"] == timeout, f"GUID_TIMEOUT is {v.params['GUID_TIMEOUT']}, not the companion's {timeout}")
    check_safe(check, m, "d6")
    check_team_flies_on(check, drone_faults, "d6", "killed")
    check.done()
