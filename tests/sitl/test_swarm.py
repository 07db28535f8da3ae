"""The swarm launcher: its CLI on the built-in simulator, the ArduPilot command lines and process
lifetime (with a stand-in executable: SITL itself is not installed here), and the pad charger,
which charges on the pad and drains in flight (on the built-in simulator, which takes
BATTERY_RESET as ArduPilot does, and on ArduPilot SITL when it is installed)."""

from __future__ import annotations

import argparse
import itertools
import json
import math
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
from gammawatch.sitl.swarm import (
    MISSION_PARAMS,
    ArduPilotSwarm,
    SitlNotFound,
    add_arguments,
    charger_config,
    find_arducopter,
    pad_charge_percent_per_s,
)
from gammawatch.sitl.vehicles import BatteryConfig, Layout, ServerConfig, VehicleConfig, VehicleServer
from gammawatch.sitl.vehicles.ardupilot import CopterMode
from gammawatch.sitl.vehicles.charger import ChargerConfig, PadCharger
from gammawatch.sitl.vehicles.vehicle import Phase

from .conftest import CUSTOM, Link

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


def test_the_charger_drains_sitl_in_flight_at_the_drain_rate() -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    config = charger_config(parser.parse_args([]))
    assert config.drain_percent_per_s == pytest.approx(0.5)  # 25 mAh/s of 5000, the built-in's default
    assert config.capacity_mah == MISSION_PARAMS["BATT_CAPACITY"]
    # the demo at --battery-speed 4: 100 mAh/s in flight, 200 on the pad
    config = charger_config(parser.parse_args(["--drain", "100", "--charge", "200"]))
    assert (config.drain_percent_per_s, config.percent_per_s) == pytest.approx((2.0, 4.0))
    assert charger_config(parser.parse_args(["--drain", "0"])).drain_percent_per_s == 0.0  # SITL's physics alone
    with pytest.raises(ConfigError):
        charger_config(parser.parse_args(["--drain", "-1"]))
    with pytest.raises(ConfigError):
        ChargerConfig(drain_percent_per_s=math.nan)
    with pytest.raises(ConfigError):
        ChargerConfig(stale_s=0.1, telemetry_hz=4.0)  # never two reports within it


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
    report = _in_sitl_namespace(_CHARGER_ON_SITL, timeout=140)
    seen = report["seen"]
    assert min(seen) <= 45, report  # the initial charge took
    assert seen[-1] >= 80 and report["resets"] > 0, report  # and the pad charged it back


# Told 1 %/s in flight (SITL's quad draws about 0.2 %/s hovering), the charger must drain the pack
# at that rate, by BATTERY_RESET on top of ArduPilot's own integration, with the gauge never up.
_DRAIN_ON_SITL = """
import json, tempfile, time
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pathlib import Path
from gammawatch.sitl.swarm import MISSION_PARAMS, ArduPilotSwarm, find_arducopter
from gammawatch.sitl.vehicles import Layout
from gammawatch.sitl.vehicles.charger import ChargerConfig

work = Path(tempfile.mkdtemp(prefix="gw-drain-"))
charger = ChargerConfig(percent_per_s=5.0, drain_percent_per_s=1.0, capacity_mah=MISSION_PARAMS["BATT_CAPACITY"])
with ArduPilotSwarm(Layout.along_edge(1), find_arducopter(), work, charger=charger) as swarm:
    gcs = mavutil.mavlink_connection("tcp:127.0.0.1:5760", source_system=255, retries=30)
    gcs.wait_heartbeat(timeout=30)
    for msg_id in (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 2e5, 0, 0, 0, 0, 0)
    flying, asked, samples, deadline = None, 0.0, [], time.monotonic() + 150
    while time.monotonic() < deadline and (flying is None or time.monotonic() - flying < 25):
        now = time.monotonic()
        if flying is None and now - asked > 2:  # refused until SITL has a position: ask again
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 2.0)
            asked = now
        m = gcs.recv_match(type=["BATTERY_STATUS", "EXTENDED_SYS_STATE"], blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.get_type() == "EXTENDED_SYS_STATE":
            if m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR and flying is None:
                flying = now
        elif flying is not None and now - flying > 3 and m.battery_remaining >= 0:  # climbed
            samples.append((now, m.battery_remaining, m.current_consumed, m.current_battery))
    gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0)  # LAND
    c = swarm.chargers[0]
    print(json.dumps({"samples": samples, "resets": c.drain_resets, "left": c.drains_left, "refused": c.refused}))
"""


