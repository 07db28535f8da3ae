"""One simulated ArduCopter: its state, the rules it flies by, and what it tells the GCS.

``Vehicle`` knows nothing about sockets: the server hands it decoded messages
(``mavlink_handler.handle``) and the current time (``update``), and collects what it has to send
from ``outbox``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gammawatch.errors import ConfigError

from . import ardupilot
from .ardupilot import Behaviour, CopterMode
from .battery import Battery, BatteryConfig
from .dynamics import Dynamics, DynamicsConfig, clip_norm
from .layout import Layout
from .parameters import Parameters
from .streams import Streams


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    dynamics: DynamicsConfig = DynamicsConfig()
    battery: BatteryConfig = BatteryConfig()
    ekf_settle_s: float = 2.0  # arming and GUIDED refused this long after start (SITL: ~40 s)
    position_noise_m: float = 0.0  # std of the reported position; 0 reports the truth
    params: tuple[tuple[str, float], ...] = ()  # overrides of ArduCopter's defaults
    # state of charge (%) of vehicle k at start, overriding battery.initial_mah; a team whose
    # packs start apart does not all go to charge at once
    initial_charge: tuple[float, ...] = ()
    # vehicle k's pack drains in flight this many times faster than battery.drain_mah_per_s
    # (a worn pack, or a deployment whose K_chg is wrong): the companion is not told
    drain_scale: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ekf_settle_s) and self.ekf_settle_s >= 0):
            raise ConfigError(f"ekf_settle_s must be >= 0, got {self.ekf_settle_s!r}")
        if not (math.isfinite(self.position_noise_m) and self.position_noise_m >= 0):
            raise ConfigError(f"position_noise_m must be >= 0, got {self.position_noise_m!r}")
        Parameters(dict(self.params))  # validates the overrides now, with a clear error
        if not all(math.isfinite(c) and 0 <= c <= 100 for c in self.initial_charge):
            raise ConfigError(f"initial charges must be percentages in 0..100, got {self.initial_charge}")
        if not all(math.isfinite(k) and k > 0 for k in self.drain_scale):
            raise ConfigError(f"drain scales must be positive, got {self.drain_scale}")


# 1/s: how hard a hovering vehicle pulls back to its hold point, and a climbing one slows
# towards its take-off altitude.
HOLD_GAIN = 1.5
# the airframe is flown in steps of at most this (the server's 100 Hz tick), however late the
# server's thread wakes on a loaded machine: in steps of 0.5 s the second-order response's
# Euler integration peaks at 0.95 m/s after a reversal between ±0.3 m/s, in 10 ms ticks at 0.40
MAX_FLIGHT_STEP_S = 0.01


class Phase(enum.IntEnum):
    """Where the vehicle is, as EXTENDED_SYS_STATE.landed_state reports it."""

    ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
    LANDING = mavlink.MAV_LANDED_STATE_LANDING


@dataclass(slots=True)
class Counters:
    """What went wrong on the link, for tests and the operator."""

    bad_packets: int = 0  # bytes that did not parse (garbage, CRC errors)
    wrong_target: int = 0  # well-formed, but addressed to another system
    unknown_params: int = 0
    rejected_params: int = 0  # known name, value out of range
    unsupported_commands: int = 0
    ignored_targets: int = 0  # setpoints outside GUIDED or in a frame we do not fly
    rejected_messages: int = 0  # values no vehicle can use (NaN modes, huge numbers)
    dropped_clients: int = 0  # clients that stopped reading and were cut off
    by_type: dict[str, int] = field(default_factory=dict)  # messages handled, by type


class Vehicle:
    def __init__(
        self,
        instance: int,
        layout: Layout,
        config: VehicleConfig,
        now: float,
        rng: np.random.Generator,
    ) -> None:
        self.instance = instance
        self.layout = layout
        self.config = config
        self.pad = layout.pads[instance]
        # the pack's capacity is BATT_CAPACITY's default; an override of the parameter wins
        own = {"SYSID_THISMAV": instance + 1, "BATT_CAPACITY": config.battery.capacity_mah}
        self.params = Parameters({**own, **dict(config.params)})
        # like ArduPilot, the system id is read once at boot
        self.sysid = int(self.params["SYSID_THISMAV"])
        self.rng = rng
        self.boot_time = now
        self.last_update = now
        self.ekf_ready_at = now + config.ekf_settle_s
        self.dynamics = Dynamics(config.dynamics, (self.pad.x, self.pad.y, 0.0), self.pad.yaw_deg, rng)
        scale = config.drain_scale[instance] if instance < len(config.drain_scale) else 1.0
        self.battery = Battery(replace(config.battery, drain_mah_per_s=scale * config.battery.drain_mah_per_s))
        if instance < len(config.initial_charge):
            self.battery.reset(config.initial_charge[instance])
        self.battery.set_capacity(self.params["BATT_CAPACITY"])
        self.streams = Streams(now)
        self.counters = Counters()
        self.outbox: list[mavlink.MAVLink_message] = []
        self.armed = False
        self.mode = CopterMode.STABILIZE
        self.phase = Phase.ON_GROUND
        self.takeoff_altitude = 0.0
        self.velocity_target = np.zeros(3)  # ENU m/s
        self.position_target: np.ndarray | None = None  # ENU m; position targets never time out
        self.yaw_target_deg: float | None = None
        self.target_time = -math.inf
        self.hold_point: np.ndarray | None = None
        self.on_ground_since = now
        self.last_gcs_heartbeat: float | None = None
        self.gcs_failsafe = False
        self.battery_failsafe_level = 0

    # -- what the GCS can ask for ----------------------------------------------------------

    @property
    def home(self) -> tuple[float, float, float]:
        return (self.pad.x, self.pad.y, 0.0)

    @property
    def airborne(self) -> bool:
        return self.phase != Phase.ON_GROUND

    def ekf_ready(self, now: float) -> bool:
        return now >= self.ekf_ready_at

    def status_text(self, text: str, severity: int = mavlink.MAV_SEVERITY_WARNING) -> None:
        self.outbox.append(mavlink.MAVLink_statustext_message(severity, text.encode()[:50]))

    def arm(self, now: float, force: bool) -> bool:
        if self.armed:
            return True
        if not force:
            if not self.ekf_ready(now):
                self.status_text(ardupilot.NEED_POSITION)
                return False
            if not ardupilot.MODE_RULES[self.mode].allows_arming:
                self.status_text("Arm: Mode not armable")
                return False
        self.armed = True
        self.on_ground_since = now
        return True

    def disarm(self, force: bool) -> bool:
        if self.airborne and not force:
            return False
        self.armed = False
        if self.airborne:  # a forced disarm in the air: it falls (the sim lands it at once)
            self.phase = Phase.ON_GROUND
            self.dynamics.stop_on_ground()
        return True

    def set_mode(self, mode: int, now: float) -> bool:
        try:
            wanted = CopterMode(mode)
        except ValueError:
            return False
        if ardupilot.MODE_RULES[wanted].requires_position and not self.ekf_ready(now):
            self.status_text(ardupilot.MODE_NEEDS_POSITION.format(mode=wanted.name))
            return False
        self.mode = wanted
        self.hold_point = None
        self.position_target = None  # a new mode (even GUIDED again) forgets the old target
        behaviour = ardupilot.MODE_RULES[wanted].behaviour
        if behaviour is Behaviour.LAND and self.airborne:
            self.phase = Phase.LANDING
        elif self.phase == Phase.LANDING:  # leaving LAND (or RTL's descent) stops the descent
            self.phase = Phase.IN_AIR
        return True

    def takeoff(self, altitude: float) -> bool:
        """MAV_CMD_NAV_TAKEOFF: only in GUIDED, armed, on the ground, to a positive altitude."""
        if self.mode != CopterMode.GUIDED or not self.armed or self.airborne:
            return False
        if not (math.isfinite(altitude) and altitude > 0):
            return False
        self.takeoff_altitude = altitude
        self.phase = Phase.TAKEOFF
        return True

    def set_velocity_target(self, enu: np.ndarray, yaw_deg: float | None, now: float) -> bool:
        """A GUIDED velocity setpoint; ignored outside GUIDED and on the ground, as ArduCopter does."""
        if not self._accepts_target(enu):
            return False
        self.velocity_target = np.asarray(enu, dtype=float)
        self.position_target = None
        self._target_taken(yaw_deg, now)
        return True

    def set_position_target(self, enu: np.ndarray, yaw_deg: float | None, now: float) -> bool:
        """A GUIDED position setpoint (field ENU): flown at up to WPNAV_SPEED, held on arrival."""
        if not self._accepts_target(enu):
            return False
        self.position_target = np.asarray(enu, dtype=float)
        self._target_taken(yaw_deg, now)
        return True

    def _accepts_target(self, enu: np.ndarray) -> bool:
        guided_in_air = self.mode == CopterMode.GUIDED and self.armed and self.phase != Phase.ON_GROUND
        return guided_in_air and bool(np.all(np.isfinite(enu)))

    def _target_taken(self, yaw_deg: float | None, now: float) -> None:
        self.yaw_target_deg = yaw_deg
        self.target_time = now
        self.hold_point = None
        if self.phase == Phase.TAKEOFF:  # a setpoint during take-off takes over, as in ArduCopter
            self.phase = Phase.IN_AIR

    def battery_reset(self, percent: float) -> bool:
        if not (math.isfinite(percent) and 0 <= percent <= 100):
            return False
        self.battery.reset(percent)
        self.battery_failsafe_level = 0
        return True

    def gcs_heartbeat(self, sysid: int, now: float) -> None:
        if sysid == int(self.params["SYSID_MYGCS"]):
            self.last_gcs_heartbeat = now
            self.gcs_failsafe = False

    def param_changed(self, name: str) -> None:
        if name == "BATT_CAPACITY":
            self.battery.set_capacity(self.params["BATT_CAPACITY"])

    # -- time passing ------------------------------------------------------------------------

    def update(self, now: float) -> None:
        dt = now - self.last_update
        if dt > 0:
            self._failsafes(now)
            n = max(1, math.ceil(dt / MAX_FLIGHT_STEP_S - 1e-9))
            for k in range(1, n + 1):
                self._fly(self.last_update + dt * k / n, dt / n)
            self.battery.step(dt, self.airborne, self.armed, self._on_own_pad())
            self._auto_disarm(now)
            self.last_update = now

    def _command(self, now: float) -> tuple[np.ndarray, float | None]:
        """The velocity (ENU) and heading the autopilot asks the airframe for right now."""
        if self.phase == Phase.ON_GROUND:
            return np.zeros(3), None
        if self.phase == Phase.TAKEOFF:
            return np.array([0.0, 0.0, self._climb_to(self.takeoff_altitude)]), None
        if self.phase == Phase.LANDING:
            descent = self._hold()  # keeps the spot it lands on
            descent[2] = -self.params["LAND_SPEED"] / 100.0
            return descent, None
        behaviour = ardupilot.MODE_RULES[self.mode].behaviour
        if behaviour is Behaviour.VELOCITY:
            if self.position_target is not None:
                towards = HOLD_GAIN * (self.position_target - self.dynamics.position)
                return clip_norm(towards, self.params["WPNAV_SPEED"] / 100.0), self.yaw_target_deg
            if now - self.target_time <= self.params["GUID_TIMEOUT"]:
                return self.velocity_target, self.yaw_target_deg
            return self._hold(), None
        if behaviour is Behaviour.RETURN:
            # like ArduCopter: climb to RTL_ALT first (if set and higher), then fly home level
            rtl_altitude = self.params["RTL_ALT"] / 100.0
            if self.dynamics.position[2] < rtl_altitude - 0.05:
                climb = self._hold()
                climb[2] = self._climb_to(rtl_altitude)
                return climb, None
            self.hold_point = None  # on the way home: the next hold is wherever it then is
            offset = np.asarray(self.home[:2]) - self.dynamics.position[:2]
            distance = float(np.linalg.norm(offset))
            if distance < 0.05:
                self.phase = Phase.LANDING
                return self._hold(), None
            speed = min(self.params["WPNAV_SPEED"] / 100.0, distance)  # slow down on arrival
            return np.array([*(offset / distance * speed), 0.0]), None
        return self._hold(), None

    def _climb_to(self, altitude: float) -> float:
        """Climb rate towards ``altitude``: PILOT_SPEED_UP, slowing on arrival (no overshoot)."""
        up = self.params["PILOT_SPEED_UP"] / 100.0
        return min(up, HOLD_GAIN * (altitude - self.dynamics.position[2]) + 0.1)

    def _hold(self) -> np.ndarray:
        if self.hold_point is None:
            # hold where the vehicle comes to rest, so that a hover after braking does not pull back
            lag = self.config.dynamics.time_constant_s
            self.hold_point = self.dynamics.position + self.dynamics.velocity * lag
        return HOLD_GAIN * (self.hold_point - self.dynamics.position)

    def _fly(self, now: float, dt: float) -> None:
        if self.phase == Phase.ON_GROUND:
            self.dynamics.stop_on_ground()
            return
        command, yaw = self._command(now)
        self.dynamics.step(dt, command, yaw)
        z = self.dynamics.position[2]
        if self.phase == Phase.TAKEOFF and z >= self.takeoff_altitude - 0.02:
            self.phase = Phase.IN_AIR
            self.target_time = -math.inf  # arrive and hover, whatever target came before
            self.position_target = None
            self.hold_point = np.array([*self.dynamics.position[:2], self.takeoff_altitude])
        elif z <= 0.0 and command[2] <= 0.0 and self.phase != Phase.TAKEOFF:
            self._touch_down(now)

    def _touch_down(self, now: float) -> None:
        self.phase = Phase.ON_GROUND
        self.dynamics.stop_on_ground()
        self.on_ground_since = now
        if ardupilot.MODE_RULES[self.mode].behaviour in (Behaviour.LAND, Behaviour.RETURN):
            self.armed = False  # ArduCopter disarms as soon as LAND (or RTL) touches down

    def _auto_disarm(self, now: float) -> None:
        delay = self.params["DISARM_DELAY"]
        if self.armed and not self.airborne and delay > 0 and now - self.on_ground_since >= delay:
            self.armed = False

    def _on_own_pad(self) -> bool:
        x, y, z = self.dynamics.position
        return z <= 0.0 and math.hypot(x - self.pad.x, y - self.pad.y) <= self.layout.pad_radius

    def _failsafes(self, now: float) -> None:
        if not (self.armed and self.airborne):
            return
        gcs_action = int(self.params["FS_GCS_ENABLE"])
        if (
            gcs_action in ardupilot.GCS_FAILSAFE_MODE
            and not self.gcs_failsafe
            and self.last_gcs_heartbeat is not None
            and now - self.last_gcs_heartbeat > self.params["FS_GCS_TIMEOUT"]
        ):
            self.gcs_failsafe = True
            self.status_text("GCS Failsafe", mavlink.MAV_SEVERITY_CRITICAL)
            self.set_mode(ardupilot.GCS_FAILSAFE_MODE[gcs_action], now)
        remaining = self.battery.remaining_mah
        for level, (limit, action) in enumerate(
            (("BATT_LOW_MAH", "BATT_FS_LOW_ACT"), ("BATT_CRT_MAH", "BATT_FS_CRT_ACT")), start=1
        ):
            mah, act = self.params[limit], int(self.params[action])
            if self.battery_failsafe_level < level and mah > 0 and remaining <= mah:
                self.battery_failsafe_level = level
                self.status_text(f"Battery 1 is {'low' if level == 1 else 'critical'}", mavlink.MAV_SEVERITY_CRITICAL)
                if act in ardupilot.BATTERY_FAILSAFE_MODE:
                    self.set_mode(ardupilot.BATTERY_FAILSAFE_MODE[act], now)

    def pose(self) -> tuple[float, float, float, float]:
        """(x, y, altitude, heading in degrees): what a camera on this drone needs."""
        x, y, z = self.dynamics.position
        return float(x), float(y), float(z), float(self.dynamics.yaw_deg)
