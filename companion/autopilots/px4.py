"""PX4, as MAVSDK 4 sees it.

* Offboard is PX4's own OFFBOARD mode; PX4 leaves it (to its failsafe, Position mode by
  default) when setpoints stop for ``COM_OF_LOSS_T`` (1 s in v1.16 SITL), so the companion keeps
  streaming them at the control rate.
* Take-off is in offboard: stream a climb setpoint, start offboard, arm, and the companion climbs
  the vehicle over its pad with its QP. AUTO.TAKEOFF (``action.takeoff``) drifted up to 1.9 m
  sideways on v1.16 SITL, out of Q, with no row of the QP applying.
* Offboard comes before arming: PX4 refuses to arm in the mode a landing leaves it in (AUTO.LAND
  is in ``mode_req_prevent_arming``; OFFBOARD without setpoints fails "No offboard signal"), both
  said only as "Resolve system health failures first". This, not an accelerometer timeout, kept
  PX4 SITL drones on their pads after their first landing (docs/px4.md).
* Landing is in offboard too, down to ``companion.touchdown_altitude`` (0.3 m by default), the companion
  descending the vehicle over its pad with its QP; AUTO.LAND takes the last of it. AUTO.LAND
  from the mission altitude holds its position on the velocity estimate, which SIH biases:
  one drifted 0.40 m sideways in 11 s of descent, 0.13 m out of Q, with no row applying.
* Its health flags are reliable: arming waits for them.
* AUTO.TAKEOFF levels off short of its target (1.05–1.09 m of 1.2 on v1.16 SITL, by MAVSDK's
  relative altitude): the take-off asks for 0.2 m more.
* ``MPC_XY_VEL_MAX`` (m/s) caps the horizontal velocity setpoint its position controller
  follows, offboard included: set to u_max at start. ``MPC_XY_VEL_ALL``, where it is 0 or more,
  overwrites ``MPC_XY_VEL_MAX`` at every parameter change (``MulticopterPositionControl``): the
  last line keeps it disabled, so that the cap stays u_max.
* ``MPC_ACC_HOR_MAX``, ``MPC_ACC_HOR`` and ``MPC_JERK_*`` do not shape offboard velocity
  setpoints in v1.16 (they reach the velocity controller as sent; only the flight tasks of
  Position, Hold, Return and Land smooth with them): the QP's rows are what limits the
  acceleration the companion asks for. They shape the failsafes (Hold after an offboard loss,
  Return at the fence), which stop from u_max in about 0.1 m at PX4's defaults
  (3 m/s², 4 m/s³: 0.55 s of jerk-limited braking), so they are left as the airframe has them.
"""

from mavsdk.asyncio.plugins.telemetry import FlightMode

from .base import LastLine, Quirks


def last_line(line: LastLine) -> dict[str, float]:
    """PX4 v1.16's parameters for the last line (names, values and ranges: its parameters.json)."""
    return {name: float(value) for name, value in {
        "GF_ACTION": 3,  # Return mode
        "GF_MAX_HOR_DIST": line.radius_m,  # from home
        "GF_MAX_VER_DIST": line.ceiling_m,
        "MPC_XY_VEL_ALL": -10,  # disabled (PX4's default): else it overwrites MPC_XY_VEL_MAX, our u_max
        "COM_OF_LOSS_T": line.setpoint_timeout_s,
        "COM_OBL_RC_ACT": 5,  # offboard lost: Hold mode, as ArduPilot's GUIDED hovers
        "COM_LOW_BAT_ACT": 2,  # Land mode at the critical level: Return flies through the team (ardupilot.py)
        "BAT_LOW_THR": line.battery_low,
        "BAT_CRIT_THR": line.battery_critical,
    }.items()} | _return_altitude(line)


def _return_altitude(line: LastLine) -> dict[str, float]:
    """Where Return flies: near home PX4 climbs to twice its distance from it, capped at home +
    ``RTL_RETURN_ALT`` (``RTL::calculate_return_alt_from_cone_half_angle``), and loiters at
    ``RTL_DESCEND_ALT`` before it lands: at the defaults (60, 30 m) SITL drones rose to 3.6-3.8 m
    under a ceiling of 1.7 m. At the mission altitude both stay under the ceiling."""
    if line.altitude_m is None:
        return {}
    return {"RTL_RETURN_ALT": line.altitude_m, "RTL_DESCEND_ALT": line.altitude_m}


PX4 = Quirks(
    name="px4",
    commanded_modes=frozenset({FlightMode.OFFBOARD}),
    takeoff_retry_s=30.0,
    health_gates_arming=True,
    arm_in_custom_mode=None,
    speed_limit=("MPC_XY_VEL_MAX", 1.0),
    takeoff_extra_m=0.2,
    offboard_takeoff=True,
    takeoff_commanded=True,
    commanded_landing=True,
    last_line=last_line,
)