def _in_sitl_namespace(script: str, timeout: float) -> dict:
    """Run ``script`` where nothing but its own loopback exists (SITL binds every interface); its last line as JSON."""
    try:
        find_arducopter()
    except SitlNotFound as missing:
        pytest.skip(str(missing).splitlines()[0])
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        pytest.skip("needs unshare and ip to give SITL a network namespace of its own")
    as_root = [] if os.geteuid() == 0 else ["--map-root-user"]
    inner = 'ip link set lo up && exec "$0" "$@"'
    command = ["unshare", "--net", *as_root, "--", "sh", "-c", inner, sys.executable, "-c", script]
    done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=timeout, cwd=Path(__file__).parents[2])
    if done.returncode != 0 and "Operation not permitted" in done.stderr:
        pytest.skip(f"no network namespace here: {done.stderr.strip()}")
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.ardupilot
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_pad_charger_drains_ardupilot_sitl_in_flight_at_its_rate() -> None:
    report = _in_sitl_namespace(_DRAIN_ON_SITL, timeout=230)
    samples = report["samples"]
    assert len(samples) >= 40, report
    (t0, _, consumed0, _), (t1, _, consumed1, _) = samples[0], samples[-1]
    rate = (consumed1 - consumed0) / (t1 - t0) / MISSION_PARAMS["BATT_CAPACITY"] * 100.0
    assert rate == pytest.approx(1.0, rel=0.1), report  # the configured rate, not SITL's ~0.2 %/s
    assert all(b[1] <= a[1] and b[2] >= a[2] for a, b in itertools.pairwise(samples)), report  # never up
    assert report["resets"] > 0 and report["refused"] == 0, report


# -- the charger in flight, in lock step with the built-in simulator ------------------------------

STEP = 0.25  # s between the charger's updates (its default 4 Hz)


class _Cuttable:
    """The charger's link with a switch: while cut, nothing arrives and nothing leaves."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.cut = False
        self.mav = self

    def recv_match(self, **kwargs):
        while (msg := self.inner.recv_match(blocking=False)) is not None:
            if not self.cut:
                return msg
        return None

    def command_long_send(self, *args) -> None:
        if not self.cut:
            self.inner.mav.command_long_send(*args)


class _Flight:
    """A GCS that flies vehicle 0 and a charger on a link of its own, stepped together; ``log``
    holds (t, charge %, phase) after every charger update, ``gauge`` each BATTERY_STATUS seen."""

    def __init__(self, server: VehicleServer, config: ChargerConfig) -> None:
        self.server, self.vehicle = server, server.vehicles[0]
        self.charger = PadCharger(f"tcp:127.0.0.1:{server.endpoints[0].port}", 0, server.layout, config, clock=server.clock)
        self.link = _Cuttable(self.charger.connect())
        self.gcs = Link(server)  # accepts both
        self.log: list[tuple[float, float, Phase]] = []
        self.gauge: list[tuple[float, int, Phase]] = []

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / STEP)):
            for msg in self.gcs.run(STEP):
                if msg.get_type() == "BATTERY_STATUS":
                    self.gauge.append((self.server.clock.now(), msg.battery_remaining, self.vehicle.phase))
            self.charger.step(self.link)
            b = self.vehicle.battery
            self.log.append((self.server.clock.now(), 100.0 * b.remaining_mah / b.capacity_mah, self.vehicle.phase))

    def charge(self) -> float:
        return self.log[-1][1]

    def command(self, command: int, *params: float) -> int:
        """The vehicle's answer to the GCS (the built-in simulator acknowledges the charger's
        BATTERY_RESETs on every link, so the answer is picked by its command)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.gcs.mav.command_long_send(self.gcs.target, 1, command, 0, *p)
        [ack] = [m for m in self.gcs.run(0.05) if m.get_type() == "COMMAND_ACK" and m.command == command]
        return ack.result

    def take_off(self, altitude: float = 1.2) -> None:
        self.run(0.5)  # settled
        assert self.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, CopterMode.GUIDED) == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude) == mavlink.MAV_RESULT_ACCEPTED

    def close(self) -> None:
        self.gcs.close()
        self.link.inner.close()


def _in_flight(log: list[tuple[float, float, Phase]], since: float = -math.inf) -> list[tuple[float, float]]:
    return [(t, c) for t, c, phase in log if phase != Phase.ON_GROUND and t >= since]


def _slope(samples: list[tuple[float, float]]) -> float:
    (t0, c0), (t1, c1) = samples[0], samples[-1]
    return (c1 - c0) / (t1 - t0)


def _never_up(samples) -> bool:
    return all(b <= a for (_, a, *_), (_, b, *_) in itertools.pairwise(samples))


