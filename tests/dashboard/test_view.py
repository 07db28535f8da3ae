"""What the dashboard makes of the validated messages: the event log, the frames a page gets."""

from __future__ import annotations

import base64
import time
import zlib

import numpy as np
from msgspec.structs import replace

from gammawatch.config import Deployment
from gammawatch.ground_station.dashboard.station_log import StationLog
from gammawatch.ground_station.dashboard.view import MissionView
from gammawatch.ground_station.publisher import field_spec
from gammawatch.ground_station.record import MissionRecord
from gammawatch.protocol import (
    Ack,
    Custody,
    CustodyAction,
    DropCounter,
    Dropped,
    DropReason,
    Fsm,
    Quant,
    Refusal,
    Tiling,
    Verb,
    decode_phi,
    encode_phi,
    search_spec,
)
from gammawatch.protocol.codec import filtered_stack
from gammawatch.protocol.messages import Globals, Tile
from gammawatch.protocol.validation import PhiPatch
from helpers.hostile import drone_state


def kinds(view: MissionView) -> list[str]:
    return [e["kind"] for e in view.frame(0, 0)["events"]]


def test_fsm_changes_make_take_offs_landings_and_failsafes() -> None:
    cfg = Deployment()
    view, t = MissionView(cfg, DropCounter()), time.time()
    for seq, fsm in enumerate([Fsm.CHARGING, Fsm.TAKING_OFF, Fsm.AIRBORNE, Fsm.AIRBORNE, Fsm.LINK_LOST, Fsm.LANDING, Fsm.IDLE], 1):
        view.on_state(drone_state(cfg, seq=seq, t=t + seq * 0.05, fsm=fsm, vel=(0.0, 0.1)))
    view.on_state(drone_state(cfg, seq=99, t=t, fsm=Fsm.OVERRIDDEN))  # older than the latest: ignored
    assert kinds(view) == ["drone", "take_off", "airborne", "failsafe", "landing", "landed"]
    (d1,) = view.frame(0, 0)["drones"]
    assert d1["fsm"] == "idle" and d1["heading"] == round(np.pi / 2, 3)


def test_custody_says_claims_and_hand_overs_once() -> None:
    cfg = Deployment()
    view, t, field = MissionView(cfg, DropCounter()), time.time(), cfg.field.grid().fingerprint()
    custody = lambda dt, action, sender, holder, heir=None: Custody(
        field=field, t=t + dt, object="car", sender=sender, holder=holder, action=action, pos=(0.1, 0.2), heir=heir,
    )
    view.on_custody(custody(0.0, CustodyAction.CLAIM, "d1", "d1"))
    view.on_custody(custody(0.5, CustodyAction.CLAIM, "d1", "d1"))  # the holder's repeated claim
    view.on_custody(custody(0.6, CustodyAction.CLAIM, "d1", "d1", "d2"))  # it calls d2 over
    view.on_custody(custody(0.8, CustodyAction.CLAIM, "d1", "d1", "d2"))  # and repeats the call
    view.on_custody(custody(1.0, CustodyAction.HANDOVER, "d1", "d2"))
    events = view.frame(0, 0)["events"]
    assert [e["text"] for e in events] == ["d1 claims car", "d1 calls d2 to take car over", "car handed over from d1 to d2"]
    assert view.frame(0, 0)["custody"] == [{"object": "car", "holder": "d2", "pos": [0.1, 0.2], "action": "handover"}]


def test_a_frame_carries_only_what_the_page_has_not_seen() -> None:
    cfg = Deployment()
    drops = DropCounter()
    view = MissionView(cfg, drops)
    tiling = Tiling(cfg.field.grid(), cfg.ground.tile_cells)
    w = tiling.window(1, 0)
    phi = np.random.default_rng(0).random(w.shape)
    data = encode_phi(phi, Quant.U16)
    tile = Tile(field=cfg.field.grid().fingerprint(), t=time.time(), epoch=1, tx=1, ty=0, ix0=w.ix0, iy0=w.iy0,
                nx=w.shape[1], ny=w.shape[0], quant=Quant.U16, data=data)
    view.on_block(PhiPatch(message=tile, window=w, phi=phi))
    view.on_ack(Ack(field=tile.field, t=time.time(), drone="d1", verb=Verb.LAND, command_t=1.0, operator="ana", ok=True))
    first = view.frame(0, 0)
    (block,) = first["blocks"]
    # the planes in zlib for the browser to inflate, not the wire's Zstandard: the same φ, quantised
    planes = zlib.decompress(base64.b64decode(block["d"]))
    assert planes == filtered_stack(decode_phi(data, w.shape, Quant.U16)[None], Quant.U16)[0].tobytes()
    assert (block["ix0"], block["nx"], block["q"]) == (w.ix0, w.shape[1], "u16")
    assert view.frame(0, 0)["blocks"][0] is block  # coded once, whichever pages ask for it
    assert [e["text"] for e in first["events"]] == ["d1: land by ana done"]
    again = view.frame(first["blocks_seen"], first["events_seen"])
    assert again["blocks"] == [] and again["events"] == []
    drops.add(Dropped(DropReason.STALE))
    view.note_drops()
    assert kinds(view)[-1] == "drops" and "dashboard 1" in view.frame(0, 0)["events"][-1]["text"]
    view.note_drops()  # nothing new: nothing said
    assert kinds(view).count("drops") == 1


