"""The built-in vehicle at the pymavlink level, in lock step: every message it speaks, bad input too."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.quaternion import Quaternion

from gammawatch.sitl.vehicles import VehicleConfig, telemetry
from gammawatch.sitl.vehicles.ardupilot import CAPABILITIES, CopterMode
from gammawatch.sitl.vehicles.mavlink_handler import _COMMANDS
from gammawatch.sitl.vehicles.parameters import SPECS
from gammawatch.sitl.vehicles.streams import USUAL_RATES_HZ

from .conftest import ACCEPTED, CUSTOM, FAILED, VELOCITY_ONLY, Link, fly, of_type, set_mode, velocity_ned

pytestmark = pytest.mark.timeout(60)


def test_a_fresh_link_streams_only_heartbeats_of_an_ardupilot_quadrotor(link: Link) -> None:
    messages = link.run(3.0)
    assert {m.get_type() for m in messages} == {"HEARTBEAT"}
    assert len(messages) == pytest.approx(3, abs=1)
    hb = messages[-1]
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.custom_mode == CopterMode.STABILIZE and hb.base_mode & CUSTOM
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing


@pytest.mark.parametrize("msg_id", sorted(USUAL_RATES_HZ))
def test_set_message_interval_streams_each_message_at_the_asked_rate(link: Link, msg_id: int) -> None:
    name = mavlink.mavlink_map[msg_id].msgname
    link.stream(msg_id, hz=20.0)
    assert len(of_type(link.run(2.0), name)) == pytest.approx(40, abs=2)
    assert link.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 0) == ACCEPTED  # 0: the usual rate
    assert len(of_type(link.run(4.0), name)) == pytest.approx(4 * USUAL_RATES_HZ[msg_id], abs=1.5)
    link.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)
    assert link.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1) == ACCEPTED  # -1: off
    assert not of_type(link.run(2.0), name)


def test_message_interval_is_reported_and_unknown_streams_fail(link: Link) -> None:
    link.stream(mavlink.MAVLINK_MSG_ID_ATTITUDE, hz=25.0)
    replies = link.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE)
    [interval] = [m for m in of_type(replies, "MESSAGE_INTERVAL")]
    assert interval.interval_us == 40000
    assert link.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_RAW_IMU, 1e5) == FAILED


def test_request_data_stream_switches_groups_on_and_off(link: Link) -> None:
    link.mav.request_data_stream_send(link.target, 1, mavlink.MAV_DATA_STREAM_POSITION, 5, 1)
    got = link.run(2.0)
    assert len(of_type(got, "GLOBAL_POSITION_INT")) == pytest.approx(10, abs=1)
    assert len(of_type(got, "LOCAL_POSITION_NED")) == pytest.approx(10, abs=1)
    link.mav.request_data_stream_send(link.target, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0)
    link.run()
    assert {m.get_type() for m in link.run(2.0)} == {"HEARTBEAT"}


def test_autopilot_version_by_request_message_and_by_capabilities_request(link: Link) -> None:
    for command, params in (
        (mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)),
        (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,)),
    ):
        replies = [m for m in link.command(command, *params) if m.get_type() != "HEARTBEAT"]
        assert [m.get_type() for m in replies] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
        assert replies[0].result == ACCEPTED
        version = replies[1]
        assert version.capabilities == CAPABILITIES
        for needed in ("MAVLINK2", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_INT", "PARAM_FLOAT", "MISSION_INT"):
            assert version.capabilities & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{needed}")
        assert version.flight_sw_version >> 24 == 4


def test_request_message_sends_home_and_fails_for_what_it_cannot_send(link: Link) -> None:
    replies = link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    [home] = of_type(replies, "HOME_POSITION")
    pad = link.server.layout.pads[0]
    o = link.server.layout.origin
    lat, lon, _ = pymap3d.enu2geodetic(pad.x, pad.y, 0.0, o.lat, o.lon, o.alt)
    assert (home.latitude, home.longitude) == (round(lat * 1e7), round(lon * 1e7))
    assert link.ack(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_RAW_IMU) == FAILED


def test_parameters_read_by_name_and_index_list_and_set(link: Link) -> None:
    link.mav.param_request_read_send(link.target, 1, b"SYSID_THISMAV", -1)
    [value] = of_type(link.run(), "PARAM_VALUE")
    assert (value.param_id, value.param_value, value.param_type) == ("SYSID_THISMAV", 1.0, mavlink.MAV_PARAM_TYPE_INT16)
    assert (value.param_count, value.param_index) == (len(SPECS), 0)
    link.mav.param_request_read_send(link.target, 1, b"", 2)
    assert of_type(link.run(), "PARAM_VALUE")[0].param_id == SPECS[2].name

    link.mav.param_request_list_send(link.target, 1)
    names = [m.param_id for m in of_type(link.run(), "PARAM_VALUE")]
    assert names == [s.name for s in SPECS]
    for name in ("GUID_TIMEOUT", "BATT_CAPACITY", "BATT_FS_LOW_ACT", "BATT_LOW_MAH", "FS_GCS_ENABLE"):
        assert name in names

    link.mav.param_set_send(link.target, 1, b"GUID_TIMEOUT", 1.5, mavlink.MAV_PARAM_TYPE_REAL32)
    [value] = of_type(link.run(), "PARAM_VALUE")
    assert (value.param_id, value.param_value) == ("GUID_TIMEOUT", 1.5)
    assert link.server.vehicles[0].params["GUID_TIMEOUT"] == 1.5


def test_bad_parameter_requests_change_nothing_and_are_counted(link: Link) -> None:
    counters = link.server.vehicles[0].counters
    link.mav.param_set_send(link.target, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    link.mav.param_request_read_send(link.target, 1, b"NO_SUCH_PARAM", -1)
    link.mav.param_request_read_send(link.target, 1, b"", 999)
    assert not of_type(link.run(), "PARAM_VALUE")
    assert counters.unknown_params == 3
    link.mav.param_set_send(link.target, 1, b"GUID_TIMEOUT", 60.0, mavlink.MAV_PARAM_TYPE_REAL32)
    [value] = of_type(link.run(), "PARAM_VALUE")  # out of range: the answer is the value in force
    assert value.param_value == 3.0 and counters.rejected_params == 1


def test_arming_and_guided_are_refused_until_the_ekf_settles(make_server) -> None:
    link = Link(make_server(vehicle=VehicleConfig(ekf_settle_s=2.0)))
    replies = link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert of_type(replies, "COMMAND_ACK")[0].result == FAILED
    assert "Need Position Estimate" in of_type(replies, "STATUSTEXT")[0].text
    assert set_mode(link, CopterMode.GUIDED) == FAILED
    link.run(2.0)
    assert set_mode(link, CopterMode.GUIDED) == ACCEPTED
    assert link.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    hb = of_type(link.run(1.0), "HEARTBEAT")[-1]
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == CopterMode.GUIDED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    link.close()


def test_takeoff_only_in_guided_and_armed(link: Link) -> None:
    link.run(0.5)
    takeoff = (mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.2)
    assert link.ack(*takeoff) == FAILED  # disarmed, STABILIZE
    assert link.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert link.ack(*takeoff) == FAILED  # armed, but STABILIZE
    assert set_mode(link, CopterMode.GUIDED) == ACCEPTED
    assert link.ack(*takeoff) == ACCEPTED
    assert link.ack(*takeoff) == FAILED  # already flying


def test_takeoff_climbs_and_reports_its_position_everywhere(link: Link) -> None:
    link.stream(
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_ATTITUDE,
        hz=10,
    )
    link.run(0.5)
    set_mode(link, CopterMode.GUIDED)
    link.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    link.ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.2)
    got = link.run(0.3)
    assert of_type(got, "EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF
    got = link.run(4.0)
    assert of_type(got, "EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    pos = of_type(got, "GLOBAL_POSITION_INT")[-1]
    assert pos.relative_alt == pytest.approx(1200, abs=30)
    pad, o = link.server.layout.pads[0], link.server.layout.origin
    x, y, z = pymap3d.geodetic2enu(pos.lat / 1e7, pos.lon / 1e7, pos.alt / 1000, o.lat, o.lon, o.alt)
    assert (x, y, z) == pytest.approx((pad.x, pad.y, 1.2), abs=0.03)
    local = of_type(got, "LOCAL_POSITION_NED")[-1]
    assert (local.x, local.y, local.z) == pytest.approx((0, 0, -1.2), abs=0.03)
    gps = of_type(got, "GPS_RAW_INT")[-1]
    assert gps.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible > 0
    assert abs(of_type(got, "ATTITUDE")[-1].roll) < 0.01


def test_velocity_targets_fly_and_hover_after_guid_timeout(link: Link) -> None:
    link.stream(mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink.MAVLINK_MSG_ID_VFR_HUD, hz=10)
    fly(link)
    start = link.server.vehicles[0].dynamics.position.copy()
    velocity_ned(link, 0.5, 0.25)
    got = link.run(0.1)
    # accelerating north-east at heading north: nose down, rolled right, in both forms
    att, quat = of_type(got, "ATTITUDE")[-1], of_type(got, "ATTITUDE_QUATERNION")[-1]
    assert att.pitch < -0.01 and att.roll > 0.005
    roll, pitch, _ = Quaternion([quat.q1, quat.q2, quat.q3, quat.q4]).euler
    assert pitch < -0.01 and roll > 0.005
    v = link.server.vehicles[0]  # and, built at the same instant, the two forms agree
    att, quat = telemetry.attitude(v, 0.0), telemetry.attitude_quaternion(v, 0.0)
    euler = Quaternion([quat.q1, quat.q2, quat.q3, quat.q4]).euler
    assert list(euler) == pytest.approx([att.roll, att.pitch, att.yaw], abs=1e-6)
    for _ in range(19):  # 2 s of 0.5 m/s north, 0.25 m/s east, at 10 Hz
        velocity_ned(link, 0.5, 0.25)
        got = link.run(0.1)
    assert of_type(got, "VFR_HUD")[-1].groundspeed == pytest.approx(math.hypot(0.5, 0.25), abs=0.02)
    moved = link.server.vehicles[0].dynamics.position - start
    # first-order lag (0.3 s) eats about tau * v of the distance
    assert moved[1] == pytest.approx(0.5 * (2.0 - 0.3), abs=0.08)
    assert moved[0] == pytest.approx(0.25 * (2.0 - 0.3), abs=0.05)
    link.mav.param_set_send(link.target, 1, b"GUID_TIMEOUT", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    velocity_ned(link, 0.5, 0.0)
    link.run(0.9)
    assert link.server.vehicles[0].dynamics.velocity[1] == pytest.approx(0.5, abs=0.05)
    link.run(2.0)  # no new target for longer than GUID_TIMEOUT: it stops and hovers
    assert link.server.vehicles[0].dynamics.velocity == pytest.approx([0, 0, 0], abs=0.05)


def test_global_int_and_body_velocity_targets(link: Link) -> None:
    fly(link)
    vehicle = link.server.vehicles[0]
    link.mav.set_position_target_global_int_send(
        0, link.target, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, VELOCITY_ONLY, 0, 0, 0, 0.0, 0.4, 0, 0, 0, 0, 0, 0
    )
    link.run(1.0)
    assert vehicle.dynamics.velocity[:2] == pytest.approx([0.4, 0.0], abs=0.03)
    vehicle.dynamics.yaw_deg = 90.0  # facing east, "forward" is east
    link.mav.set_position_target_local_ned_send(
        0, link.target, 1, mavlink.MAV_FRAME_BODY_NED, VELOCITY_ONLY, 0, 0, 0, 0.3, 0, 0, 0, 0, 0, 0, 0
    )
    link.run(1.5)
    assert vehicle.dynamics.velocity[:2] == pytest.approx([0.3, 0.0], abs=0.03)


def test_yaw_in_a_velocity_target_turns_the_vehicle(link: Link) -> None:
    fly(link)
    mask = VELOCITY_ONLY & ~(1 << 10)
    link.mav.set_position_target_local_ned_send(
        0, link.target, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 0, 0, 0, 0, 0, 0, math.radians(-90), 0
    )
    link.run(1.5)
    assert link.server.vehicles[0].dynamics.yaw_deg == pytest.approx(270.0, abs=0.5)


def test_targets_outside_guided_or_on_the_ground_are_ignored(link: Link) -> None:
    link.run(0.5)
    velocity_ned(link, 1.0, 0.0)
    link.mav.set_position_target_local_ned_send(
        0, link.target, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DF8, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    link.run(1.0)
    assert link.server.vehicles[0].counters.ignored_targets == 2
    assert link.server.vehicles[0].dynamics.position[1] == pytest.approx(link.server.layout.pads[0].y)


def test_land_descends_touches_down_and_disarms(link: Link) -> None:
    link.stream(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, hz=10)
    fly(link)
    assert link.ack(mavlink.MAV_CMD_NAV_LAND) == ACCEPTED
    got = link.run(1.0)
    assert of_type(got, "HEARTBEAT")[-1].custom_mode == CopterMode.LAND
    assert of_type(got, "EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_LANDING
    got = link.run(3.0)
    assert of_type(got, "EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert not of_type(got, "HEARTBEAT")[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_disarm_refused_in_flight_unless_forced(link: Link) -> None:
    fly(link)
    assert link.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == FAILED
    assert link.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == ACCEPTED
    assert not link.server.vehicles[0].armed


def test_brake_stops_and_holds_after_offboard_stop(link: Link) -> None:
    fly(link)
    for _ in range(10):
        velocity_ned(link, 1.0, 0.0)
        link.run(0.1)
    assert set_mode(link, CopterMode.BRAKE) == ACCEPTED
    link.run(2.0)
    vehicle = link.server.vehicles[0]
    held = vehicle.dynamics.position.copy()
    velocity_ned(link, 1.0, 0.0)  # not GUIDED any more: ignored
    link.run(1.0)
    assert vehicle.dynamics.position == pytest.approx(held, abs=0.02)
    assert vehicle.counters.ignored_targets == 1


def test_rtl_climbs_to_rtl_alt_returns_home_lands_and_disarms(link: Link) -> None:
    link.mav.param_set_send(link.target, 1, b"RTL_ALT", 200, mavlink.MAV_PARAM_TYPE_INT32)
    fly(link)
    for _ in range(15):
        velocity_ned(link, 1.0, 0.5)
        link.run(0.1)
    assert link.ack(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
    vehicle = link.server.vehicles[0]
    away = vehicle.dynamics.position[:2].copy()
    link.run(1.5)
    assert vehicle.dynamics.position[2] > 1.8  # climbing to 2 m first, where it was
    assert vehicle.dynamics.position[:2] == pytest.approx(away, abs=0.35)  # braked, not homeward
    link.run(9.0)
    pad = link.server.layout.pads[0]
    assert vehicle.pose()[:3] == pytest.approx((pad.x, pad.y, 0.0), abs=0.06)
    assert not vehicle.armed


def test_set_mode_message_is_acknowledged_like_ardupilot(link: Link) -> None:
    link.run(0.5)
    link.mav.set_mode_send(link.target, CUSTOM, CopterMode.LOITER)
    [ack] = of_type(link.run(), "COMMAND_ACK")
    assert (ack.command, ack.result) == (mavlink.MAVLINK_MSG_ID_SET_MODE, ACCEPTED)
    assert of_type(link.run(1.0), "HEARTBEAT")[-1].custom_mode == CopterMode.LOITER
    link.mav.set_mode_send(link.target, CUSTOM, 99)  # no such mode
    assert of_type(link.run(), "COMMAND_ACK")[0].result == FAILED


def test_command_int_is_handled_like_command_long(link: Link) -> None:
    link.run(0.5)
    link.mav.command_int_send(
        link.target, 1, 0, mavlink.MAV_CMD_DO_SET_MODE, 0, 0, CUSTOM, CopterMode.GUIDED, 0, 0, 0, 0, 0
    )
    [ack] = of_type(link.run(), "COMMAND_ACK")
    assert (ack.command, ack.result) == (mavlink.MAV_CMD_DO_SET_MODE, ACCEPTED)
    assert (ack.target_system, ack.target_component) == (255, mavlink.MAV_COMP_ID_MISSIONPLANNER)
    assert link.server.vehicles[0].mode == CopterMode.GUIDED


def test_unknown_commands_are_unsupported(link: Link) -> None:
    assert link.ack(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1) == mavlink.MAV_RESULT_UNSUPPORTED
    assert link.ack(31999) == mavlink.MAV_RESULT_UNSUPPORTED
    assert link.server.vehicles[0].counters.unsupported_commands == 2


def test_garbage_and_bad_crc_are_counted_and_the_link_survives(link: Link) -> None:
    link.write(bytes(range(256)) * 4)
    arm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    frame = bytearray(arm.pack(link.mav))
    frame[-1] ^= 0xFF  # break the checksum
    link.write(bytes(frame))
    link.write(b"\xfd\x09" + bytes(32))  # a frame cut short: the parser must resynchronise
    link.run()
    assert link.server.vehicles[0].counters.bad_packets > 0
    assert not link.server.vehicles[0].armed
    assert link.ack(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED


def test_messages_for_another_system_are_ignored_and_counted(link: Link) -> None:
    link.run(0.5)
    link.mav.command_long_send(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    link.mav.param_request_list_send(7, 1)
    assert {m.get_type() for m in link.run(0.5)} <= {"HEARTBEAT"}
    assert link.server.vehicles[0].counters.wrong_target == 2
    assert not link.server.vehicles[0].armed


def test_timesync_is_answered(link: Link) -> None:
    link.mav.timesync_send(0, 123456789)
    [reply] = of_type(link.run(), "TIMESYNC")
    assert reply.ts1 == 123456789 and reply.tc1 > 0


def test_several_vehicles_have_their_own_ids_and_links(make_server) -> None:
    server = make_server(drones=3)
    links = [Link(server, k) for k in range(3)]
    for k, link in enumerate(links):
        hb = of_type(link.run(1.0), "HEARTBEAT")[-1]
        assert hb.get_srcSystem() == k + 1
        link.mav.param_request_read_send(k + 1, 1, b"SYSID_THISMAV", -1)
        assert of_type(link.run(), "PARAM_VALUE")[0].param_value == k + 1
        link.close()


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 3.0e38, -1.0])
def test_hostile_values_in_every_command_and_setpoint_change_nothing_and_never_crash(link: Link, value: float) -> None:
    fly(link)
    vehicle = link.server.vehicles[0]
    before = (vehicle.mode, vehicle.armed, vehicle.battery.remaining_mah)
    for command in _COMMANDS:
        if command in (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            continue  # these take no value that could be hostile: they just act
        link.mav.command_long_send(link.target, 1, command, 0, *[value] * 7)
        link.mav.command_int_send(link.target, 1, 0, command, 0, 0, *[value] * 4, 0, 0, value)
    for mask in (VELOCITY_ONLY, 0x0DF8):
        link.mav.set_position_target_local_ned_send(
            0, link.target, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *[value] * 9, value, value
        )
    link.mav.param_set_send(link.target, 1, b"GUID_TIMEOUT", value, mavlink.MAV_PARAM_TYPE_REAL32)
    link.run(0.5)
    assert (vehicle.mode, vehicle.armed, vehicle.battery.remaining_mah) == pytest.approx(before, abs=20)
    assert np.all(np.isfinite(vehicle.dynamics.position))
    assert link.server.endpoints[0].encode_errors == 0  # every answer could be sent
    assert link.ack(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == ACCEPTED


def test_position_targets_are_flown_in_local_and_global_frames(link: Link) -> None:
    fly(link)
    vehicle, pad, o = link.server.vehicles[0], link.server.layout.pads[0], link.server.layout.origin
    position_only = 0x0DF8
    link.mav.set_position_target_local_ned_send(  # 0.5 m north, 0.3 m east of home, 1.0 m up
        0, link.target, 1, mavlink.MAV_FRAME_LOCAL_NED, position_only, 0.5, 0.3, -1.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    link.run(5.0)  # position targets do not time out
    assert vehicle.dynamics.position == pytest.approx([pad.x + 0.3, pad.y + 0.5, 1.0], abs=0.03)
    lat, lon, _ = pymap3d.enu2geodetic(-0.2, -0.4, 0, o.lat, o.lon, o.alt)
    link.mav.set_position_target_global_int_send(
        0, link.target, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, position_only,
        round(lat * 1e7), round(lon * 1e7), 1.3, 0, 0, 0, 0, 0, 0, 0, 0,
    )
    link.run(6.0)
    assert vehicle.dynamics.position == pytest.approx([-0.2, -0.4, 1.3], abs=0.03)
