"""ArduCopter, as MAVSDK 4 sees it (SPEC §6, checked against ArduCopter 4.6 SITL).

* Offboard is GUIDED, which MAVSDK reports as ``FlightMode.OFFBOARD``; ``offboard.stop()``
  switches to BRAKE (reported as HOLD), so the companion never calls it while a pilot flies.
* Take-off is GUIDED + MAV_CMD_NAV_TAKEOFF (MAVSDK's ``action.takeoff``); both arming and the
  take-off are refused ("Need Position Estimate") for ~40 s after boot: retry.
* ``is_global_position_ok`` / ``is_home_position_ok`` may never turn true (MAVSDK-Python
  #668): never gate on them.
* GUIDED hovers by itself ``GUID_TIMEOUT`` seconds after the last setpoint, so a companion
  that dies leaves a hovering vehicle.
"""

from mavsdk.asyncio.plugins.telemetry import FlightMode

from .base import Quirks

ARDUPILOT = Quirks(
    name="ardupilot",
    commanded_modes=frozenset({FlightMode.OFFBOARD}),
    takeoff_retry_s=90.0,
    health_gates_arming=False,
)
