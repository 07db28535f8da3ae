"""The ground station and its peers in separate processes over real Zenoh on loopback."""

from __future__ import annotations

import asyncio
import collections
import json
import signal
import sqlite3
import time

import numpy as np
import pytest

from gammawatch.config import load
from gammawatch.ground_station import snapshot
from gammawatch.ground_station.record import MissionRecord
from gammawatch.ground_station.replay import replay
from gammawatch.ground_station.service import GroundStation
from gammawatch.protocol import Globals, Inbox, Keys, Kind, Quant, Tiling, Validator, encode
from gammawatch.protocol.codec import step
from gammawatch.protocol.session import companion_session
from helpers.hostile import batch, drone_state
from helpers.processes import GroundProcess, agent, finish, port_of, write_config
from helpers.states import state_key

PHI0 = 0.5  # φ₀ where covering (decay) and not covering (growth) both show
QUANT = step(Quant.U16) / 2 + 1e-9
FLOAT32 = 2e-7  # an on-disk snapshot rounds φ to float32


def _reference(config, until):
    cfg = load(config)
    record = MissionRecord(cfg.ground.record_path)
    try:
        return replay(record, cfg.field.grid(), cfg.search.params(), PHI0, until)
    finally:
        record.close()


def _rows(config, sql):
    with sqlite3.connect(load(config).ground.record_path) as db:
        return db.execute(sql).fetchall()


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """Three drones fly circles for 3 s; a tile subscriber listens; a late joiner comes after."""
    d = tmp_path_factory.mktemp("flight")
    config = write_config(d, "flight", initial_phi=PHI0)
    gs = GroundProcess(config, port_of(config))
    try:
        drones = agent("drones", config, duration=3.0)
        tiles = agent("tiles", config, duration=3.5, out=d / "tiles.npz")
        finish(drones)
        finish(tiles)
        late = agent("late", config, out=d / "late.npz")
        finish(late)
        assert gs.stop() == 0
    finally:
        if gs.proc.poll() is None:
            gs.kill()
    return config, np.load(d / "tiles.npz"), np.load(d / "late.npz")


@pytest.mark.timeout(60)
def test_tiles_agree_with_the_reference_phi(flight):
    config, tiles, _ = flight
    assert tiles["received"] > 100 and tiles["dropped"] == 0
    cfg = load(config)
    tiling = Tiling(cfg.field.grid(), cfg.ground.tile_cells)
    moved = 0
    for k, (t, tx, ty) in enumerate(zip(tiles["t"], tiles["tx"], tiles["ty"], strict=True)):
        phi = tiles[f"phi{k}"]
        ref = _reference(config, t)[tiling.window(tx, ty).slices]
        assert np.abs(phi - ref).max() <= QUANT
        moved += np.ptp(ref) > 0.05  # a footprint passed over this tile
    assert moved >= 2


@pytest.mark.timeout(60)
def test_a_late_joiner_gets_the_snapshot(flight):
    config, _, late = flight
    assert int(late["epoch"]) == 1
    ref = _reference(config, float(late["t"]))
    assert np.abs(late["phi"] - ref).max() <= QUANT
    assert ref.min() < 0.3 < 0.5 < ref.max()  # watched ground decayed, the rest regrew


@pytest.mark.timeout(60)
def test_the_record_holds_the_flight(flight):
    config, _, _ = flight
    assert {r[0] for r in _rows(config, "SELECT drone FROM drone_state")} == {"d1", "d2", "d3"}
    assert _rows(config, "SELECT max(n) FROM tick") == [(3,)]
    kinds = [r[0] for r in _rows(config, "SELECT kind FROM event ORDER BY rowid")]
    assert kinds == ["started", "stopped"]
    drops = json.loads(_rows(config, "SELECT text FROM event WHERE kind = 'stopped'")[0][0])["drops"]
    assert drops["accepted"] > 100 and set(drops) == {"accepted"}


