"""What a vehicle does with each message it receives, and the answer it sends, as ArduCopter would.

Messages addressed to another system are dropped and counted; commands get a COMMAND_ACK, with
MAV_RESULT_UNSUPPORTED for the ones ArduCopter-as-simulated does not know.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import ardupilot
from .streams import DATA_STREAMS
from .telemetry import BUILDERS
from .vehicle import Vehicle

# SET_POSITION_TARGET_* type_mask bits
_IGNORE_POSITION = 0b111
_IGNORE_VELOCITY = 0b111 << 3
_IGNORE_YAW = 1 << 10
_FRAMES_NED = {mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED}
_FRAMES_BODY = {mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED}
_FRAMES_GLOBAL = {
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}

_log = logging.getLogger(__name__)

CommandHandler = Callable[[Vehicle, list[float], float], int]


def handle(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    """Act on one decoded message; anything to send goes to ``v.outbox``."""
    kind = msg.get_type()
    target = getattr(msg, "target_system", 0)
    if target not in (0, v.sysid):
        v.counters.wrong_target += 1
        return
    v.counters.by_type[kind] = v.counters.by_type.get(kind, 0) + 1
    handler = _HANDLERS.get(kind)
    if handler is None:
        return
    try:
        handler(v, msg, now)
    except (ValueError, OverflowError, ArithmeticError):  # well-formed, but values no vehicle can use
        v.counters.rejected_messages += 1
        _log.warning("vehicle %d: %s rejected", v.sysid, kind, exc_info=True)


def _heartbeat(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    v.gcs_heartbeat(msg.get_srcSystem(), now)


def _command_long(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
    _run_command(v, msg, msg.command, params, now)


def _command_int(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
    _run_command(v, msg, msg.command, params, now)


def _run_command(v: Vehicle, msg: mavlink.MAVLink_message, command: int, params: list[float], now: float) -> None:
    run = _COMMANDS.get(command)
    # the ACK goes before whatever the command sends (REQUEST_MESSAGE's answer follows its ACK)
    # and after what was queued already
    mark = len(v.outbox)
    if run is None:
        v.counters.unsupported_commands += 1
        result = mavlink.MAV_RESULT_UNSUPPORTED
    else:
        result = run(v, params, now)
    v.outbox.insert(mark, _ack(msg, command, result))


def _ack(msg: mavlink.MAVLink_message, command: int, result: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())


def _ok(success: bool) -> int:
    return mavlink.MAV_RESULT_ACCEPTED if success else mavlink.MAV_RESULT_FAILED


def _arm_disarm(v: Vehicle, p: list[float], now: float) -> int:
    force = round(p[1]) == ardupilot.FORCE_ARM_MAGIC
    return _ok(v.arm(now, force) if p[0] >= 0.5 else v.disarm(force))


def _takeoff(v: Vehicle, p: list[float], now: float) -> int:
    return _ok(v.takeoff(p[6]))


def _land(v: Vehicle, p: list[float], now: float) -> int:
    return _ok(v.set_mode(ardupilot.CopterMode.LAND, now))


def _return_to_launch(v: Vehicle, p: list[float], now: float) -> int:
    return _ok(v.set_mode(ardupilot.CopterMode.RTL, now))


def _do_set_mode(v: Vehicle, p: list[float], now: float) -> int:
    if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return mavlink.MAV_RESULT_UNSUPPORTED
    return _ok(v.set_mode(round(p[1]), now))


def _set_message_interval(v: Vehicle, p: list[float], now: float) -> int:
    return _ok(v.streams.set_interval(round(p[0]), p[1], now))


def _get_message_interval(v: Vehicle, p: list[float], now: float) -> int:
    msg_id = round(p[0])
    if msg_id not in mavlink.mavlink_map:
        return mavlink.MAV_RESULT_FAILED
    v.outbox.append(mavlink.MAVLink_message_interval_message(msg_id, v.streams.interval_us(msg_id)))
    return mavlink.MAV_RESULT_ACCEPTED


def _request_message(v: Vehicle, p: list[float], now: float) -> int:
    build = BUILDERS.get(round(p[0]))
    if build is None:
        return mavlink.MAV_RESULT_FAILED
    v.outbox.append(build(v, now))
    return mavlink.MAV_RESULT_ACCEPTED


def _request_autopilot_capabilities(v: Vehicle, p: list[float], now: float) -> int:
    return _request_message(v, [float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)], now)


def _battery_reset(v: Vehicle, p: list[float], now: float) -> int:
    # param1 is the mask of batteries; the simulated vehicle has battery 0 only
    if not int(p[0]) & 1:
        return mavlink.MAV_RESULT_FAILED
    return _ok(v.battery_reset(p[1]))


_COMMANDS: dict[int, CommandHandler] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    mavlink.MAV_CMD_NAV_TAKEOFF: _takeoff,
    mavlink.MAV_CMD_NAV_LAND: _land,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _return_to_launch,
    mavlink.MAV_CMD_DO_SET_MODE: _do_set_mode,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_autopilot_capabilities,
    mavlink.MAV_CMD_BATTERY_RESET: _battery_reset,
}


def _set_mode(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        result = _ok(v.set_mode(msg.custom_mode, now))
    else:
        result = mavlink.MAV_RESULT_UNSUPPORTED
    v.outbox.append(_ack(msg, ardupilot.SET_MODE_ACK_COMMAND, result))


def _position_target(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    """SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT: a position (if its bits are set), else a velocity."""
    mask, frame = msg.type_mask, msg.coordinate_frame
    uses_position = not mask & _IGNORE_POSITION
    uses_velocity = not mask & _IGNORE_VELOCITY
    frames = _FRAMES_GLOBAL if msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT" else _FRAMES_NED | _FRAMES_BODY
    if frame not in frames or not (uses_position or uses_velocity):
        v.counters.ignored_targets += 1
        return
    yaw_deg = None if mask & _IGNORE_YAW else math.degrees(msg.yaw)
    if uses_position:
        accepted = v.set_position_target(_target_point(v, msg), yaw_deg, now)
    else:
        north, east = _to_north_east(v, frame, msg.vx, msg.vy)
        accepted = v.set_velocity_target(np.array([east, north, -msg.vz]), yaw_deg, now)
    if not accepted:
        v.counters.ignored_targets += 1


def _to_north_east(v: Vehicle, frame: int, x: float, y: float) -> tuple[float, float]:
    """A horizontal vector of ``frame`` as (north, east): body frames are forward/right at the heading."""
    if frame not in _FRAMES_BODY:
        return x, y
    yaw = math.radians(v.dynamics.yaw_deg)
    return x * math.cos(yaw) - y * math.sin(yaw), x * math.sin(yaw) + y * math.cos(yaw)


def _target_point(v: Vehicle, msg: mavlink.MAVLink_message) -> np.ndarray:
    """The field (ENU) point a position target means, by its frame."""
    frame = msg.coordinate_frame
    if frame in _FRAMES_GLOBAL:
        x, y, z = v.layout.local(msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt)
        if frame != mavlink.MAV_FRAME_GLOBAL_INT:  # relative to home (flat ground: terrain too)
            z = msg.alt
        return np.array([x, y, z])
    north, east = _to_north_east(v, frame, msg.x, msg.y)
    offset = np.array([east, north, -msg.z])
    if frame == mavlink.MAV_FRAME_LOCAL_NED:  # from the EKF origin, which is home
        return np.asarray(v.home) + offset
    return v.dynamics.position + offset  # the OFFSET and BODY frames: from where it is


def _param_request_read(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    found = v.params.lookup(_param_name(msg.param_id), msg.param_index)
    if found is None:
        v.counters.unknown_params += 1
        return
    v.outbox.append(v.params.value_message(found[0]))


def _param_request_list(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    v.outbox.extend(v.params.value_message(i) for i in range(len(v.params)))


def _param_set(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    name = _param_name(msg.param_id)
    found = v.params.lookup(name, -1)
    if found is None:
        v.counters.unknown_params += 1
        return
    if v.params.set(name, msg.param_value):
        v.param_changed(name)
    else:
        v.counters.rejected_params += 1
    # the answer carries the value now in force, so a refused set shows as the old value
    v.outbox.append(v.params.value_message(found[0]))


def _request_data_stream(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    rate = msg.req_message_rate if msg.start_stop else 0
    for msg_id in DATA_STREAMS.get(msg.req_stream_id, ()):
        v.streams.set_rate(msg_id, rate, now)


def _timesync(v: Vehicle, msg: mavlink.MAVLink_message, now: float) -> None:
    if msg.tc1 == 0:  # a request: answer with our time, echo theirs
        v.outbox.append(mavlink.MAVLink_timesync_message(int((now - v.boot_time) * 1e9), msg.ts1))


def _param_name(raw: str | bytes) -> str:
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
    return text.split("\x00", 1)[0]


_HANDLERS: dict[str, Callable[[Vehicle, mavlink.MAVLink_message, float], None]] = {
    "HEARTBEAT": _heartbeat,
    "COMMAND_LONG": _command_long,
    "COMMAND_INT": _command_int,
    "SET_MODE": _set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": _position_target,
    "SET_POSITION_TARGET_GLOBAL_INT": _position_target,
    "PARAM_REQUEST_READ": _param_request_read,
    "PARAM_REQUEST_LIST": _param_request_list,
    "PARAM_SET": _param_set,
    "REQUEST_DATA_STREAM": _request_data_stream,
    "TIMESYNC": _timesync,
}
