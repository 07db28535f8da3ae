"""``python -m gammawatch.ground_station report``: on a record the ground station wrote in-process.

The station (``GroundStation``, stepped on a clock the test moves, as tests/demo/test_mission_figures.py
does) records 40 s of three drones: d1 lands to charge and takes off again, d2 starts on its pad,
d3's circle crosses the field's eastern edge; an operator sends two commands and d1 acks one.
The report's figures are then checked against independent SQL over the same record.
"""

from __future__ import annotations

import base64
import json
import math
import re
import sqlite3
from collections import Counter
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader

from gammawatch.config import Deployment, FieldSection, dumps, load
from gammawatch.ground_station.__main__ import main
from gammawatch.ground_station.replay import replay
from gammawatch.ground_station.report import export
from gammawatch.ground_station.report.plots import PLOTS
from gammawatch.ground_station.report.source import ReadOnlyRecord
from gammawatch.ground_station.service import GroundStation
from gammawatch.protocol import Ack, Command, DroneState, Fsm, Verb
from gammawatch.sitl.demo import demo_deployment
from helpers.states import Clock, drone_state

DURATION = 40.0
RATE = 20.0  # Hz: the companions' states and the station's ticks

# each drone's Algorithm-1 states: (from s, state)
PHASES = {
    "d1": [(0, Fsm.TAKING_OFF), (2, Fsm.AIRBORNE), (15, Fsm.LANDING), (17, Fsm.CHARGING), (25, Fsm.TAKING_OFF), (27, Fsm.AIRBORNE)],
    "d2": [(0, Fsm.CHARGING), (5, Fsm.TAKING_OFF), (7, Fsm.AIRBORNE)],
    "d3": [(0, Fsm.AIRBORNE)],
}
# where each drone flies, and stands while on the ground (its pad is not checked); d3 reaches x = 1.8 > x_max
CIRCLES = {"d1": ((-0.8, 0.2), 0.5), "d2": ((0.2, 0.3), 0.5), "d3": ((1.2, 0.0), 0.6)}


def _fsm(drone: str, t: float) -> Fsm:
    return [fsm for start, fsm in PHASES[drone] if t >= start][-1]


def _state(cfg: Deployment, clock: Clock, drone: str, t: float, seq: int) -> DroneState:
    fsm = _fsm(drone, t)
    (cx, cy), r = CIRCLES[drone]
    angle = 0.4 * t
    pos = (cx + r * math.cos(angle), cy + r * math.sin(angle))  # on the ground too: the station refuses a jump
    E = 4000.0 - 40.0 * t if fsm is not Fsm.CHARGING else 2000.0 + 40.0 * t
    return drone_state(cfg, clock, id=drone, seq=seq, pos=pos, alt=1.0 if fsm.covers else 0.0, E=E, fsm=fsm)


