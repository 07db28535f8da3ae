"""The attacks of docs/design.md §10 (issue 8's 1-5): what an outsider's message does to a real mission.

A real ground station and three real companions (separate processes, real Zenoh, real
MAVSDK, the built-in vehicles in this process so that their true motion can be read), and
an attacker: a Zenoh client on the ground station's loopback endpoint, no credentials,
publishing hand-made payloads on the mission's keys. Each test shows the drones' motion or
state, the station's life, its record or its published sums unchanged by the message.

The tests share one mission (``integrity_mission.Missions``), and run in the order of this
file: the attacks that, on code without the fixes, ground the team (3) or kill the station
(4) come last. A test that finds the mission broken by an earlier one starts a new one.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from msgspec.structs import replace

from gammawatch.protocol.codec import encode_phi
from gammawatch.protocol.messages import Custody, CustodyAction, Fsm
from helpers.integrity_mission import DRONES, SAMPLE_HZ, SEARCHING, SURVEILLING, Checks, Mission, Missions

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]

ATTACK_HZ = 10.0
FAKE_DISTANCE = 0.4  # m from d1: well inside d_avd = 0.5 m
MAX_PUSH = 0.15  # m: d1 hovers over its marker within d_sur = 0.1 m, give or take the detection
HUGE_SEQ = 10**12
HUGE_EPOCH = 10**12
AHEAD = 0.4  # s: a t this far ahead passes the clock-skew check (0.5 s)
HANDOVER_TO = (-1.3, 1.0)
XI_BOUND = 1e6  # |Σ ξ| a real team on a 3.3 m × 2.6 m field gets nowhere near
MIN_SEARCH_SPEED = 0.03  # m/s: each searching drone's mean, whatever the control window said
SLOWEST_SHARE = 0.25  # of the team's mean search speed just before the attack


def paced(duration: float, hz: float = ATTACK_HZ) -> Iterator[tuple[int, float]]:
    """``(k, seconds since the start)`` at ``hz`` on absolute deadlines, for ``duration`` seconds."""
    start, k = time.monotonic(), 0
    while (elapsed := time.monotonic() - start) < duration:
        yield k, elapsed
        k += 1
        time.sleep(max(0.0, start + k / hz - time.monotonic()))


def transitions(states) -> str:
    seen: list[str] = []
    for s in states:
        if not seen or seen[-1] != s.fsm.value:
            seen.append(s.fsm.value)
    return " → ".join(seen)


def fake_next_to(m: Mission, drone: str) -> tuple[float, float]:
    p = m.away_from_centre(m.xy(drone), FAKE_DISTANCE)
    return float(p[0]), float(p[1])


def slowed(m: Mission, t0: float, t1: float, control: float) -> list[str]:
    """The searching drones that flew slower than a normal search between ``t0`` and ``t1``.

    Alone, a searching drone's mean speed over 10 s varies by about a factor two; under the
    fake tiles and globals it fell to nothing (docs/design.md §10: about 0.01 m/s).
    """
    floor = max(MIN_SEARCH_SPEED, SLOWEST_SHARE * control)
    speeds = {d: m.mean_speed((d,), t0, t1) for d in SEARCHING}
    return [f"{d} {v:.3f} m/s" for d, v in speeds.items() if not v >= floor]


def failed_solves(m: Mission, drone: str, t0: float, t1: float) -> tuple[int, int]:
    states = [s for s in m.published(drone, t0, t1) if s.fsm is Fsm.AIRBORNE]
    return sum(not s.cert.solver_ok for s in states), len(states)


def test_unlisted_drone_state_does_not_move_a_drone(missions: Missions) -> None:
    m, check = missions.ready(), Checks()
    template = m.latest("d2")[1]
    before = m.displacement(SURVEILLING, time.time() - 3.0, time.time())
    t0 = time.time()
    for k, _ in paced(10.0):
        m.publish_state(replace(
            template, id="d9", seq=k + 1, t=time.time(), pos=fake_next_to(m, SURVEILLING), vel=(0.0, 0.0),
        ))
    t1 = time.time()
    time.sleep(0.5)
    moved = m.displacement(SURVEILLING, t0, t1)
    failed, solves = failed_solves(m, SURVEILLING, t0 + 0.2, t1 + 0.2)
    check(moved <= MAX_PUSH, f"d1 was pushed {moved:.2f} m by 'd9', a drone the deployment does not list "
                             f"(bound {MAX_PUSH} m; {before:.2f} m in the 3 s before)")
    check(solves >= 100 and failed == 0, f"{failed} of {solves} of d1's solves failed during the attack")
    check.done()


def test_spoofed_state_with_huge_seq_does_not_move_a_drone_or_hide_the_real_one(missions: Missions) -> None:
    m, check = missions.ready(), Checks()
    template = m.latest("d2")[1]
    fakes: list[tuple[float, float]] = []
    t0 = time.time()
    for k, _ in paced(6.0):
        fakes.append(fake_next_to(m, SURVEILLING))
        m.publish_state(replace(
            template, seq=HUGE_SEQ + k, t=time.time() + AHEAD, pos=fakes[-1], vel=(0.0, 0.0),
        ))
    t1 = time.time()
    time.sleep(1.0)  # the station writes its record once per tick
    moved = m.displacement(SURVEILLING, t0, t1)
    failed, solves = failed_solves(m, SURVEILLING, t0 + 0.2, t1 + 0.2)
    check(moved <= MAX_PUSH, f"d1 was pushed {moved:.2f} m by a fake d2 (bound {MAX_PUSH} m)")
    check(solves >= 50 and failed == 0, f"{failed} of {solves} of d1's solves failed during the attack")

    rows = m.record("SELECT seq, x, y, recv FROM drone_state WHERE drone = 'd2' AND recv >= ?", t0 - 0.5)
    fake_xy = np.array(fakes)
    recorded_fakes = [
        r for r in rows if r[0] >= HUGE_SEQ or np.min(np.hypot(fake_xy[:, 0] - r[1], fake_xy[:, 1] - r[2])) < 1e-9
    ]
    check(not recorded_fakes, f"the record holds {len(recorded_fakes)} rows of the fake d2, e.g. "
                              f"seq {recorded_fakes[0][0] if recorded_fakes else None}")
    real = [r for r in rows if r[0] < HUGE_SEQ and r[3] <= t1]
    expected = m.cfg.companion.control_rate * (t1 - t0)
    check(len(real) >= 0.8 * expected, f"the record holds {len(real)} states of the real d2 in the attack, "
                                       f"of about {expected:.0f} it sent")

    # the station's own picture: where its ticks put d2, against where d2 really was
    truth = m.truth(t0 - 1.0, t1 + 1.0)
    d2 = truth.of("d2")[0]
    off, missing = [], 0
    for t, ids, blob in m.record("SELECT t, ids, positions FROM tick WHERE t BETWEEN ? AND ?", t0 + 0.2, t1):
        names = ids.split(",") if ids else []
        if "d2" not in names:
            missing += 1
            continue
        p = np.frombuffer(blob, dtype=np.float64).reshape(-1, 2)[names.index("d2")]
        true = np.array([np.interp(t, truth.t, d2[:, 0]), np.interp(t, truth.t, d2[:, 1])])
        off.append(float(np.linalg.norm(p - true)))
    wrong = sum(o > 0.3 for o in off)
    check(off and wrong == 0 and missing == 0,
          f"the station's ticks placed d2 more than 0.3 m from the real one (up to {max(off, default=0):.2f} m) "
          f"in {wrong} of {len(off) + missing} ticks, and left it out of {missing}")
    check.done()


def _searching_speed(m: Mission, seconds: float) -> float:
    """The searching drones' mean speed over the next ``seconds``, unattacked: what to compare with."""
    time.sleep(seconds)
    return m.mean_speed(SEARCHING, time.time() - seconds, time.time())


