"""10 000 hostile messages on every key the mission subscribes to, against its running processes.

The mission is ``integrity_mission``'s: a real ground station and three real companions
(separate processes, real Zenoh, real MAVSDK), the built-in vehicles in this process so that
their true motion and the velocity setpoints their companions send can be read. d1 hovers over
its marker (surveilling), d2 and d3 search. An outsider's Zenoh session, in a process of its
own (``python -m helpers.flood``: in this one it took the vehicles' thread from them), then
puts 10 000 generated payloads on each key a companion or the station subscribes to (``helpers.flood``:
each with one defect, each proved to be dropped by a local validator first), paced at
``RATE``. Then: no process died, nobody left the air, no setpoint changed because of it (d1's
commanded and true motion stay those of a hover, the searchers keep their search speed), the
memory of every process stays bounded, and the drops per reason show in the mission figures.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from gammawatch.ground_station.service import COUNTS_EVERY
from gammawatch.protocol import SCHEMA_VERSION, Kind
from gammawatch.sitl.mission_figures import figures_from_record
from gammawatch.sitl.soak import usage
from helpers.flood import DEFECTS, Flood, check, flooded_keys
from helpers.integrity_mission import DRONES, SEARCHING, SURVEILLING, Checks, Missions

pytestmark = [pytest.mark.slow, pytest.mark.solo, pytest.mark.timeout(420)]

PER_KEY = 10_000
RATE = 2000.0  # messages/s over all keys: 170 000 in 85 s
HONEST_S = 8.0  # s of the mission before the flood, to compare with
# RSS a process may gain over the flood's second half (85 000 messages) whatever it gained in the
# first: less than this is noise of the allocator; more must be at most half the first half's
LEVEL_MB = 10.0
MAX_HOVER_MOVE = 0.15  # m: d1 hovers over its marker within d_sur = 0.1 m, give or take the detection
SEED = 13
# every receiver hears at least this share of what was put on its keys: Zenoh delivers best
# effort, and drops under congestion what never reaches the validator
MIN_HEARD = 0.5


class Setpoints(threading.Thread):
    """The velocity setpoint each vehicle holds (what its companion commanded), sampled at 20 Hz,
    and the RSS of each process of the mission, once a second."""

    def __init__(self, server, pids: dict[str, int]) -> None:
        super().__init__(name="flood-setpoints", daemon=True)
        self.server, self.pids, self.rows, self.rss, self.stop = server, pids, [], [], threading.Event()

    def run(self) -> None:
        k = 0
        while not self.stop.wait(0.05):
            self.rows.append((time.time(), [np.linalg.norm(np.asarray(v.velocity_target)[:2]) for v in self.server.vehicles]))
            if k % 20 == 0:
                self.rss.append((time.time(), {name: u[0] for name, pid in self.pids.items() if (u := usage(pid))}))
            k += 1

    def rss_at(self, name: str, t: float) -> float:
        """The process's RSS (MB) sampled last before ``t``."""
        return next(row[name] for at, row in reversed(self.rss) if at <= t and name in row)

    def speeds(self, drone: str, t0: float, t1: float) -> np.ndarray:
        k = DRONES.index(drone)
        return np.array([row[k] for t, row in self.rows if t0 <= t <= t1])


def genuine(m, recv: float, message) -> bool:
    """Not one of the flood's: the mission's listeners decode whatever parses (a flooded state or
    globals with one defect may), the genuine ones are of this field and schema, and recent."""
    return message.field == m.fingerprint and message.v == SCHEMA_VERSION and abs(recv - message.t) < 1.0


def states_of(m, drone: str, t0: float, t1: float):
    return [s for t, s in m.heard_states(drone, t0, t1) if genuine(m, t, s)]


def drops_of(m) -> dict[str, Counter[str]]:
    """Each receiver's drops so far, per reason: the companions' from their states, the station's from its globals."""
    station = next(g for t, g in reversed(m.heard_globals()) if genuine(m, t, g))
    out = {"ground_station": Counter({r: n for r, n in station.drops.items() if r != "accepted"})}
    for d in DRONES:
        states = states_of(m, d, time.time() - 2.0, time.time())
        out[d] = Counter(states[-1].drops if states else {})
    return out


def subscriptions(receiver: str, kind: Kind) -> int:
    """How many of ``receiver``'s subscribers hear a key of ``kind``: the station's its states,
    detections, custody, commands and acks; a companion's its own (states, globals, rota,
    commands, and the tiles it follows, not counted here) and its surveillance's (states,
    detections, custody)."""
    if receiver == "ground_station":
        return int(kind in (Kind.STATE, Kind.DETECTION, Kind.CUSTODY, Kind.COMMAND, Kind.ACK))
    return int(kind in (Kind.STATE, Kind.GLOBALS, Kind.ROTA, Kind.COMMAND)) + int(kind in (Kind.STATE, Kind.DETECTION, Kind.CUSTODY))