def _record(workdir: Path) -> Path:
    cfg = demo_deployment(3, workdir, 4.0)
    (workdir / "demo.toml").write_text(dumps(cfg))  # as the demo writes it next to the record
    clock = Clock()
    gs = GroundStation(cfg, clock=clock)
    start = clock.t
    for k in range(int(DURATION * RATE)):
        clock.t = start + k / RATE
        for drone in PHASES:
            assert gs.on_state(_state(cfg, clock, drone, k / RATE, k + 1)) is None
        if k == 10 * RATE:
            land = Command(field=gs.field.fingerprint(), t=clock(), operator="op", verb=Verb.LAND, drone="d1")
            gs.on_command(land)
            gs.on_command(Command(field=gs.field.fingerprint(), t=clock(), operator="op", verb=Verb.SET_GAMMA, gamma=-2.5))
        if k == 10 * RATE + 4:
            gs.on_ack(Ack(field=land.field, t=clock(), drone="d1", verb=Verb.LAND, command_t=land.t, operator="op", ok=True))
        gs.step(clock())
    gs.record_counts()
    gs.record.close()
    return Path(cfg.ground.record_path)


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(record, report folder), the report written with --mcap."""
    record = _record(tmp_path_factory.mktemp("mission"))
    assert main(["report", str(record), "--mcap"]) == 0
    return record, record.parent / "report"


def _sql(record: Path, query: str) -> list[tuple]:
    with sqlite3.connect(f"file:{record}?mode=ro", uri=True) as db:
        return db.execute(query).fetchall()


def _page_figures(out: Path) -> dict[str, tuple[Any, str]]:
    """Each figure on the page: (data-value, the text shown)."""
    html = (out / "index.html").read_text(encoding="utf-8")
    cells = re.findall(r'<td data-figure="(\w+)" data-value="([^"]*)">([^<]*)</td>', html)
    return {name: (json.loads(value.replace("&quot;", '"')), text) for name, value, text in cells}


def test_every_plot_is_a_png(report: tuple[Path, Path]) -> None:
    _, out = report
    for name in PLOTS:
        data = (out / name).read_bytes()
        assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 10_000, name
    html = (out / "index.html").read_text(encoding="utf-8")
    assert re.findall(r'<img src="([^"]+)"', html) == list(PLOTS)  # relative, beside the page
    assert "http" not in html  # nothing fetched from the network
    assert not list(out.glob(".report-*"))  # the staging folder is gone


def test_the_pages_figures_are_the_records(report: tuple[Path, Path]) -> None:
    record, out = report
    figures = _page_figures(out)
    ((ticks, share, t_first, t_last),) = _sql(record, "SELECT count(*), avg(J >= gamma), min(t), max(t) FROM tick")
    assert ticks == DURATION * RATE
    assert figures["ticks"][0] == ticks
    assert figures["duration_s"][0] == pytest.approx(t_last - t_first, abs=1e-3)
    assert figures["share_J_ge_gamma"][0] == pytest.approx(share)
    assert figures["share_J_ge_gamma"][1] == f"{100 * share:.1f} % of ticks"
    # a landing on the pad to charge: landing, then charging, in the station's receipt order
    landed = _sql(record, """
        SELECT drone, count(*) FROM (
            SELECT drone, fsm, lag(fsm) OVER (PARTITION BY drone ORDER BY recv, rowid) AS before FROM drone_state
        ) WHERE before = 'landing' AND fsm = 'charging' GROUP BY drone""")
    assert figures["charges"][0] == {"d1": 0, "d2": 0, "d3": 0} | dict(landed) == {"d1": 1, "d2": 0, "d3": 0}
    assert figures["charges"][1] == "d1 1, d2 0, d3 0"
    ((breaches,),) = _sql(record, "SELECT count(*) FROM breach WHERE kind = 'out'")
    assert breaches > 0 and figures["breaches"][0] == breaches  # d3's excursions east of Q
    assert figures["time_outside_field_s"][0] > 0
    assert figures["commands"][0] == 2 and figures["events"][0] == _sql(record, "SELECT count(*) FROM event")[0][0]
    html = (out / "index.html").read_text(encoding="utf-8")
    assert "land d1" in html and "d1 done" in html and "set_gamma γ = -2.5" in html and "no ack" in html


def test_the_mcap_reads_back_with_the_records_rows(report: tuple[Path, Path]) -> None:
    record, out = report
    with (out / "mission.mcap").open("rb") as stream:
        messages = [(channel.topic, message) for _, channel, message in make_reader(stream).iter_messages()]
    counts = Counter(topic for topic, _ in messages)
    per_drone = dict(_sql(record, "SELECT drone, count(*) FROM drone_state GROUP BY drone"))
    ((ticks, t_first, t_last),) = _sql(record, "SELECT count(*), min(t), max(t) FROM tick")
    states = {f"/drone/{d}/{what}": n for d, n in per_drone.items() for what in ("state", "pose")}
    assert counts == states | {
        "/certificate": ticks,
        "/events": _sql(record, "SELECT count(*) FROM event")[0][0],
        "/phi": math.floor(t_last - t_first) + 1 + (0 if (t_last - t_first).is_integer() else 1),  # 1 Hz and the last tick
    }
    log_times = [message.log_time for _, message in messages]
    assert log_times == sorted(log_times)  # written in time order
    events = [json.loads(m.data) for topic, m in messages if topic == "/events"]
    assert [(e["name"], e["message"]) for e in events] == _sql(record, "SELECT kind, text FROM event ORDER BY t, rowid")
    first_state = next(m for topic, m in messages if topic == "/drone/d1/state")
    payload, recv = _sql(record, "SELECT payload, recv FROM drone_state WHERE drone = 'd1' ORDER BY recv, rowid LIMIT 1")[0]
    assert msgspec.json.decode(first_state.data, type=DroneState) == msgspec.msgpack.decode(payload, type=DroneState)
    assert first_state.log_time == round(recv * 1e9)
    # the last φ frame is the φ that the full-grid replay rebuilds at the last tick
    grid = json.loads([m for topic, m in messages if topic == "/phi"][-1].data)
    cfg = load(record.parent / "demo.toml")
    field = cfg.field.grid()
    phi = np.frombuffer(base64.b64decode(grid["data"]), dtype="<f4").reshape(field.shape)
    opened = ReadOnlyRecord(record)
    try:
        expected = replay(opened, field, cfg.search.params(), cfg.ground.initial_phi, t_last)
    finally:
        opened.close()
    assert grid["column_count"] == field.nx and np.allclose(phi, expected, atol=1e-6)


def test_a_missing_record_is_an_error_and_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tmp_path / "nowhere.sqlite"), "--out", str(tmp_path / "out")]) == 2
    assert f"no mission record at {tmp_path / 'nowhere.sqlite'}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_corrupt_record_or_no_deployment_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    record = tmp_path / "mission.sqlite"
    record.write_bytes(b"not a database, " * 512)
    assert main(["report", str(record)]) == 2
    assert "pass --config FILE" in capsys.readouterr().err  # the demo's deployment file is not beside it
    (tmp_path / "demo.toml").write_text(dumps(Deployment()))
    assert main(["report", str(record)]) == 2
    assert f"{record} is not a readable mission record" in capsys.readouterr().err
    assert not (tmp_path / "report").exists()


def test_a_deployment_of_another_field_is_refused(
    report: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    record, _ = report
    other = tmp_path / "other.toml"
    other.write_text(dumps(Deployment(field=FieldSection(res=0.05))))
    assert main(["report", str(record), "--config", str(other), "--out", str(tmp_path / "out")]) == 2
    assert "the deployment's field is not the one the record's drones flew" in capsys.readouterr().err


def test_a_report_that_fails_half_way_leaves_nothing_behind(
    report: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:
    def broken(*_: object) -> int:
        raise sqlite3.DatabaseError("database disk image is malformed")

    monkeypatch.setattr(export, "write", broken)
    record, _ = report
    assert main(["report", str(record), "--mcap", "--out", str(tmp_path / "out")]) == 2
    assert "malformed" in capsys.readouterr().err
    assert list((tmp_path / "out").iterdir()) == []  # neither the plots written before nor the staging folder
