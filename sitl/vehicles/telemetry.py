"""The messages a vehicle reports, built from its state, field by field as ArduCopter fills them.

Local positions are NED from the vehicle's home (ArduPilot's EKF origin is where it booted);
global ones come from the layout's geodetic conversion.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import ardupilot

if TYPE_CHECKING:
    from .vehicle import Vehicle

GRAVITY = 9.80665
_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_AHRS
)
_UNKNOWN_U16 = 0xFFFF


def _centiamps(amps: float) -> int:
    return max(-32767, min(32767, round(amps * 100)))  # int16 fields; fast demo charging overflows


def _ms(v: Vehicle, now: float) -> int:
    return int((now - v.boot_time) * 1000) & 0xFFFFFFFF


def _reported_position(v: Vehicle) -> np.ndarray:
    position = v.dynamics.position
    if v.config.position_noise_m > 0:
        position = position + v.rng.normal(0.0, v.config.position_noise_m, 3)
    return position


def heartbeat(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    base = (
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    )
    if ardupilot.MODE_RULES[v.mode].requires_position:
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if v.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if v.gcs_failsafe or v.battery_failsafe_level:
        state = mavlink.MAV_STATE_CRITICAL
    else:
        state = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, int(v.mode), state, 3
    )


def global_position_int(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    x, y, z = _reported_position(v)
    lat, lon, alt = v.layout.geodetic(x, y, z)
    ve, vn, vu = v.dynamics.reported_velocity
    return mavlink.MAVLink_global_position_int_message(
        _ms(v, now),
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000),
        round(z * 1000),
        round(vn * 100),
        round(ve * 100),
        round(-vu * 100),
        round(v.dynamics.yaw_deg * 100) % 36000,
    )


def local_position_ned(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    x, y, z = _reported_position(v) - np.asarray(v.home)
    ve, vn, vu = v.dynamics.reported_velocity
    return mavlink.MAVLink_local_position_ned_message(_ms(v, now), y, x, -z, vn, ve, -vu)


def _euler(v: Vehicle) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad, NED): the tilt that produces the horizontal acceleration."""
    ae, an, _ = v.dynamics.acceleration
    yaw = math.radians(v.dynamics.yaw_deg)
    forward = an * math.cos(yaw) + ae * math.sin(yaw)
    right = -an * math.sin(yaw) + ae * math.cos(yaw)
    return math.atan2(right, GRAVITY), -math.atan2(forward, GRAVITY), (yaw + math.pi) % (2 * math.pi) - math.pi


def attitude(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_attitude_message(_ms(v, now), *_euler(v), 0.0, 0.0, 0.0)


def attitude_quaternion(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    roll, pitch, yaw = _euler(v)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
    return mavlink.MAVLink_attitude_quaternion_message(_ms(v, now), *q, 0.0, 0.0, 0.0)


def vfr_hud(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    ve, vn, vu = v.dynamics.reported_velocity
    speed = math.hypot(ve, vn)
    throttle = 0 if not v.airborne else 50
    return mavlink.MAVLink_vfr_hud_message(
        speed, speed, round(v.dynamics.yaw_deg) % 360, throttle, v.layout.origin.alt + v.dynamics.position[2], vu
    )


def sys_status(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    healthy = _SENSORS if v.ekf_ready(now) else _SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
    b = v.battery
    return mavlink.MAVLink_sys_status_message(
        _SENSORS, _SENSORS, healthy, 100,
        round(b.voltage * 1000), _centiamps(b.current_a), b.percent,
        0, 0, 0, 0, 0, 0,
    )


def battery_status(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    b = v.battery
    cells = [round(b.voltage / b.config.cells * 1000)] * b.config.cells + [_UNKNOWN_U16] * (10 - b.config.cells)
    return mavlink.MAVLink_battery_status_message(
        0,
        mavlink.MAV_BATTERY_FUNCTION_UNKNOWN,
        mavlink.MAV_BATTERY_TYPE_LIPO,
        0x7FFF,  # temperature unknown
        cells,
        _centiamps(b.current_a),
        round(b.consumed_mah),
        round(b.consumed_mah * b.voltage * 36 / 1000),  # hJ
        b.percent,
        0,
        mavlink.MAV_BATTERY_CHARGE_STATE_OK,
        [0, 0, 0, 0],
        0,
        0,
    )


def extended_sys_state(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, int(v.phase))


def home_position(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    lat, lon, alt = v.layout.geodetic(*v.home)
    return mavlink.MAVLink_home_position_message(
        round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0
    )


def gps_raw_int(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    x, y, z = _reported_position(v)
    lat, lon, alt = v.layout.geodetic(x, y, z)
    ve, vn, _ = v.dynamics.reported_velocity
    ready = v.ekf_ready(now)
    course = round(math.degrees(math.atan2(ve, vn)) * 100) % 36000
    return mavlink.MAVLink_gps_raw_int_message(
        int((now - v.boot_time) * 1e6),
        mavlink.GPS_FIX_TYPE_3D_FIX if ready else mavlink.GPS_FIX_TYPE_NO_FIX,
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000),
        121,
        200,
        round(math.hypot(ve, vn) * 100),
        course,
        10 if ready else 0,
    )


def autopilot_version(v: Vehicle, now: float) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_autopilot_version_message(
        ardupilot.CAPABILITIES,
        ardupilot.FLIGHT_SW_VERSION,
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        0x1209,  # vendor and product of ArduPilot's SITL board
        0x5740,
        0x5349_5400_0000_0000 | v.sysid,  # "SIT" + the system id: unique per simulated vehicle
    )


BUILDERS: dict[int, Callable[[Vehicle, float], mavlink.MAVLink_message]] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
}
