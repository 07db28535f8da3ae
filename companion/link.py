"""The companion's MAVLink link to its autopilot, through MAVSDK 4 (native binding, asyncio).

``Link`` keeps a ``VehicleState`` fresh from MAVSDK's telemetry streams (the one-shot
getters return NaN until data arrives), converts positions to the field's local ENU frame
with pymap3d, and offers the few commands Algorithm 1 needs. Autopilot differences come
from ``autopilots``.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from mavsdk.logging import LogLevel, log_subscribe
from pymavlink.dialects.v20 import common as mavlink

from gammawatch.config import Origin

from .autopilots import LastLine, Quirks, for_autopilot
from .telemetry import Intake, TelemetryLimits

_log = logging.getLogger(__name__)


_MAVSDK_LEVELS = {
    LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO,
    LogLevel.WARN: logging.WARNING, LogLevel.ERROR: logging.ERROR,
}
_mavsdk_log = logging.getLogger("mavsdk")


def _to_logging(level: LogLevel, message: str, file: str | None, line: int) -> bool:
    _mavsdk_log.log(_MAVSDK_LEVELS.get(level, logging.INFO), "%s", message)
    return True  # handled: MAVSDK prints nothing to stdout itself


def route_mavsdk_logging() -> None:
    """Send MAVSDK's native log through Python's ``logging`` (logger ``mavsdk``), not stdout."""
    log_subscribe(_to_logging)


class RefusedError(RuntimeError):
    """The autopilot answered a command with anything but MAV_RESULT_ACCEPTED."""


# Telemetry rates asked of the autopilot (Hz); ArduPilot streams nothing until asked.
POSITION_HZ, VELOCITY_HZ, BATTERY_HZ, LANDED_HZ = 20.0, 20.0, 2.0, 5.0


@dataclass(slots=True)
class VehicleState:
    """The latest telemetry; ``heard`` is the monotonic time of the last position, ``battery_heard``
    of the last battery reading (a gauge can stall while positions flow)."""

    p: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))  # field frame (m)
    alt: float = math.nan  # above home (m)
    vel: np.ndarray = field(default_factory=lambda: np.zeros(2))  # ENU (m/s)
    battery_percent: float = math.nan
    battery_heard: float = -math.inf
    landed: LandedState = LandedState.UNKNOWN
    armed: bool = False
    mode: FlightMode = FlightMode.UNKNOWN
    heard: float = -math.inf
    heading: float = math.nan  # deg from north, clockwise (GLOBAL_POSITION_INT's hdg): the camera turns with it

    @property
    def landed_known(self) -> bool:
        return self.landed != LandedState.UNKNOWN

    @property
    def on_ground(self) -> bool:
        return self.landed == LandedState.ON_GROUND

    @property
    def in_air(self) -> bool:
        return self.landed in (LandedState.IN_AIR, LandedState.TAKING_OFF, LandedState.LANDING)


class Link:
    """One autopilot over one MAVSDK connection. Use ``async with Link.open(...)``."""

    def __init__(
        self, mavsdk: Mavsdk, system, quirks: Quirks, origin: Origin, clock: Callable[[], float], limits: TelemetryLimits,
    ) -> None:
        self._mavsdk, self._system, self.quirks, self._clock = mavsdk, system, quirks, clock
        self.telemetry, self.action, self.offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        self.direct = MavlinkDirectAsync(system)
        self.state = VehicleState()
        self.intake = Intake(self.state, origin, clock, limits)  # what the autopilot says, checked
        self.pose = asyncio.Event()  # set at each position taken in: the control step may run
        self._tasks: list[asyncio.Task] = []
        self._int_params: set[str] = set()  # read as integers: set as integers

    @classmethod
    @contextlib.asynccontextmanager
    async def open(
        cls, url: str, origin: Origin, *, timeout: float = 30.0, clock: Callable[[], float] = time.monotonic,
        limits: TelemetryLimits = TelemetryLimits(),
    ) -> AsyncIterator[Link]:
        """Connect to the first autopilot on ``url`` (udpin://, udpout://, tcpout://, serial://)."""
        route_mavsdk_logging()
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(url)
            system = await mavsdk.first_autopilot(timeout_s=timeout)
            if system is None:
                raise ConnectionError(f"no autopilot answered on {url} within {timeout:g} s")
            quirks = for_autopilot(await system.autopilot_type())
            link = cls(mavsdk, system, quirks, origin, clock, limits)
            _log.info("connected to %s on %s", quirks.name, url)
            await link.request_telemetry()
            link._start_streams()
            try:
                yield link
            finally:
                for task in link._tasks:
                    task.cancel()
                await asyncio.gather(*link._tasks, return_exceptions=True)

    async def request_telemetry(self) -> None:
        """Ask for the streams the companion reads (again after a reconnection)."""
        t = self.telemetry
        for call, hz in (
            (t.set_rate_position, POSITION_HZ), (t.set_rate_velocity_ned, VELOCITY_HZ),
            (t.set_rate_battery, BATTERY_HZ), (t.set_rate_landed_state, LANDED_HZ),
        ):
            try:
                await call(hz)
            except Exception as exc:  # an autopilot that refuses a rate still flies
                _log.warning("telemetry rate refused: %s", exc)

    # --- telemetry

    def _start_streams(self) -> None:
        t, intake = self.telemetry, self.intake
        streams = (
            (t.subscribe_position, self._position), (t.subscribe_velocity_ned, intake.velocity),
            (t.subscribe_battery, intake.battery), (t.subscribe_landed_state, intake.landed),
            (t.subscribe_armed, intake.armed), (t.subscribe_flight_mode, intake.mode),
            (t.subscribe_heading, intake.heading),
        )
        self._tasks = [asyncio.create_task(self._follow(sub, on)) for sub, on in streams]
        self._tasks.append(asyncio.create_task(self._watch_connection()))

    def _position(self, pos: Any) -> None:
        heard = self.state.heard
        self.intake.position(pos)
        if self.state.heard != heard:  # taken in, not refused
            self.pose.set()

    async def _follow(self, subscribe, on) -> None:
        while True:
            try:
                async for item in subscribe():
                    on(item)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # a stream that broke is resubscribed, never fatal
                _log.warning("telemetry stream %s failed: %s", subscribe.__name__, exc)
                await asyncio.sleep(0.5)

    async def _watch_connection(self) -> None:
        was = True
        async for connected in self._system.is_connected_state():
            if connected and not was:
                _log.warning("MAVLink link back: asking for telemetry again")
                await self.request_telemetry()
            elif was and not connected:
                _log.error("MAVLink link lost")
            was = connected

    def fresh(self, timeout: float) -> bool:
        return self._clock() - self.state.heard <= timeout

    def battery_percent(self, timeout: float) -> float:
        """The remaining charge, NaN if the gauge has said nothing for ``timeout`` s."""
        fresh = self._clock() - self.state.battery_heard <= timeout
        return self.state.battery_percent if fresh else math.nan

    # --- commands

    async def take_off(self, altitude: float) -> None:
        """Arm and take off to ``altitude``, retrying while the autopilot is not ready."""
        await self.action.set_takeoff_altitude(altitude + self.quirks.takeoff_extra_m)
        deadline = self._clock() + self.quirks.takeoff_retry_s
        if self.quirks.health_gates_arming:
            async for health in self.telemetry.subscribe_health():
                if health.is_global_position_ok and health.is_home_position_ok:
                    break
                if self._clock() > deadline:
                    raise TimeoutError("the autopilot never reported a global position and home")
        # offboard before arming: PX4 refuses to arm in the mode a landing leaves (AUTO.LAND, or
        # OFFBOARD once the setpoints stopped), "Resolve system health failures first"
        steps = [self._climb_in_offboard, self.action.arm] if self.quirks.offboard_takeoff else [self.action.arm, self.action.takeoff]
        if self.quirks.arm_in_custom_mode is not None:
            steps.insert(0, self._set_arming_mode)
        # the sequence starts over when any step is refused: ArduPilot arms before it has a
        # position, refuses the take-off until it has one, and meanwhile disarms itself
        while True:
            try:
                for step in steps:
                    await step()
                return
            except (ActionError, OffboardError, RefusedError) as exc:
                if self._clock() > deadline:
                    raise
                _log.info("take-off refused at %s (%s), starting over", step.__name__, exc)
                await asyncio.sleep(1.0)

    async def _climb_in_offboard(self) -> None:
        """Start offboard on the ground with a gentle climb; the companion's setpoints take over."""
        await self.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -0.3, 0.0))
        await self.offboard.start()

    async def _set_arming_mode(self) -> None:
        """MAV_CMD_DO_SET_MODE to the autopilot's armable custom mode (MAVSDK has no call for it)."""
        mode = self.quirks.arm_in_custom_mode
        assert mode is not None  # a step of take_off only for an autopilot that has one
        fields = {
            "target_system": await self._system.get_system_id(), "target_component": 1,
            "command": mavlink.MAV_CMD_DO_SET_MODE, "confirmation": 0,
            "param1": float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            "param2": float(mode),
            "param3": 0.0, "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0,
        }
        ack = await self.direct.send_command(MavlinkMessage(message_name="COMMAND_LONG", fields_json=json.dumps(fields)))
        result = json.loads(ack.fields_json or "{}").get("result")
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise RefusedError(f"mode change refused (MAV_RESULT {result})")
        # MAVSDK's arm() first switches an ArduPilot it believes in LAND to HOLD (BRAKE, which
        # refuses to arm): wait until MAVSDK has heard the new mode in a heartbeat
        deadline = self._clock() + 3.0
        while not self.commanded():
            if self._clock() > deadline:
                raise RefusedError("the vehicle never reported the mode it accepted")
            await asyncio.sleep(0.05)

    async def limit_speed(self, u_max: float, why: str = "the QP's u_max") -> None:
        """Set the autopilot's own horizontal speed limit to ``u_max``, where it has one; say so.

        A refusal is logged, not raised: the QP's speed limit still holds, and the vehicle flies.
        """
        if self.quirks.speed_limit is None:
            _log.info("%s: no autopilot parameter limits offboard velocity; the QP's %g m/s is the limit", self.quirks.name, u_max)
            return
        name, scale = self.quirks.speed_limit
        param = ParamAsync(self._system)
        try:
            before = await param.get_param_float(name)
            await param.set_param_float(name, u_max * scale)
        except ParamError as exc:
            _log.warning("%s: %s not set to %g: %s; the QP's limit still holds", self.quirks.name, name, u_max * scale, exc)
            return
        _log.info("%s: %s set to %g (was %g), %s", self.quirks.name, name, u_max * scale, before, why)

    async def hold_last_line(self, line: LastLine, apply: bool) -> dict[str, str]:
        """Read the autopilot's geofence, failsafes and setpoint timeout (docs/design.md §11);
        where they differ from ``line``, set them (``apply``) or log the mismatch.

        Returns what happened to each parameter (``set``, ``kept``, ``differs``, ``failed``), for
        the log and the tests. A parameter it cannot read or set is logged, never raised: the
        companion's own rows still hold, and the vehicle flies.
        """
        param = ParamAsync(self._system)
        if self.quirks.capacity_param is not None:
            with contextlib.suppress(ParamError):
                line = dataclasses.replace(line, capacity_mah=await self._get_param(param, self.quirks.capacity_param))
        done: dict[str, str] = {}
        for name, wanted in self.quirks.last_line(line).items():
            try:
                value = await self._get_param(param, name)
                if math.isclose(value, wanted, rel_tol=1e-4, abs_tol=1e-6):
                    done[name] = "kept"
                elif apply:
                    await (param.set_param_int(name, round(wanted)) if name in self._int_params else param.set_param_float(name, wanted))
                    _log.info("%s: %s set to %g (was %g)", self.quirks.name, name, wanted, value)
                    done[name] = "set"
                else:
                    _log.warning("%s: %s is %g, the mission's last line wants %g (not set: companion.autopilot_failsafes off)",
                                 self.quirks.name, name, value, wanted)
                    done[name] = "differs"
            except ParamError as exc:
                _log.warning("%s: %s not read or set: %s", self.quirks.name, name, exc)
                done[name] = "failed"
        return done

    async def _get_param(self, param: ParamAsync, name: str) -> float:
        """A parameter's value whatever its type (MAVSDK asks for int and float apart)."""
        try:
            return float(await param.get_param_float(name))
        except ParamError:
            value = float(await param.get_param_int(name))
            self._int_params.add(name)
            return value

    async def start_offboard(self, yaw_deg: float = 0.0) -> None:
        """Hover setpoint first: offboard.start() refuses to run without one."""
        await self.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, yaw_deg))
        await self.offboard.start()

    async def fly(self, u: np.ndarray, climb: float, yaw_deg: float = 0.0) -> None:
        """Velocity setpoint: ``u`` east/north in the field frame, ``climb`` up (m/s)."""
        try:
            await self.offboard.set_velocity_ned(VelocityNedYaw(float(u[1]), float(u[0]), -float(climb), yaw_deg))
        except OffboardError as exc:
            _log.warning("setpoint refused: %s", exc)

    async def land(self) -> None:
        await self.action.land()

    def commanded(self) -> bool:
        """Whether the vehicle is in the mode that follows our setpoints."""
        return self.state.mode in self.quirks.commanded_modes

    def landing(self) -> bool:
        """Whether the vehicle is in the landing mode ``land`` puts it in (ArduPilot's LAND, PX4's AUTO.LAND)."""
        return self.state.mode is FlightMode.LAND
