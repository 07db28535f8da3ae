"""Mission figures read back from the ground station's record (SQLite, read-only).

Used by ``python -m gammawatch.sitl demo`` for its live status line and its final report, and by the
tests that check a whole mission: minimum distance between flying drones, lowest battery in
flight, time spent outside the field, the breaches of the field and how far out they went,
share of ticks with J ≥ γ, take-offs and landings, and the messages dropped per reason by the
team and by the station.

The record holds only what the station accepted (a state refused by its validator or its
``SenderOrder`` is not written), and every time here is the station's receipt time: a
drone's own clock, or an outsider's t, moves no figure.
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections import Counter
from itertools import pairwise
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from gammawatch.certificate import sweep_bound
from gammawatch.config import Deployment
from gammawatch.ground_station.breaches import Breaches, distance_outside, outside_text
from gammawatch.protocol import DroneState

SAMPLE_HZ = 20.0  # pair distances are compared on this common time grid
RECORD_SILENT_S = 5.0  # s without a tick before the end: the record stopped, not just the last flush
_decode_state = msgspec.msgpack.Decoder(DroneState)


def _connect(cfg: Deployment) -> sqlite3.Connection | None:
    path = Path(cfg.ground.record_path)
    if not path.exists():
        return None
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    db.row_factory = sqlite3.Row
    return db


def station_counts(db: sqlite3.Connection) -> tuple[Counter[str], int]:
    """The station's drops per reason and lost record rows, summed over its runs (epochs).

    A run's figures are those of its last ``stopped`` or ``counts`` event (a killed run has
    no ``stopped``); each run counts from its start.
    """
    last = {
        row["epoch"]: json.loads(row["text"])
        for row in db.execute("SELECT epoch, text FROM event WHERE kind IN ('counts', 'stopped') ORDER BY rowid")
    }
    drops: Counter[str] = Counter()
    for counts in last.values():
        drops.update({reason: n for reason, n in counts["drops"].items() if reason != "accepted"})
    return drops, sum(counts["record_errors"] for counts in last.values())


def drops_text(team: dict[str, int], station: dict[str, int]) -> str:
    """``dropped: team 3 (stale 3), station 0``."""

    def one(drops: dict[str, int]) -> str:
        per_reason = ", ".join(f"{reason} {n}" for reason, n in sorted(drops.items()))
        return f"{sum(drops.values())}" + (f" ({per_reason})" if per_reason else "")

    return f"dropped: team {one(team)}, station {one(station)}"


def status_line(cfg: Deployment) -> str:
    """J, γ, airborne count, each drone's state and the drops so far, from the newest rows of the record."""
    db = _connect(cfg)
    if db is None:
        return "waiting for the ground station"
    try:
        tick = db.execute("SELECT J, gamma, n, searching, in_force, over FROM tick ORDER BY rowid DESC LIMIT 1").fetchone()
        drones: list[str] = []
        team: Counter[str] = Counter()
        outside: dict[str, float] = {}
        field = cfg.field.grid()
        for d in cfg.drones:
            row = db.execute(
                "SELECT fsm, E, payload FROM drone_state WHERE drone = ? ORDER BY rowid DESC LIMIT 1", (d.id,)
            ).fetchone()
            drones.append(f"{d.id} {row['fsm']} E={row['E']:.0f}" if row else f"{d.id} —")
            if row:
                state = _decode_state.decode(row["payload"])
                team.update(state.drops)  # since its companion started
                if (out := distance_outside(field, state.pos)) > 0.0:
                    outside[d.id] = out
        station, _ = station_counts(db)
        breaches = _breach_counts(db)
    except sqlite3.OperationalError:  # tables not created yet
        return "waiting for the ground station"
    finally:
        db.close()
    head = (
        f"J = {tick['J']:7.3f} (γ = {tick['gamma']:g}), {tick['n']} airborne, "
        f"{len(tick['searching'].split(',')) if tick['searching'] else 0} searching, certificate "
        + ("in force" if tick["in_force"] else "not in force") + (", over-subscribed" if tick["over"] else "")
        if tick else "no tick yet"
    )
    line = f"{head} | " + ", ".join(drones) + f" | {drops_text(team, station)}"
    if outside or breaches:
        shown = [outside_text(outside)] if outside else []
        shown += ["breaches " + ", ".join(f"{k} {n}" for k, n in breaches.items())] if breaches else []
        line += " | " + "; ".join(shown)
    return line


