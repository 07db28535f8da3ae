"""The real MAVSDK 4.1 flies the built-in simulator, and ArduPilot SITL when it is installed."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.param import ParamAsync

from gammawatch.sitl.swarm import MISSION_PARAMS, SitlNotFound, find_arducopter
from gammawatch.sitl.vehicles import Layout, ServerConfig, VehicleConfig, VehicleServer

from .mavsdk_mission import Report, _check, fly_mission

MISSION = Path(__file__).with_name("mavsdk_mission.py")


def _in_own_network_namespace(autopilot: str, timeout: float) -> Report:
    """Run the mission script where nothing but its own loopback exists (SITL binds every interface)."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.skip("needs unshare and ip to give SITL a network namespace of its own")
    script = 'ip link set lo up && exec "$0" "$@"'
    as_root = [] if os.geteuid() == 0 else ["--map-root-user"]  # a user namespace lets others in too
    command = ["unshare", "--net", *as_root, "--", "sh", "-c", script, sys.executable, str(MISSION), "--autopilot", autopilot]
    done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0 and "Operation not permitted" in done.stderr:
        pytest.skip(f"no network namespace here: {done.stderr.strip()}")
    assert done.returncode == 0, done.stdout + done.stderr
    return Report(**json.loads(done.stdout.strip().splitlines()[-1]))


def _ardupilot_report() -> Report:
    try:
        find_arducopter()
    except SitlNotFound as missing:
        pytest.skip(str(missing).splitlines()[0])
    return _in_own_network_namespace("ardupilot", timeout=380)


@pytest.mark.parametrize(
    "autopilot",
    [
        pytest.param("builtin", marks=pytest.mark.timeout(60)),
        pytest.param("ardupilot", marks=(pytest.mark.ardupilot, pytest.mark.slow, pytest.mark.timeout(400))),
    ],
)
async def test_mavsdk_arms_takes_off_flies_velocity_setpoints_and_lands(autopilot: str) -> None:
    if autopilot == "ardupilot":
        report = await asyncio.to_thread(_ardupilot_report)
    else:
        vehicle = VehicleConfig(ekf_settle_s=3.0, params=tuple(MISSION_PARAMS.items()))
        with VehicleServer(Layout.along_edge(2), vehicle, ServerConfig(base_port=0)) as server:
            report = await fly_mission(server.urls[1])
            assert server.vehicles[1].counters.unsupported_commands == 0
            assert server.vehicles[1].counters.bad_packets == 0
            assert not server.vehicles[0].armed  # the other vehicle was left alone
        assert report.arm_attempts > 1  # refused while "the EKF settled", as SITL refuses
    _check(report)


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_the_network_namespace_harness_flies_the_builtin_simulator_on_sitl_ports() -> None:
    _check(_in_own_network_namespace("builtin", timeout=80))


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.timeout(30)
async def test_mavsdk_reads_parameters_over_a_udpin_link() -> None:
    url = f"udpin://127.0.0.1:{_free_udp_port()}"  # the deployment config's scheme: MAVSDK listens
    with VehicleServer(Layout.along_edge(3), VehicleConfig(), ServerConfig(links=("tcpout://127.0.0.1:0", url, "tcpout://127.0.0.1:0"))):
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(url)
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None and await system.get_system_id() == 2
            params = ParamAsync(system)
            assert await params.get_param_int("SYSID_THISMAV") == 2
            await params.set_param_float("GUID_TIMEOUT", 0.5)
            assert await params.get_param_float("GUID_TIMEOUT") == 0.5
