"""ArduCopter's conventions, in one place: what the built-in simulator imitates and the launcher sets.

Checked against ArduCopter 4.6 (``mode.h``, ``GCS_MAVLink_Copter.cpp``) and docs/design.md §11. Anything that
differs between "a MAVLink vehicle" and "ArduCopter as MAVSDK sees it" belongs here.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class CopterMode(enum.IntEnum):
    """ArduCopter's custom modes (HEARTBEAT.custom_mode)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    POSHOLD = 16
    BRAKE = 17
    SMART_RTL = 21


class Behaviour(enum.Enum):
    """What the simulated vehicle does in the air in a mode (there is no pilot and no mission)."""

    HOLD = "hold"  # stop and hold position (no stick input: STABILIZE and friends hover too)
    VELOCITY = "velocity"  # follow the GCS's velocity target, hover when it times out
    RETURN = "return"  # fly home at WPNAV_SPEED, then land
    LAND = "land"  # descend at LAND_SPEED and disarm on touchdown


@dataclass(frozen=True, slots=True)
class ModeRule:
    behaviour: Behaviour
    requires_position: bool  # refused until the EKF has a position ("requires position")
    allows_arming: bool


MODE_RULES: dict[CopterMode, ModeRule] = {
    CopterMode.STABILIZE: ModeRule(Behaviour.HOLD, False, True),
    CopterMode.ACRO: ModeRule(Behaviour.HOLD, False, True),
    CopterMode.ALT_HOLD: ModeRule(Behaviour.HOLD, False, True),
    CopterMode.AUTO: ModeRule(Behaviour.HOLD, True, False),
    CopterMode.GUIDED: ModeRule(Behaviour.VELOCITY, True, True),
    CopterMode.LOITER: ModeRule(Behaviour.HOLD, True, True),
    CopterMode.RTL: ModeRule(Behaviour.RETURN, True, False),
    CopterMode.CIRCLE: ModeRule(Behaviour.HOLD, True, False),
    CopterMode.LAND: ModeRule(Behaviour.LAND, False, False),
    CopterMode.POSHOLD: ModeRule(Behaviour.HOLD, True, True),
    CopterMode.BRAKE: ModeRule(Behaviour.HOLD, True, False),
    CopterMode.SMART_RTL: ModeRule(Behaviour.RETURN, True, False),
}

# ArduPilot's own "firmware version" fields of AUTOPILOT_VERSION: 4.6.0 official.
FLIGHT_SW_VERSION = (4 << 24) | (6 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL

# What ArduCopter 4.6 announces (4.6.3 SITL: 0xfbef), less FTP, TERRAIN and FLIGHT_TERMINATION,
# which the built-in simulator does not implement. ArduPilot does not set PARAM_ENCODE_C_CAST
# although it encodes so: MAVSDK knows ArduPilot's encoding from the autopilot type.
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
)

# MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming/disarming past the checks.
FORCE_ARM_MAGIC = 21196

# ArduPilot acknowledges the (deprecated) SET_MODE message with a COMMAND_ACK whose "command"
# is the message id, not MAV_CMD_DO_SET_MODE.
SET_MODE_ACK_COMMAND = mavlink.MAVLINK_MSG_ID_SET_MODE

# Refusals, worded as ArduCopter words them in STATUSTEXT.
NEED_POSITION = "Arm: Need Position Estimate"  # an arming command refused (4.6.3 SITL)
MODE_NEEDS_POSITION = "Mode change to {mode} failed: requires position"

# ArduCopter's FS_GCS_ENABLE and BATT_FS_*_ACT values, reduced to the mode they end in
# (SmartRTL falls back to RTL here: the simulator keeps no breadcrumbs).
GCS_FAILSAFE_MODE = {
    1: CopterMode.RTL,
    2: CopterMode.RTL,
    3: CopterMode.RTL,
    4: CopterMode.LAND,
    5: CopterMode.LAND,
    6: CopterMode.RTL,
}
BATTERY_FAILSAFE_MODE = {1: CopterMode.LAND, 2: CopterMode.RTL, 3: CopterMode.RTL, 4: CopterMode.RTL}

# SITL's frame for each --model the launcher offers: FRAME_CLASS 1 (quad), FRAME_TYPE 1 (X) or 0 (+).
# SITL's "quad" is the plus frame (SIM_Frame.cpp: "quad" and "+" share the plus motors, as
# copter.parm's FRAME_TYPE 0 says); an X mixer on it flips the copter on take-off.
SITL_FRAMES: dict[str, tuple[int, int]] = {"quad": (1, 0), "+": (1, 0), "x": (1, 1)}


def sitl_params(model: str) -> dict[str, float]:
    """What SITL needs beside the mission's parameters: the frame of its model (in case
    ArduPilot's copter.parm is not at hand) and MAVLink on SERIAL1 for the pad charger.

    No SIM_BATT_CAP_AH: in ArduCopter 4.6.3 SITL it only reports the frame model's pack
    (SIM_Frame.cpp sets up the simulated battery from the model, the parameter is read
    nowhere); the quad's model has none, so its voltage stays up however long it flies,
    which is what the pad charger needs: it resets the monitor's mAh, not simulated cells.
    """
    frame_class, frame_type = SITL_FRAMES[model]
    return {
        "FRAME_CLASS": frame_class,
        "FRAME_TYPE": frame_type,
        "SERIAL1_PROTOCOL": 2,
    }


# SITL instance k serves MAVLink on TCP 5760 + 10k (SERIAL0) and 5762 + 10k (SERIAL1).
SITL_BASE_PORT = 5760
SITL_PORT_STRIDE = 10
SITL_SERIAL1_OFFSET = 2


def sitl_port(instance: int, base_port: int = SITL_BASE_PORT, offset: int = 0) -> int:
    """The TCP port of SITL instance ``instance`` (SERIAL0 unless ``offset`` picks another)."""
    return base_port + SITL_PORT_STRIDE * instance + offset


def connection_url(port: int) -> str:
    """How a companion's MAVSDK reaches a vehicle that serves MAVLink on a loopback TCP port."""
    return f"tcpout://127.0.0.1:{port}"