def _breach_counts(db: sqlite3.Connection) -> dict[str, int]:
    """Breaches per drone that the station recorded (summed over its runs), from its ``breach`` table."""
    try:
        rows = db.execute("SELECT drone, count(*) AS n FROM breach WHERE kind = 'out' GROUP BY drone ORDER BY drone")
        return {row["drone"]: row["n"] for row in rows}
    except sqlite3.OperationalError:  # a record from before the table
        return {}


def figures_from_record(cfg: Deployment, duration_s: float, stopped_at: float = math.inf) -> dict:
    """The mission figures from the record; ``stopped_at`` (wall time): when the drones were told to
    land for good, after which charging says nothing of the rota."""
    db = _connect(cfg)
    if db is None:
        raise FileNotFoundError(f"no mission record at {cfg.ground.record_path}")
    try:
        ticks = db.execute("SELECT t, J, gamma, searching, in_force, over FROM tick ORDER BY rowid").fetchall()
        rows = db.execute("SELECT recv, payload FROM drone_state ORDER BY rowid").fetchall()
        station, record_errors = station_counts(db)
        station_runs = db.execute("SELECT count(DISTINCT epoch) FROM event").fetchone()[0]
    finally:
        db.close()
    states = [_decode_state.decode(r["payload"]) for r in rows]
    t0 = ticks[0]["t"] if ticks else 0.0
    f = cfg.field.grid()
    # each drone's states in the order the station received them, at the time it did
    by_drone: dict[str, list[tuple[float, DroneState]]] = {}
    for r, s in zip(rows, states, strict=True):
        by_drone.setdefault(s.id, []).append((r["recv"], s))
    # E during the mission proper; a landing that starts at E_min drains a little more on the
    # way down, which "min_battery_landing" reports
    on_mission = [s for s in states if s.fsm.covers]
    landing = [s for s in states if s.fsm.value == "landing" and s.alt > cfg.companion.flying_altitude]
    # the station's own rule (ground_station.breaches), replayed: any accepted state outside Q;
    # seconds outside run from such a state to its drone's next one
    breaches = Breaches(f)
    takeoffs: list[dict[str, Any]] = []
    landings: list[dict[str, Any]] = []
    team: Counter[str] = Counter()
    restarts: Counter[str] = Counter()
    for drone, series in by_drone.items():
        series.sort(key=lambda received: received[0])
        for recv, s in series:
            breaches.state(drone, s.pos, recv)
        for (_, a), (tb, b) in pairwise(series):
            if a.fsm != b.fsm and b.fsm.value == "taking_off":
                takeoffs.append({"drone": drone, "t": round(tb - t0, 2)})
            if a.fsm.value == "landing" and b.fsm.value == "charging":
                landings.append({"drone": drone, "t": round(tb - t0, 2)})
            if b.seq < a.seq:  # its companion restarted and counts afresh: a's are that run's drops
                team.update(a.drops)
                restarts[drone] += 1
        team.update(series[-1][1].drops)
    ctrl = cfg.controller
    objects_and_certificate = custody_figures(cfg, stopped_at) | _certificate_figures(ticks, cfg.ground.integration_rate)
    return objects_and_certificate | _charging_figures(by_drone, cfg.controller.E_max, stopped_at) | {
        "drones": len(cfg.drones),
        "duration_s": round(duration_s, 1),
        "min_pair_distance_m": _min_pair_distance(by_drone, cfg.companion.flying_altitude),
        "d_avd": ctrl.d_avd,
        "min_battery": min((s.E for s in on_mission), default=None),
        "min_battery_landing": min((s.E for s in landing), default=None),
        "E_min": ctrl.E_min,
        "time_outside_field_s": round(sum(breaches.seconds().values()), 3),
        "breaches": sum(breaches.counts().values()),  # excursions outside Q, every drone's
        "breaches_per_drone": breaches.counts(),
        "max_outside_m": round(max(breaches.largest().values(), default=0.0), 4),  # the farthest outside Q
        # the vehicles' measured horizontal speed while their companions fly them, against the
        # QP's limit, and the velocity response each companion identified (gammawatch.response)
        "peak_speed_mps": round(max((math.hypot(*s.vel) for s in on_mission if s.alt > cfg.companion.flying_altitude), default=0.0), 4),
        "u_max": ctrl.u_max,
        "tau_s": {d: round(next((s.tau for _, s in reversed(series) if s.fsm.covers), 0.0), 3) for d, series in sorted(by_drone.items())},
        "share_J_ge_gamma": float(np.mean([t["J"] >= t["gamma"] for t in ticks])) if ticks else None,
        "min_J": min((t["J"] for t in ticks), default=None),
        "takeoffs": sorted(takeoffs, key=lambda x: x["t"]),
        "landings": sorted(landings, key=lambda x: x["t"]),
        "messages_dropped": sum(team.values()) + sum(station.values()),
        "drops_team": dict(sorted(team.items())),  # per reason, every companion's since it started
        "drops_station": dict(sorted(station.items())),
        # the station's runs after its first (each a new epoch), each companion's after its first
        "restarts": {"station": max(0, station_runs - 1), "companions": dict(sorted(restarts.items()))},
        "record_errors": record_errors,  # rows the station's record lost: no figure above saw them
        # s from the record's last tick to the end of the mission: a record that stopped (its disk
        # full) says so here, since neither its lost rows nor its own note of them are in it
        "record_silent_s": round(stopped_at - ticks[-1]["t"], 1) if ticks and math.isfinite(stopped_at) else None,
        "loop_period_p99_ms": float(np.percentile([s.loop_period for s in states], 99) * 1e3) if states else None,
        "qp_failures": sum(1 for s in states if not s.cert.solver_ok),
    }