def test_pad_charger_drains_a_flying_vehicle_at_its_rate_and_charges_it_on_the_pad(make_server) -> None:
    """Both directions on one flight: up on the pad, down in the air at the configured rate (the
    vehicle's own draw of 0.1 %/s absorbed, not added), never up while in the air, up again once landed."""
    battery = BatteryConfig(initial_mah=4000, drain_mah_per_s=5.0, idle_mah_per_s=0, charge_mah_per_s=0)  # 80 %
    server = make_server(vehicle=VehicleConfig(battery=battery, ekf_settle_s=0.5))
    flight = _Flight(server, ChargerConfig(percent_per_s=4.0, drain_percent_per_s=2.0))
    try:
        flight.run(3.0)  # on its pad: charged
        assert flight.charge() >= 86.0 and _slope([(t, c) for t, c, _ in flight.log[-6:]]) == pytest.approx(4.0, rel=0.05)
        flight.take_off()
        flight.run(12.0)
        airborne = _in_flight(flight.log)
        assert airborne[-1][0] - airborne[0][0] >= 11.0
        assert _slope(airborne[2:]) == pytest.approx(-2.0, rel=0.03)  # the configured rate, not 2.1
        assert _never_up(airborne)
        assert flight.charger.drain_resets >= 40 and flight.charger.refused == 0
        assert flight.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, CopterMode.LAND) == mavlink.MAV_RESULT_ACCEPTED
        flight.run(8.0)
        assert flight.vehicle.phase == Phase.ON_GROUND and not flight.vehicle.armed
        assert _never_up(_in_flight(flight.log))  # the descent drained too
        landed = [(t, c) for t, c, phase in flight.log if phase == Phase.ON_GROUND and t > airborne[-1][0]]
        assert _slope(landed[-8:]) == pytest.approx(4.0, rel=0.05)  # charging again
        assert _never_up([g for g in flight.gauge if g[2] != Phase.ON_GROUND])  # what a companion reads
    finally:
        flight.close()


def test_pad_charger_leaves_the_drain_to_the_vehicle_while_its_link_is_lost(make_server) -> None:
    """A lost link sets nothing (the vehicle drains by its own draw); back, the drain goes on from
    the vehicle's report without catching up, and the charge never steps up."""
    battery = BatteryConfig(initial_mah=4500, drain_mah_per_s=5.0, idle_mah_per_s=0, charge_mah_per_s=0)
    server = make_server(vehicle=VehicleConfig(battery=battery, ekf_settle_s=0.5))
    flight = _Flight(server, ChargerConfig(percent_per_s=4.0, drain_percent_per_s=2.0))
    try:
        flight.take_off()
        flight.run(4.0)
        before = flight.charge()
        flight.link.cut = True
        flight.run(1.25)  # stale_s: until then it does not know, and what it sends is lost
        sent = flight.charger.resets_sent
        flight.run(1.75)
        assert flight.charger.resets_sent == sent  # then it sends nothing
        # the setting sent just before the cut, then its own 0.1 %/s over 3 s (the configured
        # 2 %/s would have taken 6 %)
        assert before - flight.charge() == pytest.approx(2.0 * STEP + 0.1 * (3.0 - STEP), abs=0.02)
        cut_end = flight.log[-1][0]
        flight.link.cut = False
        flight.run(3.0)
        after = _in_flight(flight.log, since=cut_end)
        # heard again, it starts from the vehicle's own charge (one update), whose first setting
        # shows one update later: one update's drain below it, not the 6 % the gap would have taken
        assert after[2][1] - after[3][1] == pytest.approx(2.0 * STEP, abs=0.05)
        assert _slope(after[3:]) == pytest.approx(-2.0, rel=0.03)  # at the configured rate again
        assert _never_up(_in_flight(flight.log))
    finally:
        flight.close()


def test_pad_charger_sets_nothing_in_flight_where_the_vehicle_draws_faster(make_server) -> None:
    """Told 0.2 %/s on a vehicle drawing 1 %/s, the charger leaves it to its own draw: no setting
    would be lower than where the vehicle already is."""
    battery = BatteryConfig(initial_mah=4500, drain_mah_per_s=50.0, idle_mah_per_s=0, charge_mah_per_s=0)
    server = make_server(vehicle=VehicleConfig(battery=battery, ekf_settle_s=0.5))
    flight = _Flight(server, ChargerConfig(percent_per_s=4.0, drain_percent_per_s=0.2))
    try:
        flight.take_off()
        flight.run(8.0)
        airborne = _in_flight(flight.log)
        assert _slope(airborne) == pytest.approx(-1.0, rel=0.05)
        assert _never_up(airborne)
        assert flight.charger.drain_resets == 0 and flight.charger.drains_left >= 25
    finally:
        flight.close()


def _free_tcp_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_pad_charger_opens_its_link_again_when_the_vehicle_closes_it() -> None:
    battery = BatteryConfig(initial_mah=2500, charge_mah_per_s=0, idle_mah_per_s=0)
    vehicle = VehicleConfig(battery=battery, ekf_settle_s=0.0)
    layout, port = Layout.along_edge(1), _free_tcp_port()
    charger = PadCharger(f"tcp:127.0.0.1:{port}", 0, layout, ChargerConfig(percent_per_s=20, update_hz=10)).start()
    try:
        for _ in range(2):  # the same port twice: the second vehicle is another 50 % pack
            with VehicleServer(layout, vehicle, ServerConfig(base_port=port)) as server:
                deadline = time.monotonic() + 15
                while server.vehicles[0].battery.percent < 70 and time.monotonic() < deadline:
                    time.sleep(0.1)
                assert server.vehicles[0].battery.percent >= 70  # so the charger found the new one
    finally:
        charger.stop()
