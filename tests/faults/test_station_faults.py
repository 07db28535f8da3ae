"""Issue 13's faults of the ground station, on one three-drone mission (``conftest.station_faults``):
the station killed with SIGKILL and started again, then its record's disk full (a real ENOSPC)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from msgspec.structs import replace

from gammawatch.sitl.mission_figures import RECORD_SILENT_S, figures_from_record, safety_text
from helpers.fault_runs import HOVER_SPEED, SETTLE_S, Run, check_safe
from helpers.integrity_mission import Checks

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

TOLD_WITHIN_S = 5.0  # s from the record's last row to the operator's being told


def test_the_station_killed_and_restarted_the_companions_hover_then_rejoin_on_the_recorded_phi(station_faults: Run) -> None:
    m, t, check = station_faults.mission, station_faults.times, Checks()
    check(station_faults.notes["kill_status"] == -9, f"the station ended {station_faults.notes['kill_status']}, not by SIGKILL")
    # the new station serves from its "resumed" event on; the drones hover meanwhile, and those
    # it keeps waiting longer than hold_timeout go home (Algorithm 1)
    resumed = m.record("SELECT t, epoch, text FROM event WHERE kind = 'resumed'")
    back = resumed[0][0] if resumed else np.nan
    c = m.cfg.companion
    hover_until = min(back, t["killed"] + c.ground_timeout + c.hold_timeout)
    truth = m.truth().window(t["killed"] + c.ground_timeout + SETTLE_S, hover_until)
    for k, d in enumerate(m.drones):
        peak = float(truth.speed(k).max()) if len(truth.t) > 1 else float("nan")
        check(peak < HOVER_SPEED, f"{d} moved at up to {peak:.3f} m/s while the station was down: not hovering")
        check(bool(truth.in_air[:, k].all()), f"{d} left the air while it should hover for the station")
    check(len(resumed) == 1, f"the restarted station did not resume from its snapshot once: {resumed}")
    if resumed:
        epoch, info = resumed[0][1], json.loads(resumed[0][2])
        check(info["snapshot_epoch"] == epoch - 1, f"resumed from epoch {info['snapshot_epoch']}'s snapshot, not {epoch - 1}'s")
        before = m.record("SELECT phi_total FROM tick WHERE epoch = ? ORDER BY rowid DESC LIMIT 1", epoch - 1)[0][0]
        after = m.record("SELECT phi_total FROM tick WHERE epoch = ? ORDER BY rowid LIMIT 1", epoch)[0][0]
        # φ only regrows while nobody is heard; a fresh map would start from φ₀ = 0
        check(after >= 0.9 * before > 0, f"∫φ {after:.3f} after the restart, {before:.3f} before the kill: φ not restored")
    check("not_rejoined" not in station_faults.notes, station_faults.notes.get("not_rejoined", ""))
    for d in m.drones:
        check_safe(check, m, d)
    check.done()


def test_a_full_disk_stops_the_record_the_mission_goes_on_and_the_operator_is_told(station_faults: Run) -> None:
    m, t, check = station_faults.mission, station_faults.times, Checks()
    check("No space left on device" in station_faults.notes["dd"], f"the disk did not fill: dd said {station_faults.notes['dd']!r}")
    alive = station_faults.notes["alive"]
    check(all(alive.values()), f"exited after the disk filled: {[n for n, a in alive.items() if not a]}")
    # the mission goes on: every drone still flies after the disk filled, by the vehicles' truth
    truth = m.truth().window(t["disk_full"] + TOLD_WITHIN_S, t["end"])
    for k, d in enumerate(m.drones):
        moved = float(np.linalg.norm(np.diff(truth.pos[:, k, :2], axis=0), axis=1).sum())
        check(bool(truth.in_air[:, k].mean() > 0.5) and moved > 0.2, f"{d} flew {moved:.2f} m in the air after the disk filled")
    # the record stops (SQLite reuses its WAL's pages for a while: not at once)
    last = m.record("SELECT max(t) FROM tick")[0][0]
    check(last < t["end"] - 5.0, f"the record went on to {t['end'] - last:.1f} s before the end: the disk was not full to it")
    # the operator is told, from the record's first loss on: in the station's log, the dashboard's
    # event feed and the mission figures
    check("a record write failed" in m.log("ground_station"), "the station's log does not say the record fails")
    told = [e for e in station_faults.notes["dashboard"].events if "record" in e["text"] and e["t"] >= t["disk_full"]]
    check(bool(told) and told[0]["t"] - last <= TOLD_WITHIN_S, f"the dashboard's event log did not say the record fails in time: {told}")
    figures = figures_from_record(replace(m.cfg, ground=replace(m.cfg.ground, record_path=str(m.record_path))), 0.0, t["end"])
    silent = figures["record_silent_s"]
    check(silent is not None and silent > RECORD_SILENT_S, f"the figures' record_silent_s is {silent}")
    check("the record stopped" in safety_text(figures), f"the figures' safety line does not say it: {safety_text(figures)}")
    for d in m.drones:
        check_safe(check, m, d)
    check.done()
