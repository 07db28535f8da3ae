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
* Its circular fence is at least 30 m in radius and its ceiling at least 10 m (the parameters'
  ranges): around a small field they only catch a runaway, and the QP's rows stay the fence.
"""

from mavsdk.asyncio.plugins.telemetry import FlightMode

from .base import LastLine, Quirks

_FENCE_MIN_RADIUS, _FENCE_MIN_CEILING = 30.0, 10.0  # m, FENCE_RADIUS's and FENCE_ALT_MAX's ranges


def last_line(line: LastLine) -> dict[str, float]:
    """ArduCopter 4.6's parameters for the last line (names and values: AC_Fence, AP_BattMonitor)."""
    params = {
        "FENCE_ENABLE": 1,
        "FENCE_TYPE": 1 | 2,  # maximum altitude and the circle around home
        "FENCE_ACTION": 1,  # RTL, or land where RTL cannot
        "FENCE_RADIUS": max(_FENCE_MIN_RADIUS, line.radius_m),
        "FENCE_ALT_MAX": max(_FENCE_MIN_CEILING, line.ceiling_m),
        "GUID_TIMEOUT": line.setpoint_timeout_s,  # then GUIDED hovers
        # land where it is: RTL flies straight home at WPNAV_SPEED through the team (the hour's
        # soak: two drones' failsafes flew home at 1 m/s, one came to 0.13 m of a neighbour)
        "BATT_FS_LOW_ACT": 1,
        "BATT_FS_CRT_ACT": 1,
    }
    if line.capacity_mah:
        params |= {"BATT_LOW_MAH": line.battery_low * line.capacity_mah, "BATT_CRT_MAH": line.battery_critical * line.capacity_mah}
    return {name: float(value) for name, value in params.items()}

ARDUPILOT = Quirks(
    name="ardupilot",
    commanded_modes=frozenset({FlightMode.OFFBOARD}),
    takeoff_retry_s=90.0,
    health_gates_arming=False,
    arm_in_custom_mode=4,  # GUIDED
    takeoff_commanded=True,  # MAV_CMD_NAV_TAKEOFF climbs in GUIDED
    last_line=last_line,
    capacity_param="BATT_CAPACITY",
)