def _min_pair_distance(by_drone: dict[str, list[tuple[float, DroneState]]], flying_altitude: float) -> float | None:
    """The least distance (3-D) between two flying drones, their states sampled on one time grid
    (the station's receipt times: one clock for every drone).

    In 3-D because a drone climbing off its pad passes under one at the mission altitude
    a metre above it: that is no collision, and the 2-D distance would count it as one.
    """
    if len(by_drone) < 2:
        return None
    tracks = []
    for series in by_drone.values():
        t = np.array([recv for recv, _ in series])
        xy = np.array([(*s.pos, s.alt) for _, s in series])
        up = np.array([s.alt > flying_altitude for _, s in series])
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


def _certificate_figures(ticks: list, rate: float) -> dict:
    """How often the team certificate was in force, J ≥ γ while it was, and who searched.

    Counted from the first tick with a searching drone (before it nobody could search).
    """
    searching = [len(t["searching"].split(",")) if t["searching"] else 0 for t in ticks]
    start = next((k for k, n in enumerate(searching) if n), len(ticks))
    mission, searching = ticks[start:], searching[start:]
    in_force = [t for t in mission if t["in_force"]]
    return {
        "share_in_force": len(in_force) / len(mission) if mission else None,
        # the integrity figure: whenever the certificate says it is in force, J ≥ γ
        "share_J_ge_gamma_in_force": float(np.mean([t["J"] >= t["gamma"] for t in in_force])) if in_force else None,
        "searching_min": min(searching, default=None),
        "searching_mean": float(np.mean(searching)) if searching else None,
        "over_subscribed_s": round(sum(1 for t in mission if t["over"]) / rate, 2),
    }


def _charging_figures(by_drone: dict[str, list[tuple[float, DroneState]]], E_max: float, until: float) -> dict:
    """The most drones on their pads charging (E < E_max) at once, after every drone flew once and
    before ``until``."""
    events = sorted(
        (recv, drone, s.fsm.value == "charging" and s.E < E_max, s.fsm.covers)
        for drone, series in by_drone.items() for recv, s in series if recv < until
    )
    charging: dict[str, bool] = {}
    flown: set[str] = set()
    most = 0
    for _, drone, on_pad, covers in events:
        charging[drone] = on_pad
        if covers:
            flown.add(drone)
        if len(flown) == len(by_drone):
            most = max(most, sum(charging.values()))
    return {"max_charging_at_once": most if len(flown) == len(by_drone) else None}