@pytest.mark.timeout(90)
def test_killed_and_restarted_it_resumes_phi(tmp_path, ground):
    config = write_config(tmp_path, "crash", initial_phi=PHI0)
    gs = ground(config)
    drones = agent("drones", config, duration=12.0)
    # killed once the first run has recorded a second of the team's states, not a fixed time
    # after the agent's launch: its start took 1.75 s of a 2.5 s wait on a loaded machine
    deadline = time.monotonic() + 30.0
    while (recorded := _rows(config, "SELECT count(*) FROM drone_state")[0][0]) < 60:
        assert time.monotonic() < deadline, f"the station recorded {recorded} states in 30 s"
        time.sleep(0.1)
    time.sleep(1.0)
    killed_at = time.time()
    assert gs.kill() == -9
    time.sleep(0.5)
    gs = ground(config)
    time.sleep(1.5)
    late = agent("late", config, out=tmp_path / "late.npz")
    finish(late)
    finish(drones)
    assert gs.stop() == 0

    assert _rows(config, "PRAGMA integrity_check") == [("ok",)]
    events = _rows(config, "SELECT kind, epoch, text FROM event ORDER BY rowid")
    assert [(k, e) for k, e, _ in events] == [("started", 1), ("resumed", 2), ("stopped", 2)]
    snapshot_t = json.loads(events[1][2])["snapshot_t"]
    (last_tick,) = _rows(config, "SELECT max(t) FROM tick WHERE epoch = 1")[0]
    assert killed_at - snapshot_t <= 1.0 and last_tick - snapshot_t <= 1.0  # ≤ 1 s of history lost
    assert _rows(config, "SELECT count(DISTINCT epoch) FROM tick WHERE n = 3") == [(2,)]
    states = _rows(config, "SELECT count(*) FROM drone_state WHERE recv < ?".replace("?", str(killed_at)))
    assert states[0][0] >= recorded  # the first run's states, committed before the kill, survived it

    got = np.load(tmp_path / "late.npz")
    assert int(got["epoch"]) == 2
    ref = _reference(config, float(got["t"]))
    assert np.abs(got["phi"] - ref).max() <= QUANT + FLOAT32


@pytest.mark.timeout(60)
def test_hostile_messages_are_counted_and_change_nothing(tmp_path, ground):
    config = write_config(tmp_path, "hostile", initial_phi=PHI0)
    gs = ground(config)
    finish(agent("hostile", config))
    assert gs.stop(signal.SIGINT) == 0  # it survived every one of them, and stops on Ctrl-C

    expected = collections.Counter(reason.value for _, _, reason in batch(load(config)))
    drops = json.loads(_rows(config, "SELECT text FROM event WHERE kind = 'stopped'")[0][0])["drops"]
    assert drops == {"accepted": 0} | dict(expected)
    for table in ("drone_state", "detection", "command"):
        assert _rows(config, f"SELECT count(*) FROM {table}") == [(0,)]
    assert _rows(config, "SELECT max(n), min(gamma) FROM tick") == [(0, load(config).search.gamma)]
    cfg = load(config)
    final = snapshot.read(cfg.ground.snapshot_path, cfg.field.grid().fingerprint(), cfg.field.grid().shape)
    ref = _reference(config, final.t)
    assert np.ptp(ref) == 0.0  # nobody covered anything: φ regrew uniformly
    assert np.abs(final.phi - ref).max() <= FLOAT32


@pytest.mark.timeout(30)
async def test_in_process_it_serves_and_stops_on_its_event(tmp_path):
    cfg = load(write_config(tmp_path, "inproc", initial_phi=PHI0))
    keys, stop = Keys(cfg.mission), asyncio.Event()
    service = asyncio.create_task(GroundStation(cfg).run(stop))
    await asyncio.sleep(0.2)
    inbox = Inbox(Validator(keys, Tiling(cfg.field.grid(), cfg.ground.tile_cells), cfg.limits()))
    heard: list[Globals] = []
    neighbour: list[object] = []
    with companion_session(cfg.zenoh) as session, companion_session(cfg.zenoh) as other:
        session.declare_subscriber(keys.globals, inbox.callback(Kind.GLOBALS, heard.append))
        other.declare_subscriber(keys.states, inbox.callback(Kind.STATE, neighbour.append))
        for seq in range(10):
            session.put(state_key(cfg, "d2", (1.0, 0.5)), encode(drone_state(cfg, id="d2", seq=seq, pos=(1.0, 0.5))))
            await asyncio.sleep(0.05)
        replies = await asyncio.to_thread(lambda: list(session.get(keys.snapshot, timeout=3.0)))
    stop.set()
    await asyncio.wait_for(service, 5.0)
    assert cfg.limits().roster.members(heard[-1].airborne) == ["d2"] and heard[-1].J_ub is not None and heard[-1].epoch == 1
    assert len(neighbour) >= 5  # companions hear each other through the station
    patch = inbox.receive(Kind.SNAPSHOT, str(replies[0].ok.key_expr), replies[0].ok.payload.to_bytes())
    x, y = np.searchsorted(cfg.field.grid().xs(), 1.0), np.searchsorted(cfg.field.grid().ys(), 0.5)
    assert patch.phi[y, x] < PHI0 < patch.phi[0, 0]  # watched under d2, regrown in the corner
