"""The service's tick without a network: states and commands handed in as callbacks would."""

import time

import numpy as np

from gammawatch.config import load
from gammawatch.ground_station.service import GroundStation
from gammawatch.protocol import Command, Fsm, Verb
from helpers.hostile import drone_state
from helpers.processes import write_config


def _station(tmp_path) -> GroundStation:
    return GroundStation(load(write_config(tmp_path, "unit", initial_phi=0.5)))


def _command(gs, **fields) -> Command:
    return Command(field=gs.field.fingerprint(), t=time.time(), operator="op", **fields)


def test_only_airborne_fresh_drones_cover(tmp_path):
    gs = _station(tmp_path)
    cfg = gs.cfg
    gs.on_state(drone_state(cfg, id="d1", pos=(-1.0, 0.0)))
    gs.on_state(drone_state(cfg, id="d2", pos=(1.0, 0.0), fsm=Fsm.CHARGING))
    g = gs.step(time.time())
    assert (g.n, gs.limits.roster.members(g.airborne)) == (1, ["d1"]) and g.J_ub is not None and g.J < 0.0
    later = gs.step(time.time() + cfg.ground.drone_timeout + 0.1)  # d1 went silent
    assert later.n == 0 and later.J_ub is None
    assert later.phi_total == gs.integ.phi_total()
    gs.record.close()


def test_operator_commands_change_gamma_and_pause(tmp_path):
    gs = _station(tmp_path)
    gs.on_state(drone_state(gs.cfg, id="d1"))
    gs.step(time.time())  # d1 searches: the level it can hold (J_ub) is known from now on
    gs.on_command(_command(gs, verb=Verb.SET_GAMMA, gamma=-0.001))  # above J_ub: refused, not forced
    gs.on_command(_command(gs, verb=Verb.SET_GAMMA, gamma=2.0))  # not a level: refused
    gs.on_command(_command(gs, verb=Verb.PAUSE))
    g = gs.step(time.time())
    assert g.gamma == -2.0 and g.paused and gs.limits.roster.members(g.searching) == ["d1"] and g.J_ub is not None
    gs.on_command(_command(gs, verb=Verb.SET_GAMMA, gamma=-0.001, force=True))  # forced: taken, warned
    g = gs.step(time.time())
    assert g.gamma == -0.001 and g.search.gamma == -0.001 and g.over_subscribed
    gs.record.flush()
    events = [(row["kind"], row["text"]) for row in gs.record.rows("event")]
    refused = [text for kind, text in events if kind == "refused"]
    assert len(refused) == 2 and "above J_ub" in refused[0] and "2.0" in refused[1]
    assert any(kind == "gamma" and "forced" in text for kind, text in events)
    assert any(kind == "pause" for kind, _ in events)
    assert len(gs.record.rows("command")) == 4
    assert np.frombuffer(gs.record.rows("tick")[-1]["positions"]).tolist() == [0.0, 0.0]
    gs.record.close()


def test_while_nobody_searches_a_level_is_checked_against_the_last_searching_teams_bound(tmp_path):
    """A dashboard test sent γ above the J_ub its page showed; under load the station applied it
    in a tick with nobody searching (J_ub none) and flew it."""
    gs = _station(tmp_path)
    gs.on_command(_command(gs, verb=Verb.SET_GAMMA, gamma=-0.5))  # nobody has searched yet: no bound
    now = time.time()
    assert gs.step(now).gamma == -0.5
    gs.on_state(drone_state(gs.cfg, id="d1"))
    bound = gs.step(now + 0.05).J_ub
    assert bound is not None and bound < -0.001
    gs.on_command(_command(gs, verb=Verb.SET_GAMMA, gamma=-0.001))
    g = gs.step(now + gs.cfg.ground.drone_timeout + 1.0)  # d1 silent: nobody searches now
    assert g.J_ub is None and g.gamma == -0.5
    gs.record.flush()
    refused = [row["text"] for row in gs.record.rows("event") if row["kind"] == "refused"]
    assert len(refused) == 1 and f"above J_ub = {bound:.3g}" in refused[0]
    gs.record.close()
    # restarted on its record, before anybody searches again: the record's bound
    again = _station(tmp_path)
    assert again.last_J_ub == bound
    again.on_command(_command(again, verb=Verb.SET_GAMMA, gamma=-0.001))
    assert again.step(time.time()).gamma == again.search.gamma
    again.record.close()


def test_an_unusable_snapshot_is_logged_and_the_mission_starts_afresh(tmp_path):
    gs = _station(tmp_path)
    gs.step(time.time())
    gs._write_snapshot(gs.integ)
    gs.record.close()
    with open(gs.cfg.ground.snapshot_path, "r+b") as f:
        f.truncate(100)
    again = _station(tmp_path)
    assert again.epoch == 2 and np.all(again.integ.phi() == 0.5)
    kinds = [row["kind"] for row in again.record.rows("event")]
    assert kinds == ["started", "snapshot_unusable", "started"]
    again.record.close()


def test_a_rota_call_is_recorded_once_while_it_stands(tmp_path):
    path = write_config(tmp_path, "unit", initial_phi=0.5)
    path.write_text(path.read_text() + "[rota]\nenabled = true\n")
    gs = GroundStation(load(path))
    now, pad = time.time(), tuple(gs.cfg.drones[0].pad)
    gs.on_state(drone_state(gs.cfg, id="d1", pos=pad, alt=0.0, fsm=Fsm.CHARGING, E=3900.0, t=now))  # charged enough, nobody up
    for k in range(16):  # 0.8 s of ticks (the state stays fresh): the call stands while d1 is still on its pad
        calls = gs.rota_calls(now + 0.05 * k)
        assert calls is not None and calls.take_off == ["d1"]
    gs.on_state(drone_state(gs.cfg, id="d1", seq=2, pos=pad, alt=0.3, fsm=Fsm.TAKING_OFF, E=3900.0, t=now + 0.85))
    assert gs.rota_calls(now + 0.9).take_off == []
    gs.on_state(drone_state(gs.cfg, id="d1", seq=3, pos=pad, alt=0.0, fsm=Fsm.CHARGING, E=3900.0, t=now + 0.95))  # back on its pad
    assert gs.rota_calls(now + 1.0).take_off == ["d1"]  # a new call: recorded again
    gs.record.flush()
    events = [row["text"] for row in gs.record.rows("event") if row["kind"] == "rota"]
    assert events == ["d1 take_off", "d1 take_off"]
    gs.record.close()