def certificate_text(cfg: Deployment, figures: dict) -> str:
    """The certificate's figures in words, and the searching team the sweep bound asks for."""
    in_force, held = figures["share_in_force"], figures["share_J_ge_gamma_in_force"]
    text = (
        f"certificate in force in {in_force:.1%} of ticks" if in_force is not None else "nobody searched"
    ) + (f", J ≥ γ in {held:.1%} of those" if held is not None else "")
    if figures["over_subscribed_s"] > 0:
        s, u_max = cfg.search.params(), cfg.controller.u_max or math.inf
        gamma, area = s.gamma, cfg.field.grid().area
        # the sweep bound is optimistic (docs/design.md §7): a real team needs more than this
        need = next(
            (n for n in range(1, 64) if sweep_bound(area, n, s.R, u_max, s.b, s.rates.growth) >= gamma),
            None,
        )
        text += (
            f"; over-subscribed for {figures['over_subscribed_s']:g} s: γ = {gamma:g} is above what the searching "
            f"team can hold (at least {need} searching by the sweep bound, which is optimistic)"
        )
    return text


def safety_text(figures: dict) -> str:
    """What the vehicles did that the rows are there to prevent, in one line."""
    pair = figures["min_pair_distance_m"]
    taus = ", ".join(f"{d} {t:g} s" for d, t in figures["tau_s"].items())
    silent = figures.get("record_silent_s")
    stopped = f"; the record stopped {silent:g} s before the end (its disk?)" if silent is not None and silent > RECORD_SILENT_S else ""
    return (
        f"closest pair {'-' if pair is None else f'{pair:.3f} m'} (d_avd {figures['d_avd']:g}); "
        f"outside Q {figures['time_outside_field_s']:g} s in {figures['breaches']} breach(es), at most "
        f"{figures['max_outside_m']:g} m; peak speed {figures['peak_speed_mps']:.3f} m/s (u_max {figures['u_max']}); "
        f"identified τ {taus or '-'}{stopped}"
    )


def custody_figures(cfg: Deployment, until: float = math.inf) -> dict:
    """How well the team found and held each simulated object, against its true position (``[sim]``),
    up to ``until`` (wall time: when the drones were told to land for good; the record's end if
    that is earlier). Landing for good ends the mission, and with it the custody a gap there would count.

    Per object: ``detection_time_s``, its first detection after the mission's first tick;
    ``localisation_error_m``, the median and p95 distance of every detection the station accepted
    from where the object truly lies; ``custody_share``, the share of time from the first detection
    to the end that some drone held it (its custody messages: a claim or hand-over, lapsing
    ``surveillance.hold_timeout`` after its last claim) while within d_sur + that p95 error of it;
    ``custody_gaps``, the stretches it was not (count, longest); ``handovers``;
    ``double_custody_s``, the time two drones held it at once; and ``held_share``, the share of
    that time some drone held it wherever it flew (what custody alone did, the proximity aside).
    Empty without a simulated camera.
    """
    if not any(d.camera == "sim" for d in cfg.drones):
        return {}
    db = _connect(cfg)
    if db is None:
        raise FileNotFoundError(f"no mission record at {cfg.ground.record_path}")
    try:
        t0, t_end = db.execute("SELECT min(t), max(t) FROM tick").fetchone()
        detections = db.execute("SELECT recv, object, x, y FROM detection ORDER BY recv").fetchall()
        custody = db.execute("SELECT recv, object, sender, holder, action FROM custody ORDER BY recv").fetchall()
        rows = db.execute("SELECT recv, drone, x, y FROM drone_state ORDER BY recv").fetchall()
    finally:
        db.close()
    tracks: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for drone in {r["drone"] for r in rows}:
        mine = [r for r in rows if r["drone"] == drone]
        tracks[drone] = (np.array([r["recv"] for r in mine]), np.array([(r["x"], r["y"]) for r in mine]))
    figures: dict[str, dict] = {k: {} for k in (
        "detection_time_s", "localisation_error_m", "custody_share", "custody_gaps", "handovers", "double_custody_s", "held_share",
    )}
    hold_timeout, d_sur = cfg.surveillance.hold_timeout, cfg.controller.d_sur
    end = until if t_end is None else min(t_end, until)
    for o in cfg.sim.objects:
        seen = [r for r in detections if r["object"] == o.object and r["recv"] < end]  # in the mission
        if not seen or t0 is None:
            figures["detection_time_s"][o.object] = None
            continue
        errors = np.hypot([r["x"] - o.x for r in seen], [r["y"] - o.y for r in seen])
        p95 = float(np.percentile(errors, 95))
        first = seen[0]["recv"]
        grid = np.arange(first, end, 1.0 / SAMPLE_HZ)
        holds = _holds([r for r in custody if r["object"] == o.object], grid, hold_timeout)
        near = np.zeros(len(grid), dtype=bool)
        for drone, held in holds.items():
            if drone in tracks:
                t, xy = tracks[drone]
                k = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 1)
                near |= held & (np.hypot(xy[k, 0] - o.x, xy[k, 1] - o.y) <= d_sur + p95)
        gaps = _runs(~near) / SAMPLE_HZ
        figures["detection_time_s"][o.object] = round(first - t0, 2)
        figures["localisation_error_m"][o.object] = {"median": round(float(np.median(errors)), 4), "p95": round(p95, 4)}
        figures["custody_share"][o.object] = round(float(near.mean()), 4) if len(grid) else None
        figures["custody_gaps"][o.object] = {"count": len(gaps), "longest_s": round(float(gaps.max(initial=0.0)), 2)}
        handed = [r for r in custody if r["object"] == o.object and r["action"] == "handover" and r["recv"] < end]
        figures["handovers"][o.object] = len(handed)
        together = np.sum(list(holds.values()), axis=0) if holds else np.zeros(len(grid))
        figures["double_custody_s"][o.object] = round(float(np.sum(together >= 2)) / SAMPLE_HZ, 2)
        figures["held_share"][o.object] = round(float(np.mean(together >= 1)), 4) if len(grid) else None
    return figures


