"""Drone states by region over real Zenoh, through an in-process ground station (companion.hearing)."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from gammawatch.companion.hearing import Hearing, StatePublisher
from gammawatch.companion.neighbours import Neighbours
from gammawatch.config import load
from gammawatch.ground_station.service import GroundStation
from gammawatch.protocol import Globals, Inbox, Keys, Kind, SenderOrder, Tiling, Validator
from gammawatch.protocol.session import companion_session
from helpers.hostile import drone_state
from helpers.processes import write_config

FAR, NEAR = np.array([-1.4, -1.1]), (-1.0, -0.8)  # a listener's corner and a drone beside it
SILENT_AT = (1.2, 0.9)  # where d2 falls silent, beyond the corner's hearing
THERE = np.array([0.9, 0.6])  # where the listener flies, to d2's region
FAR_AWAY = (-1.5, -1.2)  # where d3 falls silent later, beyond the hearing of THERE


async def _until(check, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if check():
            return True
        await asyncio.sleep(0.05)
    return check()


def _silent_near(table: Neighbours, drone: str, p) -> bool:
    """``drone`` is in the table as a silent obstacle to whoever passes near ``p``."""
    near = table.near(np.asarray(p, dtype=float), time.monotonic())
    return drone in near.ids and bool(near.silent[near.ids.index(drone)])


def _listener(cfg, keys: Keys, tiling: Tiling, radius: float) -> tuple[Neighbours, Inbox, Hearing]:
    """d1's table of neighbours, its inbox and its hearing, as a companion wires them."""
    order = SenderOrder(rate=cfg.companion.control_rate, max_speed=cfg.ground.max_speed, restart_after=cfg.ground.restart_after)
    table = Neighbours("d1", cfg.search.R, cfg.ground.drone_timeout, order, region_of=tiling.region_of)
    inbox = Inbox(Validator(keys, tiling, cfg.limits(), max_age=cfg.ground.max_age))
    hearing = Hearing(
        keys, tiling, inbox, table, radius, lambda s: table.put(s, time.monotonic()),
        lambda s: table.put_history(s, time.monotonic() - max(0.0, time.time() - s.t)),
    )
    return table, inbox, hearing


@pytest.mark.timeout(60)
async def test_a_drone_hears_its_regions_only_and_learns_of_the_drones_fallen_silent_elsewhere(tmp_path):
    cfg = load(write_config(tmp_path, "hearing"))
    keys, tiling, stop = Keys(cfg.mission), Tiling(cfg.field.grid(), cfg.ground.tile_cells), asyncio.Event()
    service = asyncio.create_task(GroundStation(cfg).run(stop))
    await asyncio.sleep(0.3)
    radius = 2.0 * cfg.search.R + cfg.ground.tile_margin
    assert tiling.region_of(SILENT_AT) not in set(tiling.near(FAR, radius))
    assert tiling.region_of(FAR_AWAY) not in set(tiling.near(THERE, radius))
    table, inbox, hearing = _listener(cfg, keys, tiling, radius)
    try:
        with companion_session(cfg.zenoh) as listener, companion_session(cfg.zenoh) as senders:
            heard_globals: list[Globals] = []
            listener.declare_subscriber(keys.globals, inbox.callback(Kind.GLOBALS, heard_globals.append))
            hearing.follow(listener, FAR, time.monotonic())
            d2, d3 = StatePublisher(senders, keys, tiling, "d2"), StatePublisher(senders, keys, tiling, "d3")
            await asyncio.sleep(0.5)  # the subscriptions reach the station
            seq = 0

            async def fly_d3(pos, seconds: float) -> None:
                nonlocal seq
                for _ in range(round(seconds / 0.05)):
                    seq += 1
                    d3.put(drone_state(cfg, id="d3", seq=seq, pos=pos))
                    await asyncio.sleep(0.05)

            for k in range(1, 21):  # 1 s of both; then d2 falls silent, d3 flies on
                d2.put(drone_state(cfg, id="d2", seq=k, pos=SILENT_AT))
                await fly_d3(NEAR, 0.05)
            assert d2.region == tiling.region_of(SILENT_AT)
            heard = table.near(FAR, time.monotonic())
            assert heard.ids == ("d3",), "the corner heard a drone outside its regions, or not the one beside it"
            assert inbox.counter.dropped == 0
            await fly_d3(NEAR, cfg.ground.drone_timeout + 0.5)  # d2 has been silent a while now

            # the listener flies to d2's region: it learns of d2 at once, from the station's reply
            hearing.follow(listener, THERE, time.monotonic())
            assert await _until(lambda: _silent_near(table, "d2", THERE), 5.0), "the drone fallen silent there was never learned of"
            near = table.near(THERE, time.monotonic())
            assert near.flying[near.ids.index("d2")] and np.allclose(near.positions[near.ids.index("d2")], SILENT_AT, atol=0.05)
            # d3, heard fresh where the listener no longer hears, left its hearing: forgotten
            await fly_d3(FAR_AWAY, 0.5)
            assert "d3" not in table.near(np.array(FAR_AWAY), time.monotonic()).ids

            # d3 falls silent there, where the listener does not hear: the station's globals name it,
            # the listener asks after it, and its way home is kept clear by this drone too
            assert await _until(lambda: bool(heard_globals) and "d3" in heard_globals[-1].silent, 5.0), \
                "the station never named d3 silent"
            hearing.follow(listener, THERE, time.monotonic(), heard_globals[-1].silent)
            assert await _until(lambda: _silent_near(table, "d3", FAR_AWAY), 5.0), \
                "the drone the station named silent was never asked after"
            for publisher in (d2, d3):
                publisher.undeclare()
    finally:
        hearing.close()
        stop.set()
        await asyncio.wait_for(service, 5.0)


