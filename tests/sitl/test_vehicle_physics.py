"""The built-in vehicle's physics and rules: dynamics, battery and charging, failsafes, determinism."""

from __future__ import annotations

import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gammawatch.errors import ConfigError
from gammawatch.sitl.vehicles import (
    BatteryConfig,
    DynamicsConfig,
    Layout,
    LockStepClock,
    Pad,
    ServerConfig,
    VehicleConfig,
    VehicleServer,
)
from gammawatch.sitl.vehicles.ardupilot import CopterMode
from gammawatch.sitl.vehicles.dynamics import Dynamics

from .conftest import ACCEPTED, Link, fly, of_type, set_mode, take_off, velocity_ned

pytestmark = pytest.mark.timeout(60)


def test_first_order_response_with_speed_and_acceleration_limits() -> None:
    d = Dynamics(DynamicsConfig(time_constant_s=0.5, max_accel=100.0, max_speed_xy=1.0), (0, 0, 1), 0)
    for _ in range(50):  # one time constant
        d.step(0.01, np.array([0.8, 0.0, 0.0]), None)
    assert d.velocity[0] == pytest.approx(0.8 * (1 - np.exp(-1)), rel=1e-3)
    for _ in range(500):
        d.step(0.01, np.array([5.0, 5.0, 0.0]), None)
    assert np.linalg.norm(d.velocity[:2]) == pytest.approx(1.0, rel=1e-3)  # speed limit
    slow = Dynamics(DynamicsConfig(time_constant_s=0.01, max_accel=0.5), (0, 0, 1), 0)
    slow.step(0.1, np.array([1.0, 0.0, 0.0]), None)
    assert slow.velocity[0] == pytest.approx(0.05)  # acceleration limit


def test_a_drifting_velocity_estimate_is_reported_and_flown_against_as_an_autopilots_loop_does() -> None:
    """``estimate_bias``: the estimate wanders (PX4 SIH-like), the loop drives it to the command."""
    config = DynamicsConfig(estimate_bias=0.08, estimate_bias_time_s=5.0)
    d = Dynamics(config, (0, 0, 1), 0, np.random.default_rng(3))
    biases, reported, true = [], [], []
    for k in range(60_000):  # 10 simulated minutes at 100 Hz, told to hover
        d.step(0.01, np.zeros(3), None)
        if k > 1000:
            biases.append(d.bias[:2].copy())
            reported.append(d.reported_velocity[:2])
            true.append(d.velocity[:2].copy())
    b, v_reported, v = np.array(biases), np.array(reported), np.array(true)
    assert np.sqrt(np.mean(b**2, axis=0)) == pytest.approx([0.08, 0.08], rel=0.3)  # the RMS asked, per axis
    np.testing.assert_allclose(v_reported - v, b, atol=1e-12)  # it reports the truth plus the bias
    # its estimate is held at the command (0), up to the loop's lag; so it truly drifts, at −b
    assert np.sqrt(np.mean(v_reported**2)) < 0.4 * np.sqrt(np.mean(b**2))
    assert np.sqrt(np.mean(v**2)) == pytest.approx(np.sqrt(np.mean(b**2)), rel=0.2)
    again = Dynamics(config, (0, 0, 1), 0, np.random.default_rng(3))
    for _ in range(500):
        again.step(0.01, np.zeros(3), None)
    d2 = Dynamics(config, (0, 0, 1), 0, np.random.default_rng(3))
    for _ in range(500):
        d2.step(0.01, np.zeros(3), None)
    np.testing.assert_array_equal(again.bias, d2.bias)  # the seed decides it
    d2.stop_on_ground()
    assert not d2.bias.any() and not d2.reported_velocity.any()  # none on the ground
    with pytest.raises(ConfigError, match="random generator"):
        Dynamics(config, (0, 0, 1), 0)
    with pytest.raises(ConfigError, match="estimate_bias"):
        DynamicsConfig(estimate_bias=-0.1)


def test_yaw_slews_at_the_rate_limit_the_short_way_round() -> None:
    d = Dynamics(DynamicsConfig(max_yaw_rate_deg=90.0), (0, 0, 1), 350.0)
    d.step(0.1, np.zeros(3), 20.0)
    assert d.yaw_deg == pytest.approx(359.0)


