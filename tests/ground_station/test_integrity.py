"""docs/design.md §10 at the ground station: what a message can and cannot make the station believe or do.

In-process: states reach the station through its inbox as a Zenoh callback would hand them
over, on a clock the test holds; the service loop itself runs on real Zenoh where it matters.
"""

from __future__ import annotations

import asyncio
import json
import logging
import sqlite3
import time
from types import SimpleNamespace

import msgspec
import pytest

from gammawatch.config import load
from gammawatch.ground_station.service import SKEW_SHOWN, GroundStation
from gammawatch.protocol import Command, DropReason, Fsm, Globals, Inbox, Keys, Kind, Validator, Verb, encode
from gammawatch.protocol.session import companion_session
from helpers.hostile import drone_state
from helpers.processes import write_config


class Clock:
    """Wall time that moves only when the test says."""

    def __init__(self) -> None:
        self.t = time.time()

    def __call__(self) -> float:
        return self.t


def _station(tmp_path, clock=time.time, **ground) -> GroundStation:
    return GroundStation(load(write_config(tmp_path, "integrity", initial_phi=0.5, **ground)), clock=clock)


def _deliver(gs: GroundStation, state) -> None:
    """``state`` on its drone's key, through the station's state callback (as Zenoh calls it)."""
    key = gs.tiling.state_key(gs.keys, state.id, state.pos)
    sample = SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: encode(state)))
    gs.inbox.callback(Kind.STATE, gs.on_state)(sample)


def _recorded(gs: GroundStation, sql: str) -> list[tuple]:
    gs.record.flush()
    return gs.record._db.execute(sql).fetchall()


# --- 1. the deployment's limits


def test_the_station_refuses_states_no_vehicle_of_the_deployment_sends(tmp_path):
    gs = _station(tmp_path)
    cfg = gs.cfg
    for state, reason in [
        (drone_state(cfg, vel=(40.0, 0.0)), DropReason.IMPLAUSIBLE),
        (drone_state(cfg, xi=1e300), DropReason.IMPLAUSIBLE),
        (drone_state(cfg, search=msgspec.structs.replace(drone_state(cfg).search, R=0.7)), DropReason.MISMATCH),
    ]:
        assert gs.inbox.receive(Kind.STATE, gs.tiling.state_key(gs.keys, "d1", state.pos), encode(state)) is None, reason
        assert gs.inbox.counter[reason] >= 1
    g = gs.step(time.time())
    assert g.n == 0
    assert (g.search.R, g.search.gamma) == (cfg.search.R, cfg.search.gamma)
    gs.record.close()


# --- 2. receipt time orders


def test_state_with_a_seq_jump_is_refused_and_not_recorded(tmp_path):
    # 1 m/s: faster than the demo's vehicles fly (√2 × u_max = 0.42 m/s)
    gs = _station(tmp_path, max_speed=1.0)
    cfg, now = gs.cfg, time.time()
    real = [drone_state(cfg, id="d2", seq=seq, t=now + 0.05 * seq, pos=(1.0, 0.5)) for seq in (1, 2, 3)]
    for state in real:
        _deliver(gs, state)
    # the outsider's two tries: a seq far ahead (and t ahead), and the next seq 0.4 m away 50 ms later
    _deliver(gs, drone_state(cfg, id="d2", seq=10**12, t=now + 0.4, pos=(0.6, 0.5)))
    time.sleep(0.05)
    _deliver(gs, drone_state(cfg, id="d2", seq=4, t=real[-1].t + 0.05, pos=(0.6, 0.5)))
    assert gs.inbox.counter[DropReason.ORDER] == 1
    assert gs.inbox.counter[DropReason.IMPLAUSIBLE] == 1
    g = gs.step(time.time())
    assert gs.limits.roster.members(g.airborne) == ["d2"] and gs.positions.tolist() == [[1.0, 0.5]]  # the real d2 covers
    _deliver(gs, drone_state(cfg, id="d2", seq=4, t=real[-1].t + 0.1, pos=(1.01, 0.5)))  # the real d2 goes on
    assert _recorded(gs, "SELECT seq, x FROM drone_state") == [(1, 1.0), (2, 1.0), (3, 1.0), (4, 1.01)]
    gs.record.close()


