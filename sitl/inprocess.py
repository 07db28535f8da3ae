"""A whole mission in one event loop: real Zenoh, real MAVSDK, the built-in vehicles.

The ground station and the companions run as asyncio tasks, the vehicles in the simulator's
thread; everything talks over loopback sockets exactly as the separate processes of
``python -m gammawatch.sitl demo`` do, so that a test or a benchmark can look inside each part while
it flies.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from gammawatch.companion.companion import Companion
from gammawatch.config import Deployment, DroneSection
from gammawatch.ground_station.service import GroundStation
from gammawatch.protocol import Fsm

from .demo import demo_deployment, pack_rates
from .swarm import MISSION_PARAMS
from .vehicles import BatteryConfig, Layout, ServerConfig, VehicleConfig, VehicleServer


@dataclass
class World:
    cfg: Deployment
    server: VehicleServer
    companions: dict[str, Companion]
    ground_stop: asyncio.Event
    ground_task: asyncio.Task
    companion_stop: asyncio.Event = field(default_factory=asyncio.Event)
    tasks: list[asyncio.Task] = field(default_factory=list)

    async def until(self, predicate: Callable[[], bool], timeout: float, what: str) -> float:
        """Wait until ``predicate()`` holds; returns the seconds it took."""
        start = time.monotonic()
        while not predicate():
            for task in [self.ground_task, *self.tasks]:
                if task.done() and (error := task.exception()) is not None:
                    raise error
            if time.monotonic() - start > timeout:
                states = {k: c.state.fsm.value for k, c in self.companions.items()}
                raise AssertionError(f"not within {timeout:g} s: {what} (companions: {states})")
            await asyncio.sleep(0.05)
        return time.monotonic() - start

    def fsm(self, drone: str = "d1") -> Fsm:
        return self.companions[drone].state.fsm

    async def stop_ground(self) -> None:
        self.ground_stop.set()
        await self.ground_task

    async def stop_companions(self) -> None:
        """Stop every companion as a signal would: each lands its drone first (``land_before_exit``)."""
        self.companion_stop.set()
        await asyncio.wait_for(asyncio.gather(*self.tasks, return_exceptions=True), 60)


@contextlib.asynccontextmanager
async def flying_world(
    tmp_path: Path, drones: int = 1, battery_speed: float = 1.0, listed: tuple[str, ...] = (),
    clock_offset: float = 0.0, step_on_pose: bool = True, commanded_landing: bool | None = None,
    station_lists: tuple[str, ...] = (),
) -> AsyncIterator[World]:
    """``drones`` flying drones; ``listed``: more ids the deployment lists, with no vehicle
    and no companion, for a test to speak as; ``clock_offset``: s the companions' wall clocks
    run ahead of the ground station's (a Raspberry Pi has no real-time clock); ``step_on_pose``,
    ``commanded_landing``: the companions' settings of those names; ``station_lists``: more ids
    only the station's deployment lists, so that its roster is not the companions'."""
    flying = demo_deployment(drones, tmp_path, battery_speed)
    flying = msgspec.structs.replace(flying, companion=msgspec.structs.replace(
        flying.companion, step_on_pose=step_on_pose, commanded_landing=commanded_landing,
    ))
    drain, charge = pack_rates(flying)
    vehicle = VehicleConfig(
        battery=BatteryConfig(initial_mah=5000.0, drain_mah_per_s=drain, charge_mah_per_s=charge),
        ekf_settle_s=0.5,
        params=tuple(MISSION_PARAMS.items()),
    )
    # pads across the field's middle, a metre apart (the demo's lie along its edges): pads must
    # lie Deployment.pad_spacing() apart (0.9 m) even for drones that never fly
    unflown = tuple(
        DroneSection(id=k, pad=(float(j) - 0.5 * (len(listed) + len(station_lists) - 1), 0.0), mavlink="udpin://127.0.0.1:9")
        for j, k in enumerate(listed + station_lists)
    )
    cfg = msgspec.structs.replace(flying, drones=flying.drones + unflown[: len(listed)])
    links = ServerConfig(links=tuple(d.mavlink for d in flying.drones))
    server = VehicleServer(Layout.from_deployment(flying), vehicle, links)
    ground_stop = asyncio.Event()
    with server:
        station = msgspec.structs.replace(cfg, drones=cfg.drones + unflown[len(listed) :])
        ground_task = asyncio.create_task(GroundStation(station).run(ground_stop))
        wall = (lambda: time.time() + clock_offset) if clock_offset else time.time
        companions = {d.id: Companion(cfg, d.id, wall=wall) for d in flying.drones}
        world = World(cfg, server, companions, ground_stop, ground_task)
        world.tasks = [asyncio.create_task(c.run(world.companion_stop)) for c in companions.values()]
        try:
            yield world
        finally:
            await world.stop_companions()
            ground_stop.set()
            await asyncio.gather(ground_task, return_exceptions=True)
