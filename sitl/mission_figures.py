"""Mission figures read back from the ground station's record (SQLite, read-only).

Used by ``python -m sitl demo`` for its live status line and its final report, and by the
tests that check a whole mission: minimum distance between flying drones, lowest battery in
flight, time spent outside the field, share of ticks with J ≥ γ, take-offs and landings.
"""

from __future__ import annotations

import json
import sqlite3
from itertools import pairwise
from pathlib import Path

import msgspec
import numpy as np

from gammawatch.config import Deployment
from gammawatch.protocol import DroneState

FLYING_ALTITUDE = 0.2  # m: above this a drone can collide with another at mission altitude
SAMPLE_HZ = 20.0  # pair distances are compared on this common time grid
_decode_state = msgspec.msgpack.Decoder(DroneState)


def _connect(cfg: Deployment) -> sqlite3.Connection | None:
    path = Path(cfg.ground.record_path)
    if not path.exists():
        return None
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    db.row_factory = sqlite3.Row
    return db


def status_line(cfg: Deployment) -> str:
    """J, γ, airborne count and each drone's state, from the newest rows of the record."""
    db = _connect(cfg)
    if db is None:
        return "waiting for the ground station"
    try:
        tick = db.execute("SELECT J, gamma, n FROM tick ORDER BY rowid DESC LIMIT 1").fetchone()
        drones = []
        for d in cfg.drones:
            row = db.execute(
                "SELECT fsm, E FROM drone_state WHERE drone = ? ORDER BY rowid DESC LIMIT 1", (d.id,)
            ).fetchone()
            drones.append(f"{d.id} {row['fsm']} E={row['E']:.0f}" if row else f"{d.id} —")
    except sqlite3.OperationalError:  # tables not created yet
        return "waiting for the ground station"
    finally:
        db.close()
    head = f"J = {tick['J']:7.3f} (γ = {tick['gamma']:g}), {tick['n']} airborne" if tick else "no tick yet"
    return f"{head} | " + ", ".join(drones)


def figures_from_record(cfg: Deployment, duration_s: float) -> dict:
    db = _connect(cfg)
    if db is None:
        raise FileNotFoundError(f"no mission record at {cfg.ground.record_path}")
    try:
        ticks = db.execute("SELECT t, J, gamma FROM tick ORDER BY rowid").fetchall()
        rows = db.execute("SELECT recv, payload FROM drone_state ORDER BY rowid").fetchall()
        stopped = db.execute("SELECT text FROM event WHERE kind = 'stopped' ORDER BY rowid").fetchall()
    finally:
        db.close()
    states = [_decode_state.decode(r["payload"]) for r in rows]
    t0 = ticks[0]["t"] if ticks else 0.0
    f = cfg.field.grid()
    by_drone: dict[str, list[DroneState]] = {}
    for s in states:
        by_drone.setdefault(s.id, []).append(s)
    # E during the mission proper; a landing that starts at E_min drains a little more on the
    # way down, which "min_battery_landing" reports
    on_mission = [s for s in states if s.fsm.covers]
    landing = [s for s in states if s.fsm.value == "landing" and s.alt > FLYING_ALTITUDE]
    outside = 0.0
    takeoffs, landings = [], []
    for drone, series in by_drone.items():
        series.sort(key=lambda s: s.t)
        for a, b in pairwise(series):
            if a.alt > FLYING_ALTITUDE and not f.contains(np.array(a.pos)):
                outside += b.t - a.t
            if a.fsm != b.fsm and b.fsm.value == "taking_off":
                takeoffs.append({"drone": drone, "t": round(b.t - t0, 2)})
            if a.fsm.value == "landing" and b.fsm.value == "charging":
                landings.append({"drone": drone, "t": round(b.t - t0, 2)})
    drops = sum(sum(v for k, v in json.loads(r["text"])["drops"].items() if k != "accepted") for r in stopped)
    drops += sum(max((s.dropped for s in series), default=0) for series in by_drone.values())
    ctrl = cfg.controller
    return {
        "drones": len(cfg.drones),
        "duration_s": round(duration_s, 1),
        "min_pair_distance_m": _min_pair_distance(by_drone),
        "d_avd": ctrl.d_avd,
        "min_battery": min((s.E for s in on_mission), default=None),
        "min_battery_landing": min((s.E for s in landing), default=None),
        "E_min": ctrl.E_min,
        "time_outside_field_s": round(outside, 3),
        "share_J_ge_gamma": float(np.mean([t["J"] >= t["gamma"] for t in ticks])) if ticks else None,
        "min_J": min((t["J"] for t in ticks), default=None),
        "takeoffs": sorted(takeoffs, key=lambda x: x["t"]),
        "landings": sorted(landings, key=lambda x: x["t"]),
        "messages_dropped": int(drops),
        "loop_period_p99_ms": float(np.percentile([s.loop_period for s in states], 99) * 1e3) if states else None,
        "qp_failures": sum(1 for s in states if not s.cert.solver_ok),
    }


def _min_pair_distance(by_drone: dict[str, list[DroneState]]) -> float | None:
    """The least distance (3-D) between two flying drones, their states sampled on one time grid.

    In 3-D because a drone climbing off its pad passes under one at the mission altitude
    a metre above it: that is no collision, and the 2-D distance would count it as one.
    """
    if len(by_drone) < 2:
        return None
    tracks = []
    for series in by_drone.values():
        t = np.array([s.t for s in series])
        xy = np.array([(*s.pos, s.alt) for s in series])
        up = np.array([s.alt > FLYING_ALTITUDE for s in series])
        tracks.append((t, xy, up))
    start = max(t[0] for t, _, _ in tracks)
    end = min(t[-1] for t, _, _ in tracks)
    if end <= start:
        return None
    grid = np.arange(start, end, 1.0 / SAMPLE_HZ)
    sampled = []
    for t, xy, up in tracks:
        k = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 1)  # the latest state
        sampled.append((xy[k], up[k]))
    best = np.inf
    for i in range(len(sampled)):
        for j in range(i):
            both = sampled[i][1] & sampled[j][1]
            if both.any():
                best = min(best, float(np.linalg.norm(sampled[i][0][both] - sampled[j][0][both], axis=1).min()))
    return None if best == np.inf else round(best, 4)
