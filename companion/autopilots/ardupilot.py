"""ArduCopter, as MAVSDK 4 sees it (docs/design.md §11, checked against ArduCopter 4.6 SITL).

* Offboard is GUIDED, which MAVSDK reports as ``FlightMode.OFFBOARD``; ``offboard.stop()``
  switches to BRAKE (reported as HOLD), so the companion never calls it while a pilot flies.
* Take-off is GUIDED + MAV_CMD_NAV_TAKEOFF (MAVSDK's ``action.takeoff``). After boot SITL
  4.6.3 refuses arming for ~20 s and GUIDED and the take-off ("requires position") for ~40 s,
  and disarms itself 10 s after arming on the ground: the whole sequence is retried.
* Before its first GPS fix it reports latitude and longitude 0, 0: such positions are ignored.
* LAND (where every landing ends), RTL and BRAKE do not allow arming: the companion switches
  to GUIDED (custom mode 4) before it arms again after a charge, and waits for the heartbeat
  that shows it, since MAVSDK's ``arm()`` on a vehicle it believes in LAND first asks for
  HOLD, i.e. BRAKE, and then the arming is refused.
* ``is_global_position_ok`` / ``is_home_position_ok`` may never turn true (MAVSDK-Python
  #668): never gate on them.
* GUIDED hovers by itself ``GUID_TIMEOUT`` seconds after the last setpoint, so a companion
  that dies leaves a hovering vehicle.
* No parameter caps a GUIDED velocity target (``WPNAV_SPEED`` is the speed of position targets
  and RTL): the QP's speed limit is the only one.
"""

from mavsdk.asyncio.plugins.telemetry import FlightMode

from .base import Quirks

ARDUPILOT = Quirks(
    name="ardupilot",
    commanded_modes=frozenset({FlightMode.OFFBOARD}),
    takeoff_retry_s=90.0,
    health_gates_arming=False,
    arm_in_custom_mode=4,  # GUIDED
    takeoff_commanded=True,  # MAV_CMD_NAV_TAKEOFF climbs in GUIDED
)
