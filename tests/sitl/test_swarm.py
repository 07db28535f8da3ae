"""The swarm launcher: its CLI on the built-in simulator, the ArduPilot command lines and process
lifetime (with a stand-in executable: SITL itself is not installed here), and the pad charger."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gammawatch.errors import ConfigError
from gammawatch.sitl.swarm import MISSION_PARAMS, ArduPilotSwarm, SitlNotFound, add_arguments, find_arducopter, pad_charge_percent_per_s
from gammawatch.sitl.vehicles import BatteryConfig, Layout, ServerConfig, VehicleConfig, VehicleServer
from gammawatch.sitl.vehicles.charger import ChargerConfig, PadCharger

pytestmark = pytest.mark.timeout(60)


def test_builtin_swarm_prints_every_url_and_stops_on_sigterm() -> None:
    command = [sys.executable, "-m", "gammawatch.sitl", "swarm", "--autopilot", "builtin", "--drones", "3", "--base-port", "0"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = [process.stdout.readline() for _ in range(3)]
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=10) == 0
    for k, line in enumerate(lines):
        assert line.startswith(f"vehicle {k} (sysid {k + 1})") and "tcpout://127.0.0.1:" in line


def test_ardupilot_swarm_without_sitl_says_how_to_get_it(monkeypatch, tmp_path: Path) -> None:
    env = {**os.environ, "ARDUPILOT_SITL": str(tmp_path / "missing"), "PATH": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, "-m", "gammawatch.sitl", "swarm", "--autopilot", "ardupilot"],
        check=False, env=env, capture_output=True, text=True, timeout=30,
    )
    assert done.returncode == 2
    assert "ARDUPILOT_SITL" in done.stderr and "--autopilot builtin" in done.stderr
    # where to get a binary, in words: the project ships no recipe that builds ArduPilot
    assert "waf" not in done.stderr and "git " not in done.stderr and "://" not in done.stderr
    monkeypatch.setenv("ARDUPILOT_SITL", str(tmp_path / "missing"))
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(SitlNotFound):
        find_arducopter()


def _stand_in(tmp_path: Path) -> Path:
    """An executable that stays up like SITL does, and records how it was started."""
    binary = tmp_path / "arducopter"
    binary.write_text('#!/bin/sh\necho "$@" > args.txt\nexec sleep 60\n')
    binary.chmod(0o755)
    return binary


def test_each_instance_gets_its_number_home_and_parameters(tmp_path: Path) -> None:
    layout = Layout.along_edge(2)
    swarm = ArduPilotSwarm(layout, _stand_in(tmp_path), tmp_path / "work")
    for k in range(2):
        args = swarm.command(k)
        assert args[args.index("-I") + 1] == str(k) and args[args.index("--model") + 1] == "quad"
        lat, lon, alt, _ = map(float, args[args.index("--home") + 1].split(","))
        o = layout.origin
        x, y, _ = pymap3d.geodetic2enu(lat, lon, alt, o.lat, o.lon, o.alt)
        assert (x, y) == pytest.approx((layout.pads[k].x, layout.pads[k].y), abs=1e-3)
        parm = Path(args[args.index("--defaults") + 1].split(",")[-1]).read_text().splitlines()
        assert f"SYSID_THISMAV {k + 1}" in parm
        assert f"GUID_TIMEOUT {MISSION_PARAMS['GUID_TIMEOUT']:g}" in parm
        assert not any(line.startswith("SIM_BATT_CAP_AH") for line in parm)  # 4.6 SITL never reads it
        assert "FRAME_TYPE 0" in parm  # SITL's "quad" is the plus frame
    assert swarm.urls == ["tcpout://127.0.0.1:5760", "tcpout://127.0.0.1:5770"]


def test_the_pad_charges_sitl_at_the_charge_rate_unless_told_otherwise() -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert pad_charge_percent_per_s(parser.parse_args([])) == pytest.approx(1.0)  # 50 mAh/s of 5000
    assert pad_charge_percent_per_s(parser.parse_args(["--charge", "62.5"])) == pytest.approx(1.25)
    assert pad_charge_percent_per_s(parser.parse_args(["--charge", "62.5", "--pad-charge", "3"])) == 3.0


def test_the_swarm_stops_every_instance_it_started(tmp_path: Path) -> None:
    swarm = ArduPilotSwarm(Layout.along_edge(3), _stand_in(tmp_path), tmp_path / "work")
    with swarm:
        processes = list(swarm.processes)
        deadline = time.monotonic() + 10
        while not all((tmp_path / "work" / str(k) / "args.txt").exists() for k in range(3)):
            assert time.monotonic() < deadline
            time.sleep(0.05)
        assert swarm.failed() == []
    assert all(p.poll() is not None for p in processes)
    assert "-I 2" in (tmp_path / "work" / "2" / "args.txt").read_text()


def test_pad_charger_raises_the_battery_of_a_vehicle_on_its_pad() -> None:
    battery = BatteryConfig(initial_mah=2500, charge_mah_per_s=0, idle_mah_per_s=0)  # no charging of its own
    vehicle = VehicleConfig(battery=battery, ekf_settle_s=0.0)
    layout = Layout.along_edge(1)
    with VehicleServer(layout, vehicle, ServerConfig(base_port=0)) as server:
        charger = PadCharger(f"tcp:127.0.0.1:{server.endpoints[0].port}", 0, layout, ChargerConfig(percent_per_s=10, update_hz=10))
        charger.start()
        deadline = time.monotonic() + 10
        while server.vehicles[0].battery.percent < 70 and time.monotonic() < deadline:
            time.sleep(0.1)
        charger.stop()
        assert server.vehicles[0].battery.percent >= 70
        assert charger.resets_sent > 0


def test_pad_charger_sets_the_initial_charge_first() -> None:
    battery = BatteryConfig(initial_mah=5000, charge_mah_per_s=0, idle_mah_per_s=0)
    layout = Layout.along_edge(1)
    with VehicleServer(layout, VehicleConfig(battery=battery, ekf_settle_s=0.0), ServerConfig(base_port=0)) as server:
        config = ChargerConfig(percent_per_s=0.01, update_hz=10)
        charger = PadCharger(f"tcp:127.0.0.1:{server.endpoints[0].port}", 0, layout, config, initial_percent=40.0).start()
        deadline = time.monotonic() + 10
        while charger.initial_percent is not None and time.monotonic() < deadline:
            time.sleep(0.1)
        charger.stop()
        assert charger.initial_percent is None  # set, then charging as usual
        assert 40 <= server.vehicles[0].battery.percent <= 41
    with pytest.raises(ConfigError):
        PadCharger("tcp:127.0.0.1:1", 0, layout, initial_percent=120.0)
    with pytest.raises(ConfigError):
        ArduPilotSwarm(layout, Path("/bin/true"), Path("/nonexistent"), initial_charge=(-1.0,))


def test_udpin_links_make_sitl_send_to_the_companion_and_others_are_refused(tmp_path: Path) -> None:
    layout = Layout.along_edge(2)
    links = ("udpin://127.0.0.1:14540", "tcpout://127.0.0.1:5770")
    swarm = ArduPilotSwarm(layout, _stand_in(tmp_path), tmp_path / "work", links=links)
    assert swarm.command(0)[-2:] == ["--serial0", "udpclient:127.0.0.1:14540"]
    assert "--serial0" not in swarm.command(1)  # SITL's own port for instance 1
    for bad in (("tcpout://127.0.0.1:5760", "tcpout://127.0.0.1:5760"), ("udpin://0.0.0.0:1", "udpin://127.0.0.1:2")):
        with pytest.raises(ConfigError):
            ArduPilotSwarm(layout, _stand_in(tmp_path), tmp_path, links=bad)


def test_vehicles_serve_the_links_of_a_deployment_config(tmp_path: Path) -> None:
    companions = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s in companions:
        s.bind(("127.0.0.1", 0))
        s.settimeout(10)
    drones = "".join(
        f'[[drones]]\nid = "d{k}"\npad = [{k - 0.5}, 0.0]\nmavlink = "udpin://127.0.0.1:{s.getsockname()[1]}"\n\n'
        for k, s in enumerate(companions)
    )
    config = tmp_path / "deploy.toml"
    config.write_text(drones)
    process = subprocess.Popen(
        [sys.executable, "-m", "gammawatch.sitl", "vehicles", "--config", str(config)], stdout=subprocess.PIPE, text=True
    )
    try:
        for k, s in enumerate(companions):
            assert f"udpin://127.0.0.1:{s.getsockname()[1]}" in process.stdout.readline()
            [hb] = mavlink.MAVLink(None).parse_buffer(s.recv(1024))
            assert hb.get_type() == "HEARTBEAT" and hb.get_srcSystem() == k + 1
    finally:
        process.terminate()
        process.wait(timeout=10)
        for s in companions:
            s.close()


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_instances_end_when_the_launcher_is_killed(tmp_path: Path) -> None:
    script = (
        "import sys, time; from pathlib import Path\n"
        "from gammawatch.sitl.swarm import ArduPilotSwarm; from gammawatch.sitl.vehicles import Layout\n"
        f"swarm = ArduPilotSwarm(Layout.along_edge(2), Path({str(_stand_in(tmp_path))!r}), Path({str(tmp_path / 'w')!r})).start()\n"
        "print(*[p.pid for p in swarm.processes], flush=True); time.sleep(60)\n"
    )
    launcher = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    pids = [int(pid) for pid in launcher.stdout.readline().split()]
    assert len(pids) == 2
    launcher.kill()  # no chance to clean up
    launcher.wait()
    deadline = time.monotonic() + 10
    while any(_running(pid) for pid in pids):
        assert time.monotonic() < deadline, "an instance outlived its launcher"
        time.sleep(0.05)


# Set to 40 % at start (--initial-charge), the pad charger (on SERIAL1) must bring the battery back up.
_CHARGER_ON_SITL = """
import json, tempfile, time
from pathlib import Path
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from gammawatch.sitl.swarm import ArduPilotSwarm, find_arducopter
from gammawatch.sitl.vehicles import Layout
from gammawatch.sitl.vehicles.charger import ChargerConfig

