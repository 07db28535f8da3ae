"""A simulated charging pad for any autopilot: raises the battery while the drone sits on its pad.

ArduPilot's battery is integrated current only (docs/design.md §11), so nothing in SITL ever charges it. This
loop watches one vehicle over its own MAVLink link and, while the vehicle is landed within the
pad radius, ramps the remaining percentage up with MAV_CMD_BATTERY_RESET, which ArduPilot (and
the built-in simulator) accept.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gammawatch.errors import ConfigError
from gammawatch.rate import RateLimiter

from .clock import Clock, RealTimeClock
from .layout import Layout

# the charger's own MAVLink identity: not a GCS, so it never counts for FS_GCS_ENABLE
CHARGER_SYSID = 250
TELEMETRY = (
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
)
_TELEMETRY_NAMES = frozenset({"GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE", "BATTERY_STATUS"})
REQUEST_AGAIN_S = 2.0  # without telemetry this long, the streams are asked for again


@dataclass(frozen=True, slots=True)
class ChargerConfig:
    percent_per_s: float = 1.0  # charge rate
    update_hz: float = 2.0  # how often the charge is topped up and telemetry read
    telemetry_hz: float = 4.0

    def __post_init__(self) -> None:
        for name in ("percent_per_s", "update_hz", "telemetry_hz"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ConfigError(f"charger.{name} must be positive, got {getattr(self, name)!r}")


class PadCharger:
    """Charge vehicle ``instance`` of ``layout`` through the MAVLink link at ``device``."""

    def __init__(
        self,
        device: str,
        instance: int,
        layout: Layout,
        config: ChargerConfig = ChargerConfig(),
        clock: Clock | None = None,
        initial_percent: float | None = None,
    ) -> None:
        if initial_percent is not None and not (math.isfinite(initial_percent) and 0 <= initial_percent <= 100):
            raise ConfigError(f"initial charge must be a percentage in 0..100, got {initial_percent!r}")
        self.device = device
        # set once, when the battery is first heard (ArduPilot boots full; the built-in
        # simulator's --initial-charge staggers a team, this does the same for SITL)
        self.initial_percent = initial_percent
        self.pad = layout.pads[instance]
        self.layout = layout
        self.config = config
        self.clock = clock or RealTimeClock()
        self.target = instance + 1  # SYSID_THISMAV
        self.resets_sent = 0
        self._landed = False
        self._position: tuple[float, float] | None = None
        self._reported: float | None = None  # BATTERY_STATUS, whole percent
        self._level: float | None = None  # the charge while on the pad, kept to a fraction
        self._heard = -math.inf  # clock time of the last telemetry message from the vehicle
        self._initial_sent = -math.inf
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def on_pad(self) -> bool:
        if not self._landed or self._position is None:
            return False
        x, y = self._position
        return math.hypot(x - self.pad.x, y - self.pad.y) <= self.layout.pad_radius

    def _read(self, link: mavutil.mavfile) -> None:
        # read everything waiting: a link not drained shows stale positions (docs/design.md §11)
        while (msg := link.recv_match(blocking=False)) is not None:
            if msg.get_srcSystem() != self.target:
                continue
            kind = msg.get_type()
            if kind in _TELEMETRY_NAMES:
                self._heard = self.clock.now()
            if kind == "EXTENDED_SYS_STATE":
                self._landed = msg.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
            elif kind == "GLOBAL_POSITION_INT":
                x, y, _ = self.layout.local(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000)
                self._position = (x, y)
            elif kind == "BATTERY_STATUS" and msg.battery_remaining >= 0:
                self._reported = float(msg.battery_remaining)

    def _request_telemetry(self, link: mavutil.mavfile) -> None:
        for msg_id in TELEMETRY:
            link.mav.command_long_send(
                self.target, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / self.config.telemetry_hz, 0, 0, 0, 0, 0
            )

    def _connect(self) -> mavutil.mavfile | None:
        # SITL opens SERIAL1 only once it has booted (and, by default, once SERIAL0 has a client)
        while not self._stop.is_set():
            try:
                return mavutil.mavlink_connection(
                    self.device, source_system=CHARGER_SYSID, source_component=mavlink.MAV_COMP_ID_USER1, retries=0
                )
            except OSError:
                self._stop.wait(1.0)
        return None

    def run(self) -> None:
        link = self._connect()
        if link is None:
            return
        try:
            limiter = RateLimiter(self.config.update_hz, self.clock)
            asked = -math.inf
            while not self._stop.is_set():
                # ArduCopter SITL accepts SERIAL1 while it still boots and drops what arrives
                # then: ask again until the telemetry flows, and whenever it stops
                now = self.clock.now()
                if now - self._heard > REQUEST_AGAIN_S and now - asked > REQUEST_AGAIN_S:
                    self._request_telemetry(link)
                    asked = now
                self._read(link)
                self._charge(link, limiter.period)
                limiter.sleep()
        finally:
            link.close()

    def _set_initial(self, link: mavutil.mavfile) -> bool:
        """Whether the initial charge is still being set (sent at most every REQUEST_AGAIN_S)."""
        if self.initial_percent is None:
            return False
        if self._reported is None:
            return True
        if abs(self._reported - self.initial_percent) <= 1.0:  # reported in whole percents
            self.initial_percent = None
            return False
        now = self.clock.now()
        if now - self._initial_sent > REQUEST_AGAIN_S:
            link.mav.command_long_send(self.target, 1, mavlink.MAV_CMD_BATTERY_RESET, 0, 1, self.initial_percent, 0, 0, 0, 0, 0)
            self._initial_sent = now
        self._reported = None  # wait for a report after the reset
        return True

    def _charge(self, link: mavutil.mavfile, dt: float) -> None:
        if self._set_initial(link):
            self._level = None
            return
        if not self.on_pad() or self._reported is None:
            self._level = None
            return
        # a fraction of a percent per step would be lost if each step started from the
        # reported whole percent, so the level is counted here from where charging began
        level = self._reported if self._level is None else self._level
        if level >= 100:
            return
        self._level = min(100.0, level + self.config.percent_per_s * dt)
        link.mav.command_long_send(self.target, 1, mavlink.MAV_CMD_BATTERY_RESET, 0, 1, self._level, 0, 0, 0, 0, 0)
        self.resets_sent += 1

    def start(self) -> PadCharger:
        self._thread = threading.Thread(target=self.run, name=f"charger-{self.target}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
