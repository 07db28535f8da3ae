"""The built-in multi-vehicle simulator: ArduCopter-like vehicles that MAVSDK flies like real ones.

* ``server``: ``VehicleServer``, N vehicles on loopback TCP ports laid out like ArduPilot SITL
  instances, run in real time (a thread) or lock step (the caller advances a clock);
* ``vehicle``: one vehicle's state and flight rules (``VehicleConfig``);
* ``mavlink_handler``: what a vehicle does with each message; ``telemetry``: what it reports;
* ``streams``: message rates (nothing but HEARTBEAT until asked, as ArduPilot SITL);
* ``ardupilot``: ArduCopter's modes, rules and quirks, in one place;
* ``parameters``: the parameter table; ``battery``, ``dynamics``: the physics;
* ``layout``: field, geodetic origin (pymap3d), pads, mission altitude;
* ``link``: one vehicle's endpoint (TCP like SITL, or UDP); ``clock``: real-time and lock-step clocks;
* ``charger``: ``PadCharger``, charging on the pad over MAVLink (BATTERY_RESET) for ArduPilot SITL;
"""

from .battery import BatteryConfig
from .charger import ChargerConfig, PadCharger
from .clock import Clock, LockStepClock, RealTimeClock
from .dynamics import DynamicsConfig
from .layout import Layout, Pad
from .server import ServerConfig, VehicleServer
from .vehicle import VehicleConfig

__all__ = [
    "BatteryConfig",
    "ChargerConfig",
    "Clock",
    "DynamicsConfig",
    "Layout",
    "LockStepClock",
    "Pad",
    "PadCharger",
    "RealTimeClock",
    "ServerConfig",
    "VehicleConfig",
    "VehicleServer",
]
