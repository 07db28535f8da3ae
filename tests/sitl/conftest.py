"""Helpers for the sitl tests: a lock-step vehicle server, a raw pymavlink link to it, and the
few moves (mode, take-off, velocity) most tests make."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gammawatch.sitl.vehicles import Layout, LockStepClock, ServerConfig, VehicleConfig, VehicleServer
from gammawatch.sitl.vehicles.ardupilot import CopterMode

DT = 0.01  # lock-step tick (the server's default 100 Hz)


class Link:
    """A GCS on a raw socket: ``mav.<msg>_send(...)`` writes, ``run(seconds)`` steps and collects."""

    def __init__(self, server: VehicleServer, k: int = 0, sysid: int = 255) -> None:
        self.server = server
        self.sock = socket.create_connection(("127.0.0.1", server.endpoints[k].port))
        self.sock.setblocking(False)
        # lock step gives Nagle no time to flush: every write must leave at once
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
        self.parser = mavlink.MAVLink(None)
        self.target = server.vehicles[k].sysid
        server.advance(DT)  # accept the connection
        self.received()

    def write(self, data: bytes) -> None:
        self.sock.sendall(data)

    def received(self) -> list[mavlink.MAVLink_message]:
        out: list[mavlink.MAVLink_message] = []
        while True:
            try:
                data = self.sock.recv(1 << 16)
            except BlockingIOError:
                return out
            out.extend(self.parser.parse_buffer(data) or ())

    def run(self, seconds: float = DT) -> list[mavlink.MAVLink_message]:
        """Advance the lock-step server by ``seconds`` and return everything the vehicle sent."""
        out: list[mavlink.MAVLink_message] = []
        for _ in range(max(1, round(seconds / DT))):
            self.server.advance(DT)
            out.extend(self.received())
        return out

    def command(self, command: int, *params: float) -> list[mavlink.MAVLink_message]:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target, 1, command, 0, *p)
        return self.run()

    def ack(self, command: int, *params: float) -> int:
        acks = [m for m in self.command(command, *params) if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == command, acks
        return acks[0].result

    def stream(self, *msg_ids: int, hz: float = 50.0) -> None:
        for msg_id in msg_ids:
            assert self.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz) == mavlink.MAV_RESULT_ACCEPTED

    def close(self) -> None:
        self.sock.close()


ACCEPTED, FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
VELOCITY_ONLY = 0x0DC7


def set_mode(link: Link, mode: CopterMode) -> int:
    return link.ack(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, int(mode))


def take_off(link: Link, altitude: float = 1.2) -> None:
    """Settle, GUIDED, arm, take off."""
    link.run(0.5)
    assert set_mode(link, CopterMode.GUIDED) == ACCEPTED
    assert link.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert link.ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude) == ACCEPTED


def fly(link: Link, altitude: float = 1.2) -> None:
    """Take off and wait until the vehicle hovers at ``altitude``."""
    take_off(link, altitude)
    link.run(4.0)
    assert link.server.vehicles[0].dynamics.position[2] == pytest.approx(altitude, abs=0.03)


def velocity_ned(link: Link, north: float, east: float, down: float = 0.0) -> None:
    link.mav.set_position_target_local_ned_send(
        0, link.target, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0, north, east, down, 0, 0, 0, 0, 0
    )


def of_type(messages: list[mavlink.MAVLink_message], kind: str) -> list[mavlink.MAVLink_message]:
    return [m for m in messages if m.get_type() == kind]


@pytest.fixture
def make_server() -> Iterator:
    """``make_server(drones=1, vehicle=VehicleConfig(...), seed=0)``: a lock-step server, closed after."""
    servers: list[VehicleServer] = []

    def make(drones: int = 1, vehicle: VehicleConfig = VehicleConfig(ekf_settle_s=0.5), seed: int = 0) -> VehicleServer:
        server = VehicleServer(Layout.along_edge(drones), vehicle, ServerConfig(base_port=0, seed=seed), LockStepClock())
        servers.append(server)
        return server

    yield make
    for server in servers:
        server.close()


@pytest.fixture
def link(make_server) -> Iterator[Link]:
    link = Link(make_server())
    yield link
    link.close()
