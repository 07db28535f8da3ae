"""``python -m gammawatch.sitl bench vehicles``: can one process fly N built-in vehicles at real time?

The simulator runs as ``python -m gammawatch.sitl vehicles`` in a process of its own; this process plays
N companions: each connects, asks for every stream at its usual rate, takes off, then sends
velocity setpoints at 20 Hz (as MAVSDK's offboard does) while the messages that come back are
counted. Printed per message: the expected rate, the measured mean, min and max over vehicles,
the longest gap between two messages by the simulator's own clock (``time_boot_ms``, where the
message has it; else by arrival, which this process's 20 Hz loop quantises to 50 ms), and the
simulator's CPU use.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import re
import socket
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gammawatch.rate import RateLimiter
from gammawatch.sitl.vehicles.ardupilot import CopterMode
from gammawatch.sitl.vehicles.streams import USUAL_RATES_HZ

from .report import print_rows, write_json

SETPOINT_HZ = 20.0
VELOCITY_ONLY = 0x0DC7


class _Companion:
    """One vehicle's client: a socket, a parser, and what arrived when."""

    def __init__(self, port: int, sysid: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setblocking(False)
        self.sysid = sysid
        self.mav = mavlink.MAVLink(self, srcSystem=200 + sysid, srcComponent=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        self.parser = mavlink.MAVLink(None)
        self.arrivals: dict[str, list[float]] = defaultdict(list)  # sender's time where known
        self.counting = False

    def write(self, data: bytes) -> None:
        self.sock.sendall(data)

    def drain(self) -> None:
        now = time.monotonic()
        while True:
            try:
                data = self.sock.recv(1 << 16)
            except BlockingIOError:
                return
            for msg in self.parser.parse_buffer(data) or ():
                if self.counting:
                    sent = getattr(msg, "time_boot_ms", None)
                    self.arrivals[msg.get_type()].append(now if sent is None else sent / 1000)

    def command(self, command: int, *params: float) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        self.mav.command_long_send(self.sysid, 1, command, 0, *p)


def _start_simulator(drones: int, tick_hz: float) -> tuple[subprocess.Popen, list[int]]:
    command = [
        sys.executable, "-m", "gammawatch.sitl", "vehicles", "--drones", str(drones), "--base-port", "0",
        "--ekf-settle", "0.5", "--tick-hz", f"{tick_hz:g}", "--field=-4,4,-4,4",
    ]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    assert process.stdout is not None  # stdout=PIPE
    ports = []
    for _ in range(drones):
        line = process.stdout.readline()
        match = re.search(r"127\.0\.0\.1:(\d+)", line)
        if not match:
            process.kill()
            raise RuntimeError(f"the simulator did not start: {line!r}")
        ports.append(int(match.group(1)))
    return process, ports


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--drones", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=10.0, help="measuring window")
    parser.add_argument("--tick-hz", type=float, default=100.0, help="the simulator's loop rate")
    parser.add_argument("--stream-hz", type=float, default=0.0, help="every stream at this rate (default: usual rates)")
    parser.add_argument("--json", type=Path, help="write the figures as JSON here")


def run(args: argparse.Namespace) -> int:
    process, ports = _start_simulator(args.drones, args.tick_hz)
    try:
        companions = [_Companion(port, k + 1) for k, port in enumerate(ports)]
        limiter = RateLimiter(SETPOINT_HZ)

        def spin(seconds: float, setpoints: bool) -> None:
            for _ in range(round(seconds * SETPOINT_HZ)):
                t = time.monotonic()
                for k, c in enumerate(companions):
                    if setpoints:  # a slow circle each, out of phase
                        phase = 0.5 * t + k
                        vn, ve = 0.3 * math.cos(phase), 0.3 * math.sin(phase)
                        c.mav.set_position_target_local_ned_send(
                            0, c.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0, vn, ve, 0, 0, 0, 0, 0, 0
                        )
                    c.drain()
                limiter.sleep()

        spin(0.6, False)  # "EKF" settling
        for c in companions:
            for msg_id in USUAL_RATES_HZ:
                c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / args.stream_hz if args.stream_hz else 0)
            c.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CopterMode.GUIDED)
            c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.2)
        spin(2.5, False)  # climbing
        for c in companions:
            c.counting = True
        cpu0, wall0 = _cpu_seconds(process.pid), time.monotonic()
        spin(args.seconds, True)
        cpu = (_cpu_seconds(process.pid) - cpu0) / (time.monotonic() - wall0)
    finally:
        process.terminate()
        process.wait(timeout=10)

    rows, figures = [], {"drones": args.drones, "seconds": args.seconds, "simulator_cpu": cpu, "messages": {}}
    for msg_id, usual in USUAL_RATES_HZ.items():
        expected = args.stream_hz or usual
        name = mavlink.mavlink_map[msg_id].msgname
        rates, gaps = [], []
        for c in companions:
            times = c.arrivals.get(name, [])
            # messages per second between the first and the last one: no edge effects of the window
            rates.append((len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0)
            gaps.append(max((b - a for a, b in itertools.pairwise(times)), default=math.inf))
        mean = sum(rates) / len(rates)
        figures["messages"][name] = {"expected_hz": expected, "mean_hz": mean, "min_hz": min(rates), "max_gap_s": max(gaps)}
        rows.append([name, f"{expected:g}", f"{mean:.2f}", f"{min(rates):.2f}", f"{max(rates):.2f}", f"{max(gaps) * 1e3:.0f}"])
    title = f"{args.drones} built-in vehicles, real time, {args.seconds:g} s, setpoints at {SETPOINT_HZ:g} Hz each"
    print_rows(title, ["message", "expected Hz", "mean Hz", "min Hz", "max Hz", "max gap ms"], rows)
    print(f"\nsimulator CPU: {100 * cpu:.0f} % of one core (tick {args.tick_hz:g} Hz)")
    if args.json:
        write_json(args.json, figures)
    return 0