def test_a_late_tick_flies_the_time_it_missed_in_ticks_not_in_one_leap(make_server) -> None:
    """A loaded machine wakes the server late: the airframe must fly those 0.5 s as 50 ticks
    would, not as one Euler step (which carried the second-order response far past its peak)."""
    second = VehicleConfig(ekf_settle_s=0.5, dynamics=DynamicsConfig(response="second"))
    links = [Link(make_server(vehicle=second)) for _ in range(2)]
    for link in links:
        take_off(link)
        link.run(4.0)
        velocity_ned(link, 0.0, -0.3)  # west, then a reversal
        link.run(3.0)
        velocity_ned(link, 0.0, 0.3)
        link.run()
    on_time, late = links
    on_time.run(0.5)
    late.server.advance(0.5)  # one wake, 0.5 s after the last
    a, b = (link.server.vehicles[0].dynamics for link in links)
    assert np.allclose(b.position, a.position, atol=1e-9) and np.allclose(b.velocity, a.velocity, atol=1e-9)
    assert 0.1 < a.velocity[0] < 0.3  # on its way through the reversal
    for link in links:
        link.close()


def test_battery_drains_in_flight_charges_on_its_own_pad_and_resets(make_server) -> None:
    battery = BatteryConfig(capacity_mah=5000, initial_mah=4000, drain_mah_per_s=20, charge_mah_per_s=100, idle_mah_per_s=0)
    link = Link(make_server(vehicle=VehicleConfig(battery=battery, ekf_settle_s=0.5)))
    vehicle = link.server.vehicles[0]
    link.stream(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, mavlink.MAVLINK_MSG_ID_SYS_STATUS, hz=5)
    link.run(0.5)  # charging on the pad meanwhile
    assert vehicle.battery.remaining_mah == pytest.approx(4050, abs=6)
    fly(link)
    before = vehicle.battery.remaining_mah
    got = link.run(5.0)
    assert vehicle.battery.remaining_mah == pytest.approx(before - 100, abs=1)
    status = of_type(got, "BATTERY_STATUS")[-1]
    assert status.battery_remaining == vehicle.battery.percent
    assert status.current_consumed == round(5000 - vehicle.battery.remaining_mah)
    assert status.current_battery > 0
    assert of_type(got, "SYS_STATUS")[-1].battery_remaining == vehicle.battery.percent
    assert link.ack(mavlink.MAV_CMD_BATTERY_RESET, 1, 50) == ACCEPTED
    assert vehicle.battery.remaining_mah == pytest.approx(2500, abs=1)
    assert link.ack(mavlink.MAV_CMD_BATTERY_RESET, 1, 150) == mavlink.MAV_RESULT_FAILED

    link.ack(mavlink.MAV_CMD_NAV_LAND)
    link.run(4.0)
    assert not vehicle.airborne and not vehicle.armed
    landed = vehicle.battery.remaining_mah
    link.run(1.0)
    assert vehicle.battery.remaining_mah == pytest.approx(landed + 100)
    assert of_type(link.run(0.5), "BATTERY_STATUS")[-1].current_battery < 0  # charging


def test_no_charging_away_from_the_pad(make_server) -> None:
    battery = BatteryConfig(initial_mah=3000, drain_mah_per_s=0, idle_mah_per_s=0)
    link = Link(make_server(vehicle=VehicleConfig(battery=battery, ekf_settle_s=0.5)))
    vehicle = link.server.vehicles[0]
    fly(link)
    for _ in range(10):
        velocity_ned(link, 1.0, 0.0)
        link.run(0.1)
    link.ack(mavlink.MAV_CMD_NAV_LAND)
    link.run(4.0)
    assert not vehicle.airborne
    level = vehicle.battery.remaining_mah
    link.run(2.0)
    assert vehicle.battery.remaining_mah == level


def test_low_battery_failsafe_takes_the_configured_action(make_server) -> None:
    battery = BatteryConfig(initial_mah=1100, drain_mah_per_s=50)
    params = (("BATT_LOW_MAH", 1000.0), ("BATT_FS_LOW_ACT", 2.0))  # RTL
    link = Link(make_server(vehicle=VehicleConfig(battery=battery, ekf_settle_s=0.5, params=params)))
    take_off(link)
    got = link.run(4.0)  # 1125 mAh at take-off, 50 mAh/s: low after 2.5 s
    assert link.server.vehicles[0].mode == CopterMode.RTL
    assert any("Battery 1 is low" in m.text for m in of_type(got, "STATUSTEXT"))
    assert of_type(got, "HEARTBEAT")[-1].system_status == mavlink.MAV_STATE_CRITICAL


def test_gcs_failsafe_counts_only_heartbeats_from_sysid_mygcs(make_server) -> None:
    params = (("FS_GCS_ENABLE", 5.0), ("FS_GCS_TIMEOUT", 2.0))  # land after 2 s of silence
    link = Link(make_server(vehicle=VehicleConfig(ekf_settle_s=0.5, params=params)))
    for _ in range(5):
        link.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        link.run(0.1)
    take_off(link)
    link.run(1.0)
    assert link.server.vehicles[0].mode == CopterMode.GUIDED  # 1.5 s of silence: not yet
    link.run(1.0)
    assert link.server.vehicles[0].mode == CopterMode.LAND


