"""The autopilot's telemetry, checked before the companion believes it.

MAVSDK hands on what the autopilot sent: NaN where a field is unknown, and whatever a broken or
hostile autopilot (or a sender on a shared MAVLink link) puts in. A sample is believed only if
every number in it is finite and one a vehicle of this mission can have; otherwise it is
refused and counted per reason, and the companion keeps the last believed value, which then
ages: ``companion.link_timeout`` brakes on a silent position, ``battery_timeout`` takes a
silent gauge for empty. So no refused sample reaches the QP or a setpoint.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
import pymap3d
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

from gammawatch.config import Origin

# A reported position farther than this from the field's origin is not a position of ours.
PLAUSIBLE_RANGE_M = 20_000.0


class Refusal(StrEnum):
    """Why a telemetry sample was not believed (counted as ``telemetry_<value>``)."""

    NON_FINITE = "non_finite"  # NaN or infinity in a number the companion uses
    FAR = "far"  # a position beyond PLAUSIBLE_RANGE_M of the field's origin
    ALTITUDE = "altitude"  # an altitude above home no vehicle of the mission reaches
    SPEED = "speed"  # faster than any vehicle of the deployment flies
    BATTERY = "battery"  # a charge outside [0, max_percent]
    ENUM = "enum"  # a landed state, flight mode or armed flag that is not one


@dataclass(frozen=True, slots=True)
class TelemetryLimits:
    """What a vehicle of the deployment can report: the bounds the ground station's ``Limits`` puts
    on the states the companion publishes (``Deployment.limits``), so that what it believes it
    could also publish."""

    max_speed: float = 2.0  # m/s horizontally (ground.max_speed)
    max_climb: float = 10.0  # m/s vertically: well beyond a multicopter's climb or descent
    max_alt: float = 120.0  # m above home
    max_percent: float = 110.0  # a gauge's overshoot above 100 %


def _finite(*values: Any) -> bool:
    try:
        return all(math.isfinite(v) for v in values)
    except TypeError:  # None, or not a number at all
        return False


def no_fix(lat: float, lon: float) -> bool:
    """The 0°, 0° an autopilot reports before its first fix (ArduPilot SITL until it has GPS):
    not believed, and not counted either: an honest vehicle sends it."""
    return lat == 0.0 and lon == 0.0


class Intake:
    """MAVSDK's telemetry callbacks, writing into ``state`` (a ``link.VehicleState``) only what passes."""

    def __init__(self, state: Any, origin: Origin, clock: Callable[[], float], limits: TelemetryLimits = TelemetryLimits()) -> None:
        self.state, self.origin, self.clock, self.limits = state, origin, clock, limits
        self.refused: Counter[Refusal] = Counter()

    def _refuse(self, reason: Refusal) -> None:
        self.refused[reason] += 1

    def per_reason(self) -> dict[str, int]:
        """The refusals so far, named for the companion's drops (``telemetry_non_finite``, …)."""
        return {f"telemetry_{reason.value}": n for reason, n in self.refused.items() if n}

    def position(self, pos: Any) -> None:
        lat, lon, amsl, rel = pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m, pos.relative_altitude_m
        if not _finite(lat, lon, amsl, rel):
            return self._refuse(Refusal.NON_FINITE)
        if no_fix(lat, lon):
            return None
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return self._refuse(Refusal.FAR)
        if abs(rel) > self.limits.max_alt:
            return self._refuse(Refusal.ALTITUDE)
        e, n, _ = pymap3d.geodetic2enu(lat, lon, amsl, self.origin.lat, self.origin.lon, self.origin.alt)
        if not _finite(e, n):
            return self._refuse(Refusal.NON_FINITE)
        if math.hypot(e, n) > PLAUSIBLE_RANGE_M:
            return self._refuse(Refusal.FAR)
        s = self.state
        s.p = np.array([e, n], dtype=float)
        s.alt = float(rel)
        s.heard = self.clock()
        return None

    def heading(self, h: Any) -> None:
        # unknown (NaN): refused, and the camera's frames go unplaced (a pose needs a heading)
        deg = h.heading_deg
        if not _finite(deg):
            return self._refuse(Refusal.NON_FINITE)
        self.state.heading = float(deg) % 360.0
        return None

    def velocity(self, v: Any) -> None:
        north, east, down = v.north_m_s, v.east_m_s, v.down_m_s
        if not _finite(north, east, down):
            return self._refuse(Refusal.NON_FINITE)
        if math.hypot(north, east) > self.limits.max_speed or abs(down) > self.limits.max_climb:
            return self._refuse(Refusal.SPEED)
        self.state.vel = np.array([east, north], dtype=float)
        return None

    def battery(self, b: Any) -> None:
        # an autopilot without a gauge sends NaN: refused, and the gauge goes silent (taken for empty)
        percent = b.remaining_percent
        if not _finite(percent):
            return self._refuse(Refusal.NON_FINITE)
        if not 0.0 <= percent <= self.limits.max_percent:
            return self._refuse(Refusal.BATTERY)
        self.state.battery_percent = float(percent)
        self.state.battery_heard = self.clock()
        return None

    def landed(self, x: Any) -> None:
        if not isinstance(x, LandedState):
            return self._refuse(Refusal.ENUM)
        self.state.landed = x
        return None

    def armed(self, x: Any) -> None:
        if not (isinstance(x, (bool, int, np.bool_)) and x in (0, 1)):  # the native binding's flag
            return self._refuse(Refusal.ENUM)
        self.state.armed = bool(x)
        return None

    def mode(self, x: Any) -> None:
        if not isinstance(x, FlightMode):
            return self._refuse(Refusal.ENUM)
        self.state.mode = x
        return None