@pytest.mark.timeout(60)
async def test_a_drone_flying_out_of_the_regions_heard_is_forgotten_not_taken_for_silent(tmp_path):
    """Its first state past the edge comes under the region it left (``StatePublisher``): the
    listener sees where it went. Else its last state heard went stale, it read as silent, and its
    way home was an obstacle: a searcher's failed solve, 2 m from the drone, under CI's flood."""
    cfg = load(write_config(tmp_path, "leaving"))
    keys, tiling, stop = Keys(cfg.mission), Tiling(cfg.field.grid(), cfg.ground.tile_cells), asyncio.Event()
    service = asyncio.create_task(GroundStation(cfg).run(stop))
    await asyncio.sleep(0.3)
    radius = 2.0 * cfg.search.R + cfg.ground.tile_margin
    heard_regions = set(tiling.near(FAR, radius))
    # d3 flies east along y = NEAR's at u_max, 0.015 m a state, out of the corner's regions
    path = [np.array(NEAR) + np.array([0.015 * k, 0.0]) for k in range(400)]
    out = next(k for k, q in enumerate(path) if tiling.region_of(q) not in heard_regions)
    path = path[: out + 20]
    table, inbox, hearing = _listener(cfg, keys, tiling, radius)
    try:
        with companion_session(cfg.zenoh) as listener, companion_session(cfg.zenoh) as sender:
            hearing.follow(listener, FAR, time.monotonic())
            d3 = StatePublisher(sender, keys, tiling, "d3")
            await asyncio.sleep(0.5)  # the subscription reaches the station
            for seq, q in enumerate(path, start=1):
                d3.put(drone_state(cfg, id="d3", seq=seq, pos=(float(q[0]), float(q[1]))))
                await asyncio.sleep(0.05)
            assert d3.region == tiling.region_of(path[-1]) and d3.region not in heard_regions
            last_heard = table._latest.get("d3") or table._left.get("d3")
            assert last_heard is not None and tiling.region_of(last_heard[0].pos) not in heard_regions, \
                "the listener never heard where d3 went"
            await asyncio.sleep(cfg.ground.drone_timeout + 0.5)  # what it heard of d3 is stale by now
            # from anywhere on d3's way home (its pad unknown here: from where it was last heard)
            for p in (FAR, np.array(NEAR), path[out - 1]):
                assert "d3" not in table.near(np.asarray(p, dtype=float), time.monotonic()).ids
            # asked after at the station all the same, in case it fell silent just past the edge,
            # before the station names it (drone_timeout later): d3 did fall silent, where it flew
            # on to, and the reply puts it there, an obstacle on its way as any silent drone
            side = cfg.ground.tile_cells * cfg.field.res
            assert "d3" in table.to_ask(time.monotonic(), hearing=(FAR, radius + np.sqrt(2.0) * side))
            assert "d3" not in table.to_ask(time.monotonic(), hearing=(FAR, 0.5))  # not where it cannot matter
            hearing.follow(listener, FAR, time.monotonic())
            assert await _until(lambda: "d3" in table._latest, 5.0), "the station's reply never came"
            assert table._latest["d3"][0].seq == len(path), "the reply did not bring d3's last state"
            assert _silent_near(table, "d3", path[-1])
            assert inbox.counter.dropped == 0
            d3.undeclare()
    finally:
        hearing.close()
        stop.set()
        await asyncio.wait_for(service, 5.0)