def test_auto_disarm_after_disarm_delay_on_the_ground(make_server) -> None:
    link = Link(make_server(vehicle=VehicleConfig(ekf_settle_s=0.5, params=(("DISARM_DELAY", 2.0),))))
    link.run(0.5)
    set_mode(link, CopterMode.GUIDED)
    link.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    link.run(1.5)
    assert link.server.vehicles[0].armed
    link.run(1.0)
    assert not link.server.vehicles[0].armed


def _recorded_flight(make_server, seed: int) -> bytes:
    vehicle = VehicleConfig(ekf_settle_s=0.5, position_noise_m=0.02)
    link = Link(make_server(vehicle=vehicle, seed=seed))
    link.stream(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_ATTITUDE, hz=20)
    fly(link)
    got = []
    for _ in range(10):
        velocity_ned(link, 0.3, -0.2)
        got += link.run(0.1)
    link.close()
    return b"".join(bytes(m.get_msgbuf()) for m in got if m.get_type() == "GLOBAL_POSITION_INT")


def test_lock_step_runs_are_deterministic_for_a_seed(make_server) -> None:
    first = _recorded_flight(make_server, seed=7)
    assert first == _recorded_flight(make_server, seed=7)
    assert first != _recorded_flight(make_server, seed=8)


def test_instances_are_laid_out_like_sitl_ports() -> None:
    for base in range(20000, 60000, 1237):  # find a base with every port free
        try:
            server = VehicleServer(Layout.along_edge(3), server=ServerConfig(base_port=base), clock=LockStepClock())
        except ConfigError:
            continue
        break
    ports = [e.port for e in server.endpoints]
    server.close()
    assert ports == [base, base + 10, base + 20]
    assert all(url.startswith("tcpout://127.0.0.1:") for url in server.urls)


def test_a_taken_port_is_a_clear_error() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(ConfigError, match="cannot serve vehicle 0"):
            VehicleServer(Layout.along_edge(1), server=ServerConfig(links=(f"tcpout://127.0.0.1:{port}",)))


@pytest.mark.parametrize("scheme", ["udpin", "udpout"])
def test_udp_links_serve_a_companion_like_sitl_does(scheme: str) -> None:
    companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    companion.bind(("127.0.0.1", 0))
    companion.setblocking(False)
    url = f"udpin://127.0.0.1:{companion.getsockname()[1]}" if scheme == "udpin" else "udpout://127.0.0.1:0"
    server = VehicleServer(Layout.along_edge(1), server=ServerConfig(links=(url,)), clock=LockStepClock())
    gcs = mavlink.MAVLink(None, srcSystem=255)
    if scheme == "udpout":  # the companion speaks first; the vehicle answers the sender
        request = mavlink.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1).pack(gcs)
        companion.sendto(request, ("127.0.0.1", server.endpoints[0].port))
    server.advance(0.01, 120)
    parser = mavlink.MAVLink(None)
    kinds = set()
    while True:
        try:
            kinds |= {m.get_type() for m in parser.parse_buffer(companion.recv(65536)) or ()}
        except BlockingIOError:
            break
    server.close()
    companion.close()
    assert "HEARTBEAT" in kinds
    assert scheme == "udpin" or "PARAM_VALUE" in kinds


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: VehicleConfig(ekf_settle_s=-1), "ekf_settle_s"),
        (lambda: VehicleConfig(params=(("GUID_TIMEOUT", 9.0),)), "GUID_TIMEOUT"),
        (lambda: VehicleConfig(params=(("NOPE", 1.0),)), "unknown parameter"),
        (lambda: BatteryConfig(initial_mah=6000), "initial_mah"),
        (lambda: DynamicsConfig(max_accel=0), "max_accel"),
        (lambda: Layout(pads=(Pad(9, 9),)), "outside the field"),
        (lambda: Layout(pads=(Pad(0, 0), Pad(0.1, 0))), "overlap"),
        (lambda: Layout.along_edge(0), "number of drones"),
        (lambda: ServerConfig(base_port=80), "base_port"),
        (lambda: ServerConfig(links=("udpin://10.0.0.1:14540",)), None),
    ],
)
def test_bad_configuration_is_a_clear_error(make, message) -> None:
    if message is None:  # only loopback: checked when the link opens
        with pytest.raises(ConfigError, match=r"only 127\.0\.0\.1"):
            VehicleServer(Layout.along_edge(1), server=make(), clock=LockStepClock())
        return
    with pytest.raises((ConfigError, ValueError), match=message):
        make()
