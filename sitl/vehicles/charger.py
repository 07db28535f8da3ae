"""A simulated pack for any autopilot: the pad charges it, and flight drains it at a configured rate.

ArduPilot's battery is integrated current only (docs/design.md §11): nothing in SITL ever charges
it, and in flight it drains as SITL's physics draw (about 0.2 %/s hovering), whatever the
mission's pack and drain rate. This loop watches one vehicle over a MAVLink link of its own and
sets the remaining charge with MAV_CMD_BATTERY_RESET, which ArduPilot (and the built-in
simulator) accept:

* **on the pad** (landed within the pad radius) it ramps the charge up at ``percent_per_s``;
* **in flight** (landed state in the air, taking off or landing) it lowers the charge at
  ``drain_percent_per_s``, so that the pack lasts as long as the mission's drain rate says.

ArduPilot's BATTERY_RESET sets the consumed mAh outright, and the autopilot goes on integrating
its own current on top. So the drain counts down from the charger's own previous setting, not
from the vehicle's report: the vehicle's own draw between two settings is absorbed, and the pack
drains at the configured rate exactly. A setting is sent only when it lies below the lowest the
vehicle can be at by now (its latest report, less its reported current since; the previous
setting, likewise), so the gauge never steps up in flight: where the vehicle's own draw is faster
than the configured rate, nothing is sent and it drains by its own physics.

Nothing is set without fresh telemetry: with the link lost (or the vehicle's reports stale) the
vehicle just drains by its own physics, and the drain starts again from its reported charge,
without catching up, when the link is back. A TCP link that breaks is opened again.
"""

from __future__ import annotations

import contextlib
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
RECONNECT_S = 1.0  # between attempts to open the link
# landed states in which the pack drains at the configured rate (ON_GROUND and UNDEFINED do not)
FLYING = frozenset({mavlink.MAV_LANDED_STATE_IN_AIR, mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_LANDING})


