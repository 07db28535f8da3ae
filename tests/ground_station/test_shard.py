"""A ground station in shards (ground_station.shard): the bands' parts sum to the unsharded station's globals."""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import numpy as np
import pytest

from gammawatch.config import load
from gammawatch.errors import ConfigError
from gammawatch.field import Field
from gammawatch.ground_station.publisher import tile_messages
from gammawatch.ground_station.record import MissionRecord
from gammawatch.ground_station.replay import replay
from gammawatch.ground_station.service import GroundStation
from gammawatch.ground_station.shard import Region, Shard, least
from gammawatch.protocol import DropReason, Kind, Partial, Quant, Tiling, Validator, encode
from gammawatch.protocol.codec import step
from helpers.processes import GroundProcess, agent, finish, port_of, write_config
from helpers.states import Clock, drone_state

STEPS = 60


def _stations(tmp_path, n: int, clock: Clock) -> list[GroundStation]:
    """Shards 0..n−1 of one deployment (each its own record and snapshot), or the whole station for n = 0."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    cfg = load(write_config(tmp_path, "shards", initial_phi=0.5))
    if n == 0:
        return [GroundStation(cfg, clock=clock)]
    return [GroundStation(cfg, clock=clock, shard=Shard(k, n)) for k in range(n)]


def _fly(stations: list[GroundStation], clock: Clock, steps: int = STEPS) -> list:
    """Three drones crossing the field, the bands' boundaries among them, the same states to every
    station; shard 0 hears the others' partials as it would over Zenoh. Each tick's globals."""
    out = []
    start = np.array([[-1.2, -1.0], [0.0, -0.1], [1.0, 0.9]])
    heading = np.array([[0.4, 0.6], [0.5, 0.2], [-0.3, -0.6]])
    for k in range(steps):
        clock.t += 0.05
        pos = start + 0.0125 * k * heading  # 1.5 cm or less a state: a plausible next one
        for gs in stations:
            for i, p in enumerate(pos):
                state = drone_state(gs.cfg, clock, id=f"d{i + 1}", seq=k + 1, pos=(float(p[0]), float(p[1])))
                assert gs.on_state(state) is None
        for gs in stations[1:]:  # the others first, so that shard 0 sums this tick's parts
            gs.step(clock())
            gs.station.globals(1, time.monotonic())
            part = gs.partial()
            assert part is not None and stations[0].on_partial(part) is None
        out.append(stations[0].step(clock()))
    for gs in stations:
        gs.record.close()
    return out


@pytest.mark.parametrize("n", [2, 3, 5])
def test_the_shards_globals_equal_the_unsharded_stations_to_round_off(tmp_path, n: int) -> None:
    clock = Clock()
    start = clock.t
    whole = _stations(tmp_path / "whole", 0, clock)
    shards = _stations(tmp_path / "sharded", n, clock)
    unsharded = _fly(whole, clock)
    clock.t = start
    sharded = _fly(shards, clock)
    for a, b in zip(unsharded, sharded, strict=True):
        assert b.J == pytest.approx(a.J, rel=1e-12, abs=1e-12) and b.phi_total == pytest.approx(a.phi_total, rel=1e-12)
        assert (b.n, b.airborne, b.in_force) == (a.n, a.airborne, a.in_force)
    assert abs(unsharded[-1].J - unsharded[0].J) > 1e-3  # the drones changed φ
    # φ cell for cell, band by band, and the tiles each shard sends are the unsharded station's bytes
    phi = whole[0].integ.phi()
    for gs in shards:
        r = gs.region
        np.testing.assert_allclose(gs.integ.phi(), phi[r.iy0 : r.iy1], rtol=0, atol=1e-12)
        tiles = r.tiles()
        mine = tile_messages(gs.integ, gs.tiling, tiles, 1, gs.quant, r)
        theirs = tile_messages(whole[0].integ, whole[0].tiling, tiles, 1, gs.quant)
        assert [encode(m) for m in mine] == [encode(m) for m in theirs]
    assert sorted(t for gs in shards for t in gs.region.tiles()) == sorted(whole[0].tiling.all())


def test_a_silent_shard_counts_at_the_least_its_band_can_hold_and_is_recorded(tmp_path) -> None:
    clock = Clock()
    elected, other = _stations(tmp_path, 2, clock)
    g = elected.step(clock())  # shard 1 not heard yet
    floor = least(elected.band_areas[1], elected.search)
    assert g.J == pytest.approx(elected.integ.J() + floor.J) and g.phi_total == pytest.approx(elected.integ.phi_total() + floor.area)
    other.station.globals(1, time.monotonic())
    part = other.partial()
    assert part is not None and elected.on_partial(part) is None
    heard = elected.step(clock())
    assert heard.J == pytest.approx(elected.integ.J() + part.J) and heard.J > g.J
    clock.t += elected.cfg.ground.max_age + 0.1  # its partial is stale now
    later = elected.step(clock())
    assert later.J == pytest.approx(elected.integ.J() + floor.J)
    elected.record.flush()
    texts = [row["text"] for row in elected.record.rows("event") if row["kind"] == "shard"]
    assert texts == [
        "shard 1/2 silent: its band counts at its least J", "shard 1/2 started its band afresh at φ₀ = 0.5 (no snapshot of it)",
        "shard 1/2 heard again", "shard 1/2 silent: its band counts at its least J",
    ]
    elected.record.close()
    other.record.close()


def test_a_partial_counts_by_its_own_time_and_only_if_its_band_could_give_it(tmp_path) -> None:
    """One the validator let in up to max_age old had counted for max_age more after it came (review)."""
    clock = Clock()
    elected, other = _stations(tmp_path, 2, clock)
    other.station.globals(1, time.monotonic())
    other.step(clock())
    part = other.partial()
    assert part is not None
    clock.t += 0.2  # four ticks on: it has just arrived, but is of four ticks ago
    assert elected.on_partial(part) is None
    g = elected.step(clock())
    assert g.J == pytest.approx(elected.integ.J() + least(elected.band_areas[1], elected.search).J)
    area = elected.band_areas[1]
    for bad in ({"area": 2 * area}, {"phi_total": 1.5 * area}, {"J": 1.5 * least(area, elected.search).J}):
        assert elected.on_partial(Partial(**{**_fields(part), "t": clock(), **bad})).reason is DropReason.IMPLAUSIBLE
    newer = Partial(**{**_fields(part), "t": clock()})
    assert elected.on_partial(newer) is None and elected.on_partial(part) is None  # the older one arrives late
    assert elected._partials[1] is newer
    elected.record.close()
    other.record.close()


def test_a_shard_publishes_nothing_until_it_follows_the_elected_shards_epoch(tmp_path) -> None:
    clock = Clock()
    _, other = _stations(tmp_path, 2, clock)
    other.step(clock())
    assert other.partial() is None and other.tile_epoch() is None
    other.station.globals(7, time.monotonic())
    part = other.partial()
    assert part is not None and part.epoch == 7 and other.tile_epoch() == 7
    other.record.close()


def test_partials_are_validated_like_every_message(tmp_path) -> None:
    clock = Clock()
    elected, other = _stations(tmp_path, 2, clock)
    other.station.globals(1, time.monotonic())
    good = other.partial()
    assert good is not None
    v = Validator(elected.keys, Tiling(elected.field, elected.cfg.ground.tile_cells), elected.limits, clock=clock)
    key = elected.keys.partial(1)
    assert isinstance(v.check(Kind.PARTIAL, key, encode(good)), Partial)
    area = elected.field.area
    for bad, reason in (
        (good, DropReason.SENDER, ),  # on shard 0's key
        (Partial(**{**_fields(good), "phi_total": 2 * area}), DropReason.IMPLAUSIBLE),
        (Partial(**{**_fields(good), "J": 1.0}), DropReason.IMPLAUSIBLE),
        (Partial(**{**_fields(good), "shard": 5, "shards": 2}), DropReason.IMPLAUSIBLE),
        (Partial(**{**_fields(good), "J": float("nan")}), DropReason.NON_FINITE),
    ):
        where = elected.keys.partial(0) if bad is good else elected.keys.partial(bad.shard)
        dropped = v.check(Kind.PARTIAL, where, encode(bad))
        assert not isinstance(dropped, Partial) and dropped.reason is reason, dropped
    # one of another count of shards, or claiming the elected shard's own band, is refused there
    assert elected.on_partial(Partial(**{**_fields(good), "shards": 3})).reason is DropReason.MISMATCH
    assert elected.on_partial(Partial(**{**_fields(good), "shard": 0})).reason is DropReason.MISMATCH
    elected.record.close()
    other.record.close()


def _fields(m: Partial) -> dict:
    return {name: getattr(m, name) for name in m.__struct_fields__}


def test_shards_are_given_as_k_of_n_and_cut_the_tile_rows_into_contiguous_bands(tmp_path) -> None:
    assert Shard.parse("1/4") == Shard(1, 4) and str(Shard(1, 4)) == "1/4"
    for text in ("4/4", "1", "-1/2", "0/0", "a/b", "0/65"):
        with pytest.raises(ConfigError):
            Shard.parse(text)
    cfg = load(write_config(tmp_path, "bands"))
    tiling = Tiling(cfg.field.grid(), cfg.ground.tile_cells)
    rows = tiling.shape[0]
    bands = [Region.of(Shard(k, 3), tiling) for k in range(3)]
    assert bands[0].ty0 == 0 and bands[-1].ty1 == rows and all(a.ty1 == b.ty0 for a, b in itertools.pairwise(bands))
    assert sum(b.field.area for b in bands) == pytest.approx(tiling.field.area)
    assert Region.of(Shard(), tiling).field == tiling.field  # unsharded: the field itself (its snapshots)
    with pytest.raises(ConfigError, match="one shard per row"):
        Region.of(Shard(0, rows + 1), tiling)
    assert Shard().path(tmp_path / "phi.snapshot") == tmp_path / "phi.snapshot"  # unsharded: the files as before
    assert Shard().record(tmp_path / "m.sqlite") == tmp_path / "m.sqlite"
    assert Shard(1, 3).path(tmp_path / "phi.snapshot").name == "phi.shard1of3.snapshot"
    assert Shard(0, 3).path(tmp_path / "phi.snapshot").name == "phi.shard0of3.snapshot"  # a band's
    assert Shard(0, 3).record(tmp_path / "m.sqlite").name == "m.sqlite"  # the station's record
    assert Shard(2, 3).record(tmp_path / "m.sqlite").name == "m.shard2of3.sqlite"


@pytest.mark.timeout(120)
def test_two_shard_processes_over_zenoh_send_the_whole_map_of_one_epoch_as_the_reference_integrates_it(tmp_path) -> None:
    """Shard 0 listens, shard 1 connects to it; three drones fly circles for 4 s across both bands.

    Every tile a client receives passes its validator, all carry shard 0's epoch, both bands'
    rows arrive, and each sample equals φ replayed from the record of the shard that sent it
    (that shard's own ticks), to the tiles' quantisation. Shard 1 is then killed: shard 0 says so
    and its globals count the band at its least J."""
    config = write_config(tmp_path, "shards", initial_phi=0.5)
    cfg = load(config)
    elected = GroundProcess(config, port_of(config), "--shard", "0/2")
    other = GroundProcess(config, None, "--shard", "1/2")
    try:
        drones = agent("drones", config, duration=4.0)
        tiles = agent("tiles", config, duration=4.0, out=tmp_path / "tiles.npz", samples=24)
        finish(drones)
        finish(tiles)
        assert other.kill() != 0
        time.sleep(1.0)
        assert elected.stop() == 0
    finally:
        for proc in (elected, other):
            if proc.proc.poll() is None:
                proc.kill()
    got = np.load(tmp_path / "tiles.npz")
    tiling = Tiling(cfg.field.grid(), cfg.ground.tile_cells)
    assert got["received"] > 100 and got["dropped"] == 0
    assert got["epochs"].tolist() == [1] and got["rows"].tolist() == list(range(tiling.shape[0]))
    band0 = Region.of(Shard(0, 2), tiling)
    records = {k: MissionRecord(Shard(k, 2).record(Path(cfg.ground.record_path))) for k in (0, 1)}
    assert records[0].path == Path(cfg.ground.record_path)  # shard 0 keeps the station's record
    try:
        seen = set()
        for k, (t, tx, ty) in enumerate(zip(got["t"], got["tx"], got["ty"], strict=True)):
            shard = 0 if band0.owns((int(tx), int(ty))) else 1
            seen.add(shard)
            ref = replay(records[shard], cfg.field.grid(), cfg.search.params(), 0.5, float(t))
            assert np.abs(got[f"phi{k}"] - ref[tiling.window(int(tx), int(ty)).slices]).max() <= step(Quant.U16) / 2 + 1e-9
        assert seen == {0, 1}
        events = [row["text"] for row in records[0].rows("event") if row["kind"] == "shard"]
        assert events[-2:] == ["shard 1/2 heard again", "shard 1/2 silent: its band counts at its least J"], events
        ticks = records[0].rows("tick")
        band1 = least(Region.of(Shard(1, 2), tiling).field.area, cfg.search.params())
        assert ticks[-1]["J"] < band1.J < 0.0  # the last ticks count band 1 at its least
    finally:
        for record in records.values():
            record.close()


def test_a_shard_hears_the_rows_of_regions_whose_drones_may_reach_its_band(tmp_path):
    """States are keyed by region (docs/design.md §9): a shard other than the elected one
    subscribes to the rows of regions near its band; every drone within the radius of its
    band (in y) puts its state in one of them. The elected shard hears every drone."""
    clock = Clock()
    stations = _stations(tmp_path, 3, clock)
    try:
        keys = stations[0].keys
        radius = stations[0].tiling.local_radius(stations[0].search.R, stations[0].cfg.ground.tile_margin)
        assert stations[0].states_heard() == [keys.states]
        for gs in stations[1:]:
            assert gs.states_heard() == [keys.states_in_row(ty) for ty in gs.region.heard_rows(radius)]
    finally:
        for gs in stations:
            gs.record.close()
    tiling, radius = Tiling(Field(-50.0, 50.0, -40.0, 40.0, 0.5), 8), 9.3  # 20 rows of 4 m regions
    f, rng = tiling.field, np.random.default_rng(4)
    for k in range(4):
        region = Region.of(Shard(k, 4), tiling)
        rows, band = set(region.heard_rows(radius)), region.field
        assert len(rows) <= 5 + 2 * 3  # its 5 rows and the 3 on each side within 9.3 m
        for p in rng.uniform([f.x_min, f.y_min - 0.5], [f.x_max, f.y_max + 0.5], (400, 2)):
            if band.y_min - radius <= p[1] <= band.y_max + radius:
                assert tiling.region_of(p)[1] in rows, (k, p)