work = Path(tempfile.mkdtemp(prefix="gw-charger-"))
charger = ChargerConfig(percent_per_s=5.0)
with ArduPilotSwarm(Layout.along_edge(1), find_arducopter(), work, charger=charger, initial_charge=(40.0,)) as swarm:
    gcs = mavutil.mavlink_connection("tcp:127.0.0.1:5760", source_system=255, retries=30)  # SITL boots once it is in
    gcs.wait_heartbeat(timeout=30)
    gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 2e5, 0, 0, 0, 0, 0)
    seen, drained, deadline = [], False, time.monotonic() + 90
    while time.monotonic() < deadline:
        m = gcs.recv_match(type="BATTERY_STATUS", blocking=True, timeout=1)
        if m is None or m.battery_remaining < 0:  # -1 until the monitor has a reading
            continue
        seen.append(m.battery_remaining)
        drained = drained or m.battery_remaining <= 45
        if drained and m.battery_remaining >= 80:
            break
    print(json.dumps({"seen": seen, "resets": swarm.chargers[0].resets_sent}))
"""


@pytest.mark.ardupilot
@pytest.mark.slow
@pytest.mark.timeout(150)
def test_pad_charger_charges_ardupilot_sitl() -> None:
    try:
        find_arducopter()
    except SitlNotFound as missing:
        pytest.skip(str(missing).splitlines()[0])
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.skip("needs unshare and ip to give SITL a network namespace of its own")
    as_root = [] if os.geteuid() == 0 else ["--map-root-user"]
    script = 'ip link set lo up && exec "$0" "$@"'
    command = ["unshare", "--net", *as_root, "--", "sh", "-c", script, sys.executable, "-c", _CHARGER_ON_SITL]
    done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=140, cwd=Path(__file__).parents[2])
    if done.returncode != 0 and "Operation not permitted" in done.stderr:
        pytest.skip(f"no network namespace here: {done.stderr.strip()}")
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    seen = report["seen"]
    assert min(seen) <= 45, report  # the initial charge took
    assert seen[-1] >= 80 and report["resets"] > 0, report  # and the pad charged it back