@dataclass(frozen=True, slots=True)
class ChargerConfig:
    percent_per_s: float = 1.0  # charged on the pad
    drain_percent_per_s: float = 0.0  # drained in flight; 0 leaves the drain to the vehicle's own physics
    # the pack (BATT_CAPACITY): turns the consumed mAh the vehicle reports into a charge finer
    # than its whole percent
    capacity_mah: float = 5000.0
    update_hz: float = 4.0  # how often the charge is set
    telemetry_hz: float = 4.0  # the rate asked for each stream
    stale_s: float = 1.0  # telemetry older than this sets nothing

    def __post_init__(self) -> None:
        for name in ("percent_per_s", "capacity_mah", "update_hz", "telemetry_hz", "stale_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ConfigError(f"charger.{name} must be positive, got {getattr(self, name)!r}")
        if not (math.isfinite(self.drain_percent_per_s) and self.drain_percent_per_s >= 0):
            raise ConfigError(f"charger.drain_percent_per_s must be >= 0, got {self.drain_percent_per_s!r}")
        if self.stale_s < 2.0 / self.telemetry_hz:
            raise ConfigError(
                f"charger.stale_s ({self.stale_s:g} s) must allow two reports at {self.telemetry_hz:g} Hz"
            )


@dataclass(frozen=True, slots=True)
class Reading:
    """One BATTERY_STATUS: the lowest charge (%) consistent with it, its whole percent, the drain
    (%/s) its current stands for, and when it arrived."""

    low: float
    percent: float
    draw: float
    at: float


class PadCharger:
    """Charge, and drain in flight, vehicle ``instance`` of ``layout`` through the MAVLink link at ``device``."""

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
        # what it did, for tests and logs
        self.resets_sent = 0  # every BATTERY_RESET
        self.drain_resets = 0  # of them, in flight
        self.drains_left = 0  # updates in flight where the vehicle's own draw was the faster
        self.refused = 0  # BATTERY_RESETs the vehicle refused
        self.reconnects = 0  # links it opened again (pymavlink reopens a TCP link at once if it can, uncounted)
        self._forget()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _forget(self) -> None:
        """Nothing known of the vehicle: at start, and when the link is opened again."""
        self._landed_state: int | None = None
        self._landed_at = -math.inf
        self._position: tuple[float, float] | None = None
        self._position_at = -math.inf
        self._battery: Reading | None = None
        self._heard = -math.inf  # clock time of the last telemetry message from the vehicle
        self._asked = -math.inf  # and of the last request for it
        self._initial_sent = -math.inf
        # (charge, time) of the last BATTERY_RESET, until a report shows it taken: acknowledged,
        # and a BATTERY_STATUS after the acknowledgement
        self._sent: tuple[float, float] | None = None
        self._unacknowledged = 0
        self._phase: str | None = None  # "charge" or "drain" while the charge is being set
        self._level: float | None = None  # the charge being set, kept to a fraction of a percent
        self._level_at = -math.inf

    # -- what the vehicle says ----------------------------------------------------------------

    def _fresh(self, at: float, now: float) -> bool:
        return now - at <= self.config.stale_s

    def on_pad(self) -> bool:
        if self._landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND or self._position is None:
            return False
        x, y = self._position
        return math.hypot(x - self.pad.x, y - self.pad.y) <= self.layout.pad_radius

    def flying(self) -> bool:
        return self._landed_state in FLYING

    def _reading(self, msg: mavlink.MAVLink_battery_status_message, now: float) -> Reading:
        capacity = self.config.capacity_mah
        percent = float(msg.battery_remaining)
        # the consumed mAh is whole: ArduPilot truncates it, the built-in simulator rounds it,
        # so the charge is at least what one mAh more would leave; a pack that is not the
        # configured one shows as a disagreement with the whole percent, and then only that counts
        low = percent - 1.0
        if msg.current_consumed >= 0:
            fine = 100.0 * (capacity - msg.current_consumed - 1) / capacity
            if abs(fine - percent) <= 1.5:
                low = fine
        draw = max(0.0, msg.current_battery / 100.0) * 1000.0 / 3600.0 / capacity * 100.0 if msg.current_battery >= 0 else 0.0
        return Reading(low=max(0.0, low), percent=percent, draw=draw, at=now)

    def _read(self, link: mavutil.mavfile) -> None:
        # read everything waiting: a link not drained shows stale positions (docs/design.md §11)
        while (msg := link.recv_match(blocking=False)) is not None:
            if msg.get_srcSystem() != self.target:
                continue
            kind = msg.get_type()
            now = self.clock.now()
            if kind in _TELEMETRY_NAMES:
                self._heard = now
            if kind == "EXTENDED_SYS_STATE":
                self._landed_state = msg.landed_state
                self._landed_at = now
            elif kind == "GLOBAL_POSITION_INT":
                x, y, _ = self.layout.local(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000)
                self._position = (x, y)
                self._position_at = now
            elif kind == "BATTERY_STATUS" and msg.id == 0 and msg.battery_remaining >= 0:
                self._battery = self._reading(msg, now)
                if self._unacknowledged == 0:  # sent after every reset was handled: it shows them
                    self._sent = None
            elif kind == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_BATTERY_RESET:
                self._unacknowledged = max(0, self._unacknowledged - 1)
                if msg.result != mavlink.MAV_RESULT_ACCEPTED:
                    self.refused += 1

    # -- the link -----------------------------------------------------------------------------

    def _request_telemetry(self, link: mavutil.mavfile) -> None:
        for msg_id in TELEMETRY:
            link.mav.command_long_send(
                self.target, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / self.config.telemetry_hz, 0, 0, 0, 0, 0
            )

    def connect(self) -> mavutil.mavfile:
        """The link to the vehicle, opened once (OSError if nothing listens)."""
        # autoreconnect: a TCP link closed by the vehicle raises on the next read (a refused
        # reconnection) instead of reading nothing forever
        return mavutil.mavlink_connection(
            self.device, source_system=CHARGER_SYSID, source_component=mavlink.MAV_COMP_ID_USER1, retries=0,
            autoreconnect=True,
        )

    def run(self) -> None:
        while not self._stop.is_set():
            # SITL opens SERIAL1 only once it has booted (and, by default, once SERIAL0 has a client)
            try:
                link = self.connect()
            except OSError:
                self._stop.wait(RECONNECT_S)
                continue
            try:
                limiter = RateLimiter(self.config.update_hz, self.clock)
                while not self._stop.is_set():
                    self.step(link)
                    limiter.sleep()
            except OSError:  # the link broke: nothing is set until it is back and the vehicle heard
                self.reconnects += 1
                self._forget()
                self._stop.wait(RECONNECT_S)
            finally:
                with contextlib.suppress(OSError, AttributeError):  # pymavlink drops a socket it could not reopen
                    link.close()

    def step(self, link: mavutil.mavfile) -> None:
        """One update: ask for telemetry if it is not flowing, read what arrived, set the charge."""
        # ArduCopter SITL accepts SERIAL1 while it still boots and drops what arrives then: ask
        # again until the telemetry flows, and whenever it stops
        now = self.clock.now()
        if now - self._heard > REQUEST_AGAIN_S and now - self._asked > REQUEST_AGAIN_S:
            self._request_telemetry(link)
            self._asked = now
        self._read(link)
        self._update(link, self.clock.now())

    # -- setting the charge -------------------------------------------------------------------

    def _reset(self, link: mavutil.mavfile, percent: float, now: float) -> None:
        link.mav.command_long_send(self.target, 1, mavlink.MAV_CMD_BATTERY_RESET, 0, 1, percent, 0, 0, 0, 0, 0)
        self.resets_sent += 1
        self._sent = (percent, now)
        self._unacknowledged += 1

    def _set_initial(self, link: mavutil.mavfile, now: float) -> bool:
        """Whether the initial charge is still being set (sent at most every REQUEST_AGAIN_S)."""
        if self.initial_percent is None:
            return False
        if self._battery is None:
            return True
        if abs(self._battery.percent - self.initial_percent) <= 1.0:  # reported in whole percents
            self.initial_percent = None
            return False
        if now - self._initial_sent > REQUEST_AGAIN_S:
            self._reset(link, self.initial_percent, now)
            self._initial_sent = now
        self._battery = None  # wait for a report after the reset
        return True

    def _ceiling(self, now: float) -> float:
        """The lowest charge the vehicle can hold by now, as far as the charger knows: its latest
        report less its own draw since, and the last setting likewise while no report shows it
        taken yet (one lost on the way counts until stale_s). A setting above it could step the
        gauge up."""
        battery = self._battery
        assert battery is not None
        ceiling = battery.low - battery.draw * (now - battery.at)
        if self._sent is not None and self._fresh(self._sent[1], now):
            level, at = self._sent
            ceiling = min(ceiling, level - battery.draw * (now - at))
        return ceiling

    def _update(self, link: mavutil.mavfile, now: float) -> None:
        battery = self._battery
        fresh = (
            battery is not None and self._fresh(battery.at, now) and self._fresh(self._landed_at, now)
        )
        if not fresh:  # link lost or reports stale: the vehicle drains by its own physics
            self._phase = None
            return
        if self._set_initial(link, now):
            self._phase = None
            return
        assert battery is not None
        if self.flying() and self.config.drain_percent_per_s > 0:
            phase = "drain"
        elif self.on_pad() and self._fresh(self._position_at, now):
            phase = "charge"
        else:
            phase = None
        if phase != self._phase or self._level is None:
            # a new phase starts from the vehicle's own report: no catching up after a gap
            self._phase, self._level, self._level_at = phase, battery.low, now
            if phase == "charge":
                # a fraction of a percent per step would be lost if each step started from the
                # reported whole percent, so the level is counted here from where charging began
                self._level = max(battery.low, battery.percent)
            return
        if phase is None:
            return
        dt, self._level_at = now - self._level_at, now
        if phase == "charge":
            if self._level >= 100:
                return
            self._level = min(100.0, self._level + self.config.percent_per_s * dt)
            self._reset(link, self._level, now)
            return
        self._level = max(0.0, self._level - self.config.drain_percent_per_s * dt)
        ceiling = self._ceiling(now)
        if self._level < ceiling:
            self._reset(link, self._level, now)
            self.drain_resets += 1
        else:  # its own draw is the faster: it drains by itself, and the count goes on from there
            self._level = max(0.0, ceiling)
            self.drains_left += 1

    def start(self) -> PadCharger:
        self._thread = threading.Thread(target=self.run, name=f"charger-{self.target}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
