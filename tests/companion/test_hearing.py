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
from gammawatch.protocol import Inbox, Keys, SenderOrder, Tiling, Validator
from gammawatch.protocol.session import companion_session
from helpers.hostile import drone_state
from helpers.processes import write_config

FAR, NEAR = np.array([-1.4, -1.1]), (-1.0, -0.8)  # a listener's corner and a drone beside it
SILENT_AT = (1.2, 0.9)  # where d2 falls silent, beyond the corner's hearing


async def _until(check, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if check():
            return True
        await asyncio.sleep(0.05)
    return check()


@pytest.mark.timeout(60)
async def test_a_drone_hears_its_regions_only_and_learns_of_one_fallen_silent_in_a_region_it_comes_to(tmp_path):
    cfg = load(write_config(tmp_path, "hearing"))
    keys, tiling, stop = Keys(cfg.mission), Tiling(cfg.field.grid(), cfg.ground.tile_cells), asyncio.Event()
    service = asyncio.create_task(GroundStation(cfg).run(stop))
    await asyncio.sleep(0.3)
    radius = 2.0 * cfg.search.R + cfg.ground.tile_margin
    assert tiling.region_of(SILENT_AT) not in set(tiling.near(FAR, radius))
    order = SenderOrder(rate=cfg.companion.control_rate, max_speed=cfg.ground.max_speed, restart_after=cfg.ground.restart_after)
    table = Neighbours("d1", cfg.search.R, cfg.ground.drone_timeout, order, region_of=tiling.region_of)
    inbox = Inbox(Validator(keys, tiling, cfg.limits(), max_age=cfg.ground.max_age))
    hearing = Hearing(
        keys, tiling, inbox, table, radius, lambda s: table.put(s, time.monotonic()),
        lambda s: table.put_history(s, time.monotonic() - max(0.0, time.time() - s.t)),
    )
    try:
        with companion_session(cfg.zenoh) as listener, companion_session(cfg.zenoh) as senders:
            hearing.follow(listener, FAR, time.monotonic())
            d2, d3 = StatePublisher(senders, keys, tiling, "d2"), StatePublisher(senders, keys, tiling, "d3")
            await asyncio.sleep(0.5)  # the subscriptions reach the station
            for seq in range(1, 21):  # 1 s of both; then d2 falls silent, d3 flies on
                d2.put(drone_state(cfg, id="d2", seq=seq, pos=SILENT_AT))
                d3.put(drone_state(cfg, id="d3", seq=seq, pos=NEAR))
                await asyncio.sleep(0.05)
            assert d2.region == tiling.region_of(SILENT_AT)
            heard = table.near(FAR, time.monotonic())
            assert heard.ids == ("d3",), "the corner heard a drone outside its regions, or not the one beside it"
            assert inbox.counter.accepted >= 15 and inbox.counter.dropped == 0
            await asyncio.sleep(cfg.ground.drone_timeout + 0.5)  # d2 has been silent a while now
            # the listener flies to d2's region: it learns at once of d2 from the station's reply
            there = np.array(SILENT_AT) + np.array([-0.3, -0.3])
            hearing.follow(listener, there, time.monotonic())
            assert await _until(lambda: "d2" in table.near(there, time.monotonic()).ids, 5.0), \
                "the drone fallen silent there was never learned of"
            near = table.near(there, time.monotonic())
            k = near.ids.index("d2")
            assert near.silent[k] and near.flying[k] and np.allclose(near.positions[k], SILENT_AT, atol=0.05)
            d2.undeclare()
            d3.undeclare()
    finally:
        hearing.close()
        stop.set()
        await asyncio.wait_for(service, 5.0)
