"""The flight every autopilot must fly with the real MAVSDK: arm, take off, offboard velocity, land.

Imported by the tests for the in-process built-in simulator, and run as a script
(``python mavsdk_mission.py --autopilot ardupilot|builtin``) inside a network namespace of its
own, where it starts the swarm itself and prints its report as JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pymap3d
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

ALTITUDE = 1.2
NORTH_SPEED, OFFBOARD_S = 0.5, 3.0


@dataclass
class Report:
    autopilot_type: str = ""
    modes: list[str] = field(default_factory=list)
    battery_percent: float = math.nan
    climbed_to: float = math.nan
    north_moved: float = math.nan
    landed_and_disarmed: bool = False
    arm_attempts: int = 0


async def _first(stream):
    async for item in stream:
        return item


async def _until(stream, predicate, timeout: float):
    async def wait():
        async for item in stream:
            if predicate(item):
                return item

    return await asyncio.wait_for(wait(), timeout)


async def _arm_and_take_off(action: ActionAsync, deadline: float) -> int:
    """Arm and take off, arming again whenever the take-off is refused; returns the arm attempts.

    ArduCopter SITL arms (in STABILIZE) some 20 s before its EKF has a position, refuses
    GUIDED and so the take-off ("requires position") until ~40 s after boot, and disarms by
    itself DISARM_DELAY (10 s) after arming on the ground: a take-off retried without arming
    again is refused until the deadline. Arming an armed ArduCopter is accepted, a no-op.
    """
    attempts = 0
    while True:
        attempts += 1
        try:
            await action.arm()
            await action.takeoff()
            return attempts
        except ActionError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(1.0)


async def fly_mission(url: str, settle_timeout: float = 20.0) -> Report:
    report = Report()
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=30.0)
        assert system is not None, f"no autopilot on {url}"
        report.autopilot_type = Autopilot(await system.autopilot_type()).name
        telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        # a fresh ArduPilot link streams nothing until asked
        await telemetry.set_rate_position(10.0)
        await telemetry.set_rate_battery(2.0)
        await telemetry.set_rate_landed_state(5.0)

        async def watch_modes() -> None:
            async for mode in telemetry.subscribe_flight_mode():
                if not report.modes or report.modes[-1] != mode.name:
                    report.modes.append(mode.name)

        watcher = asyncio.create_task(watch_modes())
        try:
            battery = await asyncio.wait_for(_first(telemetry.subscribe_battery()), 10)
            report.battery_percent = battery.remaining_percent
            await action.set_takeoff_altitude(ALTITUDE)
            deadline = time.monotonic() + settle_timeout
            report.arm_attempts = await _arm_and_take_off(action, deadline)
            await _until(telemetry.subscribe_landed_state(), lambda s: s == LandedState.IN_AIR, 30)
            top = await _until(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > ALTITUDE - 0.15, 30)
            report.climbed_to = top.relative_altitude_m

            start = await _first(telemetry.subscribe_position())
            await offboard.set_velocity_ned(VelocityNedYaw(NORTH_SPEED, 0.0, 0.0, 0.0))
            await offboard.start()
            await asyncio.sleep(OFFBOARD_S)
            end = await _first(telemetry.subscribe_position())
            north, _, _ = pymap3d.geodetic2ned(
                end.latitude_deg, end.longitude_deg, end.absolute_altitude_m,
                start.latitude_deg, start.longitude_deg, start.absolute_altitude_m,
            )
            report.north_moved = float(north)
            await offboard.stop()
            await asyncio.sleep(1.0)

            await action.land()
            await _until(telemetry.subscribe_armed(), lambda armed: not armed, 60)
            report.landed_and_disarmed = True
            await asyncio.sleep(0.5)  # let the last mode change arrive
        finally:
            watcher.cancel()
    return report


def _check(report: Report) -> None:
    """What every autopilot must have done; shared by the in-process and the namespaced runs."""
    assert report.autopilot_type == Autopilot.ARDUPILOT.name, report
    assert 0 < report.battery_percent <= 100, report
    assert report.climbed_to > ALTITUDE - 0.15, report
    # the lag of the velocity response and telemetry eat part of the distance
    assert 0.6 * NORTH_SPEED * OFFBOARD_S < report.north_moved < 1.3 * NORTH_SPEED * OFFBOARD_S, report
    assert report.landed_and_disarmed, report
    modes = report.modes
    assert FlightMode.OFFBOARD.name in modes and FlightMode.LAND.name in modes, report
    assert modes.index(FlightMode.OFFBOARD.name) < modes.index(FlightMode.LAND.name), report


async def _main(autopilot: str) -> Report:
    from gammawatch.sitl.swarm import MISSION_PARAMS, ArduPilotSwarm, find_arducopter
    from gammawatch.sitl.vehicles import Layout, ServerConfig, VehicleConfig, VehicleServer

    layout = Layout.along_edge(1)
    if autopilot == "ardupilot":
        with ArduPilotSwarm(layout, find_arducopter(), Path(tempfile.mkdtemp(prefix="gw-sitl-"))) as swarm:
            return await fly_mission(swarm.urls[0], settle_timeout=120.0)
    vehicle = VehicleConfig(ekf_settle_s=1.0, params=tuple(MISSION_PARAMS.items()))
    with VehicleServer(layout, vehicle, ServerConfig()) as server:  # SITL's own ports, as in a netns
        return await fly_mission(server.urls[0])


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--autopilot", choices=("builtin", "ardupilot"), required=True)
    report = asyncio.run(_main(parser.parse_args().autopilot))
    print(json.dumps(asdict(report)))
    _check(report)
    sys.exit(0)