# --- 3. the ground station never dies of one message


async def _serve(gs: GroundStation, during) -> list[Globals]:
    """Run the service on real Zenoh while ``during()`` runs; the globals a companion heard."""
    cfg, stop = gs.cfg, asyncio.Event()
    keys = Keys(cfg.mission)
    inbox = Inbox(Validator(keys, gs.tiling, cfg.limits()))
    heard: list[Globals] = []
    service = asyncio.create_task(gs.run(stop))
    await asyncio.sleep(0.2)  # until it listens
    with companion_session(cfg.zenoh) as session:
        session.declare_subscriber(keys.globals, inbox.callback(Kind.GLOBALS, heard.append))
        await asyncio.sleep(0.3)
        during()
        await asyncio.sleep(0.5)
    stop.set()
    await asyncio.wait_for(service, 5.0)  # it ended on its stop event, not of the message
    return heard


@pytest.mark.timeout(30)
async def test_record_write_failure_is_counted_and_the_service_goes_on(tmp_path, caplog):
    gs = _station(tmp_path)
    cfg = gs.cfg
    # what a seq of 2⁶⁴ − 1 did before the validator bounded integers: a row SQLite cannot hold
    bad = drone_state(cfg, id="d2", seq=2**64 - 1, pos=(1.0, 0.5))
    with caplog.at_level(logging.ERROR, "ground_station"):
        heard = await _serve(gs, lambda: (gs.on_state(bad), gs.on_state(drone_state(cfg, id="d1"))))
    assert heard[-1].record_errors == 1 and gs.limits.roster.members(heard[-1].airborne) == ["d1", "d2"]  # the integrator went on
    assert sum(g.record_errors == 1 for g in heard) >= 5  # and the broadcast
    assert "1 row(s) lost" in caplog.text and "OverflowError" in caplog.text
    with sqlite3.connect(cfg.ground.record_path) as db:
        assert db.execute("SELECT drone FROM drone_state").fetchall() == [("d1",)]  # only the bad row lost
        events = dict(db.execute("SELECT kind, text FROM event"))
        after = db.execute("SELECT count(*) FROM tick WHERE n = 2").fetchone()[0]
    assert "drone_state: OverflowError" in events["record_error"]
    assert json.loads(events["stopped"])["record_errors"] == 1
    assert after >= 5  # ticks were recorded after the failure


@pytest.mark.timeout(30)
async def test_a_failing_tick_is_logged_and_the_next_one_runs(tmp_path, caplog, monkeypatch):
    gs = _station(tmp_path)
    step, calls = gs.step, []

    def fails_once(now):
        calls.append(now)
        if len(calls) == 8:  # a companion is listening by then
            raise ValueError("a tick that fails")
        return step(now)

    monkeypatch.setattr(gs, "step", fails_once)
    with caplog.at_level(logging.ERROR, "ground_station"):
        heard = await _serve(gs, lambda: None)
    assert len(calls) >= 10 and len(heard) >= 8
    assert "a tick failed (1 so far)" in caplog.text and "ValueError" in caplog.text
    with sqlite3.connect(gs.cfg.ground.record_path) as db:
        (stopped,) = db.execute("SELECT text FROM event WHERE kind = 'stopped'").fetchone()
    assert json.loads(stopped)["failures"] == {"a tick": 1}