def test_the_stations_refusals_come_from_its_record(tmp_path) -> None:
    cfg = Deployment()
    view = MissionView(cfg, DropCounter())
    path = tmp_path / "mission.sqlite"
    log = StationLog(str(path), view)
    log.poll()  # no record yet: nothing, and no error
    record = MissionRecord(str(path))
    try:
        record.event(1.0, 1, "started", "{}")
        record.flush()
        log.poll()  # the history before the dashboard is left out
        record.event(2.0, 1, "refused", "γ = -0.01 by ana: above J_ub = -1.2, what the searching team can hold")
        record.event(2.1, 1, "gamma", "γ = -1.5 by ana")  # the globals tell this one
        record.event(2.2, 1, "clock_skew", "d2's states are refused as stale")
        record.flush()
        log.poll()
        log.poll()  # each row once
    finally:
        record.close()
    events = view.frame(0, 0)["events"]
    assert [(e["kind"], e["text"][:28]) for e in events] == [
        ("refused", "station: γ = -0.01 by ana: a"), ("station", "station: d2's states are ref"),
    ]


def test_a_drone_refusing_the_stations_globals_is_said_when_that_changes_every_10_s_at_most() -> None:
    # the station takes its states and it looks healthy from here: its states say it refuses
    cfg = Deployment()
    view, t = MissionView(cfg, DropCounter()), 1000.0
    refused = (None, Refusal.DRONES, Refusal.DRONES, None, Refusal.CLOCK, Refusal.CLOCK, None, None)
    for seq, (dt, why) in enumerate(zip((0.0, 0.05, 0.1, 5.0, 10.0, 10.1, 20.05, 20.1), refused, strict=True), 1):
        view.on_state(drone_state(cfg, seq=seq, t=t + dt, fsm=Fsm.CHARGING, refused=why, drops={"mismatch": seq}))
    said = [(e["t"], e["text"]) for e in view.frame(0, 0)["events"] if e["kind"] == "globals_refused"]
    assert said == [
        (t + 0.05, "d1 refuses the station's globals and holds as with no station: the two deployments list other drones"),
        # back at 5.0 s, then off by its clock at 10.0 s: within 10 s of the last said, and then said as it is
        (t + 10.1, "d1 refuses the station's globals and holds as with no station: the drone's clock is off the station's by more "
                   "than a message may be (time sync)"),
        (t + 20.1, "d1 takes the station's globals again"),
    ]
    view.on_state(drone_state(cfg, seq=99, t=t + 21.0, fsm=Fsm.CHARGING, refused=Refusal.SEARCH))
    assert view.frame(0, 0)["drones"][0]["refused"] == "the two deployments have other search parameters"  # the row says it


def test_the_searching_drones_reach_the_page_as_names() -> None:
    cfg = replace(Deployment(), drones=Deployment().drones[:3])
    roster = cfg.limits().roster
    ids = [d.id for d in cfg.drones]
    g = Globals(
        field=cfg.field.grid().fingerprint(), t=100.0, epoch=1, n=2, roster=roster.digest,
        airborne=roster.bits(ids[1:]), searching=roster.bits([ids[2]]), phi_total=1.0, area=1.0, J=0.0, gamma=-1.0,
        J_ub=None, field_spec=field_spec(cfg), search=search_spec(cfg.search.params()), tile_cells=32, paused=False,
    )
    view = MissionView(cfg, DropCounter())
    view.on_globals(g)
    frame = view.frame(0, 0)["globals"]
    assert frame["searching"] == [ids[2]] and frame["n"] == 2


def test_rows_the_station_record_loses_are_told_from_its_globals_every_10_s_at_most() -> None:
    """A full disk loses the record's own note of its lost rows: the globals say it instead."""
    cfg = Deployment()
    view = MissionView(cfg, DropCounter())
    g = Globals(
        field=cfg.field.grid().fingerprint(), t=100.0, epoch=1, n=0, roster=cfg.limits().roster.digest,
        airborne=cfg.limits().roster.bits([]), searching=cfg.limits().roster.bits([]), phi_total=1.0, area=1.0, J=0.0, gamma=-1.0,
        J_ub=None, field_spec=field_spec(cfg), search=search_spec(cfg.search.params()), tile_cells=32, paused=False,
    )
    for t, lost in ((100.0, 0), (100.05, 3), (100.1, 9), (110.2, 40)):
        view.on_globals(replace(g, t=t, record_errors=lost))
    told = [e for e in view.frame(0, 0)["events"] if "record" in e["text"]]
    assert [(e["t"], "lost 3 row(s)" in e["text"] or "lost 37 row(s)" in e["text"]) for e in told] == [(100.05, True), (110.2, True)]
