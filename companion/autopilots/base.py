"""What the companion needs to know about an autopilot, as data."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from mavsdk.asyncio.plugins.telemetry import FlightMode


@dataclass(frozen=True, slots=True)
class LastLine:
    """What the autopilot's own protections must hold for this drone (docs/design.md §11):
    they act when the companion cannot (dead, cut off, or wrong)."""

    radius_m: float  # the circle around home (the pad) that contains Q, plus a margin
    ceiling_m: float  # above home
    setpoint_timeout_s: float  # velocity setpoints this old: the vehicle stops following them
    battery_low: float  # share of a full pack: below the mission's E_min, so the companion lands first
    battery_critical: float
    capacity_mah: float | None = None  # the pack, as the autopilot reads it (where thresholds are in mAh)
    altitude_m: float | None = None  # the mission's, above home: where the autopilot's own return flies


@dataclass(frozen=True, slots=True)
class Quirks:
    name: str
    # the modes MAVSDK reports while the vehicle follows our velocity setpoints
    commanded_modes: frozenset[FlightMode]
    # arming and take-off are refused until the autopilot's estimator has a position;
    # retry for this long rather than gating on health flags the autopilot may never set
    takeoff_retry_s: float
    # whether the health flags (global position, home) are trustworthy gates for arming
    health_gates_arming: bool
    # the custom mode to switch to before arming, where the mode a landing leaves behind
    # does not allow arming (ArduCopter's LAND); None: the take-off command needs none
    arm_in_custom_mode: int | None
    # the autopilot's own horizontal speed limit for the velocity setpoints it follows, set at
    # start to the QP's u_max: (parameter, its units per m/s); None where no such parameter
    # limits offboard velocity
    speed_limit: tuple[str, float] | None = None
    # m asked above the mission altitude for the autopilot's own take-off: where it hovers short
    # of its target (PX4 SITL levelled off 0.11–0.15 m below), the take-off still ends above the
    # altitude that counts as there, and the companion's climb control takes over from it
    takeoff_extra_m: float = 0.0
    # take off in the commanded mode, the companion climbing the vehicle over its pad with the
    # QP (fence and avoidance rows included), instead of the autopilot's own take-off, during
    # which no row applies: PX4 SITL's AUTO.TAKEOFF drifted up to 1.9 m sideways, out of Q
    offboard_takeoff: bool = False
    # whether the take-off climbs in one of ``commanded_modes`` (then leaving it is a take-over)
    takeoff_commanded: bool = False
    # land in the commanded mode down to ``companion.touchdown_altitude``, the companion
    # descending the vehicle over its pad with the QP, before the autopilot's landing touches
    # down; the deployment's ``companion.commanded_landing`` overrides it
    commanded_landing: bool = False
    # the autopilot's parameters for ``LastLine``: its geofence, failsafes and setpoint timeout
    last_line: Callable[[LastLine], dict[str, float]] = lambda line: {}
    # the parameter the pack's capacity (mAh) is read from, where ``last_line`` needs it
    capacity_param: str | None = None