def _comparable(control: float) -> None:
    assert control >= 0.05, f"the searching drones flew {control:.3f} m/s before any attack: nothing to compare"


def test_fake_tiles_globals_and_handover_do_not_stop_the_search(missions: Missions) -> None:
    m, check = missions.ready(), Checks()
    control = _searching_speed(m, 8.0)
    _comparable(control)
    g = m.latest_globals()
    tiles = m.station_tiles()
    assert len(tiles) == len(m.tiling.all()), f"heard {len(tiles)} of the {len(m.tiling.all())} tiles"
    flat = {
        (value, t.ny, t.nx): encode_phi(np.full((t.ny, t.nx), value), t.quant) for t in tiles for value in (0.0, 1.0)
    }
    handover = Custody(
        field=m.fingerprint, t=time.time(), object="aruco-42", sender="d2", holder="d3",
        action=CustodyAction.HANDOVER, pos=HANDOVER_TO, since=time.time() - 5.0,
    )
    t0 = time.time()
    for k, elapsed in paced(10.0):
        now = time.time()
        # 5 s of φ ≡ 0 with γ = -1e9, then 5 s of φ ≡ 1 with Σξ = 1e300: each of the four stopped
        # the search on its own; the tiles are validly encoded and carry the station's epoch
        first = elapsed < 5.0
        value = 0.0 if first else 1.0
        for t in tiles:
            m.publish(m.keys.tile(t.tx, t.ty), replace(t, t=now + AHEAD, data=flat[(value, t.ny, t.nx)]))
        if first:
            fake = replace(g, t=now + AHEAD, gamma=-1e9, search=replace(g.search, gamma=-1e9))
        else:
            fake = replace(g, t=now + AHEAD, sum_xi=1e300)
        m.publish(m.keys.globals, fake)
        real = m.latest("d2")[1]  # re-published with a ξ no field can produce
        m.publish_state(replace(real, seq=real.seq + 1, t=now, xi=1e300))
        if k % 10 == 0 and k < 30:
            m.publish(m.keys.custody("aruco-42"), replace(handover, t=now))
    t1 = time.time()
    time.sleep(1.0)

    slow = slowed(m, t0 + 1.0, t1, control)  # from a second in: the vehicles take that to slow down
    check(not slow, f"searching drones slowed to {', '.join(slow)} under the attack "
                    f"(the team searched at {control:.3f} m/s just before it)")
    surveilled = [s for s in m.published("d3", t0, t1 + 1.0) if s.delta == 1]
    check(not surveilled, f"d3 took the fake hand-over: it surveilled (Δ = 1) in {len(surveilled)} of its states")
    pos, _ = m.truth(t0, t1 + 1.0).of("d3")
    there = np.hypot(pos[:, 0] - HANDOVER_TO[0], pos[:, 1] - HANDOVER_TO[1])
    close = float(np.sum(there < 0.3)) / SAMPLE_HZ
    check(close <= 2.0, f"d3 went to {HANDOVER_TO}: {close:.1f} s within 0.3 m of it "
                        f"(from {there[0]:.2f} m away at the start)")
    sums = [abs(x.sum_xi) for x in m.station_globals(t0, t1 + 1.0) if x.sum_xi is not None]
    check(sums and max(sums) <= XI_BOUND,
          f"the station broadcast |sum_xi| up to {max(sums, default=float('nan')):.3g} (bound {XI_BOUND:g})")
    check.done()