def test_a_gamma_no_field_can_reach_is_refused(tmp_path):
    # every companion refuses globals with |γ| beyond what the field allows: the team would hover
    gs = _station(tmp_path)
    gs.on_command(Command(field=gs.field.fingerprint(), t=time.time(), operator="op", verb=Verb.SET_GAMMA, gamma=-1e9))
    g = gs.step(time.time())
    assert g.gamma == gs.cfg.search.gamma
    assert "-1000000000.0" in dict(_recorded(gs, "SELECT kind, text FROM event"))["refused"]
    gs.record.close()


# --- 4. clock skew is said


def test_clock_skew_is_reported_in_globals(tmp_path, caplog):
    clock = Clock()
    gs = _station(tmp_path, clock=clock)
    cfg, keys = gs.cfg, gs.keys
    ahead = drone_state(cfg, id="d2", t=clock() + 0.8)  # d2's clock 0.8 s ahead
    behind = drone_state(cfg, id="d3", t=clock() - 3.0)  # d3's 3 s behind
    stranger = drone_state(cfg, id="d9", t=clock() + 0.8)
    with caplog.at_level(logging.WARNING, "ground_station"):
        for state in (ahead, ahead, behind, stranger):
            assert gs.inbox.receive(Kind.STATE, gs.tiling.state_key(keys, state.id, state.pos), encode(state)) is None
    assert gs.inbox.counter[DropReason.FUTURE] == 3 and gs.inbox.counter[DropReason.STALE] == 1
    g = gs.step(clock())
    assert g.skew == {"d2": pytest.approx(-0.8), "d3": pytest.approx(3.0)}  # d9 is no drone of ours
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 2  # once per drone, not once per state
    assert "d2" in warnings[0] and "-0.800 s" in warnings[0] and "ahead of" in warnings[0]
    assert "d3" in warnings[1] and "+3.000 s" in warnings[1] and "behind" in warnings[1]
    assert [text for kind, text in _recorded(gs, "SELECT kind, text FROM event") if kind == "clock_skew"] == warnings
    clock.t += SKEW_SHOWN + 0.1
    assert gs.step(clock()).skew == {}  # nothing refused lately
    gs.record.close()


def test_a_drone_with_other_search_parameters_is_named(tmp_path, caplog):
    gs = _station(tmp_path)
    cfg = gs.cfg
    other = msgspec.structs.replace(drone_state(cfg).search, R=cfg.search.R + 0.1)
    with caplog.at_level(logging.WARNING, "ground_station"):
        for _ in range(3):
            state = drone_state(cfg, id="d2", search=other)
            assert gs.inbox.receive(Kind.STATE, gs.tiling.state_key(gs.keys, "d2", state.pos), encode(state)) is None
    assert gs.inbox.counter[DropReason.MISMATCH] == 3
    (warning,) = [r.getMessage() for r in caplog.records]
    assert "d2" in warning and f"R: {cfg.search.R!r} here, {other.R!r} there" in warning
    assert dict(_recorded(gs, "SELECT kind, text FROM event"))["mismatch"] == warning
    gs.record.close()


def test_the_globals_name_the_drones_last_heard_in_the_air_and_silent_since(tmp_path):
    """Companions hear by region (docs/design.md §9): the station, which hears every drone, names
    the silent ones, so that each companion asks after them and keeps their way home clear."""
    clock = Clock()
    gs = _station(tmp_path, clock=clock)
    try:
        _deliver(gs, drone_state(gs.cfg, id="d1", t=clock(), pos=(0.5, 0.2)))
        _deliver(gs, drone_state(gs.cfg, id="d2", t=clock(), alt=0.0, fsm=Fsm.CHARGING))
        assert gs.inbox.counter.accepted == 2 and gs.step(clock()).silent == []
        clock.t += gs.cfg.ground.drone_timeout + 0.1
        assert gs.step(clock()).silent == ["d1"]  # d2 fell silent on its pad: no obstacle
        _deliver(gs, drone_state(gs.cfg, id="d1", t=clock(), seq=2, pos=(0.5, 0.2)))
        assert gs.step(clock()).silent == []  # heard again
    finally:
        gs.record.close()