def _holds(messages: list, grid: np.ndarray, hold_timeout: float) -> dict[str, np.ndarray]:
    """Per drone, whether it held the object at each grid time, by the custody messages: a drone
    holds from its claim or a hand-over to it until it hands over or releases, or its claims stop
    for ``hold_timeout`` (the ledger's rule)."""
    spans: dict[str, list[tuple[float, float]]] = {}
    open_since: dict[str, tuple[float, float]] = {}  # holder → (start, last claim or hand-over)

    def close(drone: str, end: float) -> None:
        start, last = open_since.pop(drone)
        spans.setdefault(drone, []).append((start, min(end, last + hold_timeout)))

    for m in messages:
        t, sender, holder, action = m["recv"], m["sender"], m["holder"], m["action"]
        for drone in [d for d, (_, last) in open_since.items() if t > last + hold_timeout]:
            close(drone, t)
        if action == "claim":
            start = open_since.get(sender, (t, t))[0]
            open_since[sender] = (start, t)
        elif sender in open_since:  # a hand-over or release ends the sender's hold
            close(sender, t)
        if action == "handover" and holder is not None:
            open_since[holder] = (open_since.get(holder, (t, t))[0], t)
    for drone in list(open_since):
        close(drone, np.inf)
    held = {}
    for drone, intervals in spans.items():
        mask = np.zeros(len(grid), dtype=bool)
        for start, end in intervals:
            mask |= (grid >= start) & (grid < end)
        held[drone] = mask
    return held


def _runs(mask: np.ndarray) -> np.ndarray:
    """The lengths (samples) of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def custody_text(figures: dict) -> str:
    """The custody figures in one line per object."""
    lines = []
    for obj, found in figures.get("detection_time_s", {}).items():
        if found is None or figures["custody_share"][obj] is None:
            lines.append(f"{obj}: never detected")
            continue
        err, gaps = figures["localisation_error_m"][obj], figures["custody_gaps"][obj]
        lines.append(
            f"{obj}: found at {found:g} s, held within d_sur + its error {figures['custody_share'][obj]:.1%} of the time "
            f"since (by some drone anywhere {figures['held_share'][obj]:.1%}), "
            f"{figures['handovers'][obj]} hand-over(s), {gaps['count']} gap(s) (longest {gaps['longest_s']:g} s), "
            f"two holders {figures['double_custody_s'][obj]:g} s, localisation error median {err['median'] * 100:.1f} cm "
            f"p95 {err['p95'] * 100:.1f} cm"
        )
    return "; ".join(lines)