def test_ten_thousand_hostile_messages_per_key_change_no_setpoint_crash_nothing_and_are_counted(missions: Missions) -> None:
    m, check_ = missions.ready(), Checks()
    keys = flooded_keys(m.cfg, [m.xy(d) for d in DRONES])
    flood = Flood(m.cfg, keys, SEED)
    proved = check(m.cfg, [msg for k in range(len(DEFECTS)) for msg in flood.round(k, time.time())], time.time())
    pids = {name: p.pid for name, p in m.team.processes.items()}
    setpoints = Setpoints(m.server, pids)
    setpoints.start()
    time.sleep(HONEST_S)
    drops_before = drops_of(m)
    t0 = time.time()
    report = m.workdir / "flood.json"
    flooder = subprocess.run(
        [sys.executable, "-m", "helpers.flood", str(m.config_path), m.endpoint, str(PER_KEY), f"{RATE:g}",
         *(f"{x},{y}" for x, y in (m.xy(d) for d in DRONES)), str(report)],
        env=os.environ | {"PYTHONPATH": str(Path(__file__).parents[1])}, capture_output=True, text=True,
        timeout=PER_KEY * len(keys) / RATE * 3 + 60, check=False,
    )
    assert flooder.returncode == 0, flooder.stderr[-3000:]
    sent = Counter(json.loads(report.read_text())["sent"])
    n = sum(sent.values())
    t1 = time.time()
    time.sleep(COUNTS_EVERY + 2.0)  # the station's counts reach its record, the last states are heard
    drops_after = drops_of(m)
    setpoints.stop.set()
    setpoints.join()

    print(f"\nflood: {n} messages on {len(keys)} keys in {t1 - t0:.1f} s; each drop proved locally: {dict(proved)}")
    check_(not m.team.dead(), f"exited: {m.team.dead()}")
    middle, end = (t0 + t1) / 2, time.time()
    for name in pids:
        before, half, after = (setpoints.rss_at(name, t) for t in (t0, middle, end))
        print(f"  {name:18s} RSS {before:6.1f} → {half:6.1f} half-way → {after:6.1f} MB after ({after - before:+.1f}, "
              f"{after - half:+.1f} in the second half)")
        # bounded: what grows with the messages (a leak) grows as much in the second half as in
        # the first; buffers and the allocator's arenas fill once, so the growth levels off
        check_(
            after - half <= max(LEVEL_MB, 0.5 * (half - before)),
            f"{name} grew {after - half:.1f} MB over the flood's second half ({half - before:.1f} in the first): not levelling off",
        )
    for receiver in drops_after:
        gained = drops_after[receiver] - drops_before[receiver]
        heard = sum(subscriptions(receiver, kind) * sent[key] for kind, key in keys)
        print(f"  {receiver:18s} dropped {sum(gained.values())} of the {heard} its subscribers were sent (tiles aside): "
              f"{dict(gained.most_common())}")
        check_(sum(gained.values()) >= MIN_HEARD * heard, f"{receiver} counted {sum(gained.values())} drops of {heard} sent")
    # nobody left the air, no failed solve, during the flood and after it
    for d in DRONES:
        states = states_of(m, d, t0, time.time())
        fsm = Counter(s.fsm.value for s in states)
        check_(len(states) > 0 and set(fsm) == {"airborne"}, f"{d}: {dict(fsm)} during the flood")
        failed = [s for s in states if not s.cert.solver_ok]
        check_(not failed, f"{d}: {len(failed)} failed solves during the flood: "
               + "; ".join(f"{s.cert.solver} at ({s.pos[0]:.2f}, {s.pos[1]:.2f}) h_avd {s.cert.h_avd}" for s in failed[:5]))
    # the setpoints: d1 hovers as before, the searchers search as fast as before
    hover_before, hover = setpoints.speeds(SURVEILLING, t0 - HONEST_S, t0), setpoints.speeds(SURVEILLING, t0, t1)
    moved = m.displacement(SURVEILLING, t0, t1)
    print(f"  {SURVEILLING} commanded p99 {np.percentile(hover_before, 99):.3f} m/s before, {np.percentile(hover, 99):.3f} during; "
          f"moved {moved:.3f} m")
    check_(np.percentile(hover, 99) <= max(0.05, 2.0 * np.percentile(hover_before, 99)), f"{SURVEILLING}'s setpoints grew under the flood")
    check_(moved < MAX_HOVER_MOVE, f"{SURVEILLING} moved {moved:.3f} m while hovering over its marker")
    for d in SEARCHING:
        before, during = setpoints.speeds(d, t0 - HONEST_S, t0).mean(), setpoints.speeds(d, t0, t1).mean()
        print(f"  {d} commanded mean {before:.3f} m/s before, {during:.3f} during")
        check_(during >= 0.25 * before and during >= 0.03, f"{d} searched at {during:.3f} m/s under the flood ({before:.3f} before)")
    # the drops per reason reach the mission figures
    figures = figures_from_record(m.cfg, time.time() - t0)
    print(f"  figures: drops_team {figures['drops_team']}; drops_station {figures['drops_station']}")
    flood_reasons = {"malformed", "schema", "stale", "non_finite", "future", "field", "size", "sender"}
    check_(flood_reasons <= figures["drops_station"].keys(), f"station's figures lack {flood_reasons - figures['drops_station'].keys()}")
    check_(flood_reasons <= figures["drops_team"].keys(), f"team's figures lack {flood_reasons - figures['drops_team'].keys()}")
    check_.done()