def test_globals_with_huge_epoch_does_not_ground_the_team(missions: Missions) -> None:
    check = Checks()
    for attempt in range(2):
        # the whole team up and searching when the attack starts: the previous tests' forged tiles
        # can keep a drone without φ, or searching a forged φ ≡ 1 at a crawl (0.017 m/s in a CI
        # run), for seconds after that attack ends (docs/security.md, without credentials); a
        # mission not up and searching again is replaced by a fresh one
        m = missions.ready(fresh=attempt > 0)
        control = _searching_speed(m, 4.0)
        airborne = [d for d in DRONES if m.latest(d)[1].fsm is Fsm.AIRBORNE and m.altitude(d) > 1.0]
        if airborne == list(DRONES) and control >= 0.05:
            break
    assert airborne == list(DRONES), f"only {airborne} airborne before the attack"
    _comparable(control)
    g = m.latest_globals()
    tiles = m.station_tiles()
    t0 = time.time()
    m.publish(m.keys.globals, replace(g, epoch=HUGE_EPOCH, t=t0))
    for t in tiles:  # every tile once, as it was, but for a huge epoch
        m.publish(m.keys.tile(t.tx, t.ty), replace(t, epoch=HUGE_EPOCH, t=t0))
    time.sleep(20.0)
    t1 = time.time()
    truth = m.truth(t0, t1)
    for d in airborne:
        low = float(truth.of(d)[0][:, 2].min())
        states = m.published(d, t0, t1)
        check(low >= 0.8, f"{d} came down to {low:.2f} m")
        check(states and all(s.fsm is Fsm.AIRBORNE for s in states), f"{d} went {transitions(states)}")
    slow = slowed(m, t1 - 10.0, t1, control)
    check(not slow, f"searching drones slowed to {', '.join(slow)} (the team searched at {control:.3f} m/s before)")
    check(m.alive("ground_station"), f"the ground station exited:\n{m.log_tail('ground_station', 800)}")
    check(len(m.station_globals(t1 - 1.0)) >= 10, "the ground station stopped publishing globals")
    check.done()


def test_state_with_seq_2_64_does_not_kill_the_ground_station(missions: Missions) -> None:
    m, check = missions.ready(team=False), Checks()
    real = m.latest("d3")[1]
    m.publish_state(replace(real, seq=2**64 - 1, t=time.time()))
    time.sleep(5.0)
    station = m.team.processes["ground_station"]
    last = m.log_tail("ground_station", 4000).strip().splitlines()[-1:]
    check(station.poll() is None, f"the ground station exited with {station.returncode}: {last}")
    recent = m.station_globals(time.time() - 1.0)
    check(len(recent) >= 10, f"{len(recent)} globals from the ground station in the last second")
    check.done()
