"""One vehicle's MAVLink endpoint on loopback, in whichever shape the companion's URL asks for.

* ``tcpout://127.0.0.1:P`` (the default, as ArduPilot SITL serves SERIAL0): the vehicle listens on
  TCP ``P``; every connected client receives everything, each with its own parser, so garbage from
  one never corrupts another's stream;
* ``udpin://127.0.0.1:P`` (as PX4 SITL, and the deployment config's default): the companion
  listens on UDP ``P``; the vehicle sends there from a port of its own and answers whoever writes;
* ``udpout://127.0.0.1:P``: the vehicle listens on UDP ``P`` and answers the last sender.

Sockets are non-blocking: ``poll`` never waits. Only 127.0.0.1 is ever bound or addressed.
"""

from __future__ import annotations

import logging
import socket
import struct
from dataclasses import dataclass, field
from urllib.parse import urlsplit

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gammawatch.errors import ConfigError

_log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"
# A client that lets this much pile up unread is cut off rather than let the simulator's memory grow.
MAX_BACKLOG_BYTES = 1 << 20


def _parser() -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True  # bad bytes come back as BAD_DATA instead of raising
    return parser


class _Endpoint:
    """What every endpoint shares: one encoder for the vehicle, decoding with counters."""

    url: str
    port: int

    def __init__(self, sysid: int) -> None:
        self._encoder = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.bad_packets = 0
        self.encode_errors = 0
        self.dropped_clients = 0
        self.bytes_sent = 0

    def _decode(self, parser: mavlink.MAVLink, data: bytes, into: list[mavlink.MAVLink_message]) -> None:
        for msg in parser.parse_buffer(data) or ():
            if msg.get_type() == "BAD_DATA":
                self.bad_packets += 1
            else:
                into.append(msg)

    def _encode(self, messages: list[mavlink.MAVLink_message]) -> bytes:
        data = bytearray()
        for msg in messages:
            try:
                data += msg.pack(self._encoder)
            except struct.error:  # a field out of its range: a simulator bug, never a reason to stop
                self.encode_errors += 1
                _log.exception("cannot encode %s", msg.get_type())
                continue
            self._encoder.seq = (self._encoder.seq + 1) % 256
        return bytes(data)


@dataclass(slots=True)
class _Client:
    sock: socket.socket
    parser: mavlink.MAVLink
    pending: bytearray = field(default_factory=bytearray)


class TcpEndpoint(_Endpoint):
    def __init__(self, port: int, sysid: int) -> None:
        super().__init__(sysid)
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((LOOPBACK, port))
        self._listener.listen(4)
        self._listener.setblocking(False)
        self.port: int = self._listener.getsockname()[1]
        self.url = f"tcpout://{LOOPBACK}:{self.port}"
        self._clients: list[_Client] = []

    @property
    def clients(self) -> int:
        return len(self._clients)

    def poll(self) -> list[mavlink.MAVLink_message]:
        """Accept new clients and return every complete message that arrived since the last poll."""
        self._accept()
        received: list[mavlink.MAVLink_message] = []
        for client in list(self._clients):
            try:
                while data := client.sock.recv(65536):
                    self._decode(client.parser, data, received)
                self._drop(client)  # recv returned b"": the client closed
            except BlockingIOError:
                continue
            except OSError:
                self._drop(client)
        return received

    def send(self, messages: list[mavlink.MAVLink_message]) -> None:
        """Encode ``messages`` once, queue them for every client, write what the sockets take."""
        if not messages:
            return
        data = self._encode(messages)
        for client in list(self._clients):
            client.pending += data
            try:
                sent = client.sock.send(client.pending)
            except BlockingIOError:
                sent = 0
            except OSError:
                self._drop(client)
                continue
            self.bytes_sent += sent
            del client.pending[:sent]
            if len(client.pending) > MAX_BACKLOG_BYTES:
                self.dropped_clients += 1
                self._drop(client)

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients.append(_Client(sock, _parser()))

    def _drop(self, client: _Client) -> None:
        if client in self._clients:
            self._clients.remove(client)
        client.sock.close()

    def close(self) -> None:
        for client in list(self._clients):
            self._drop(client)
        self._listener.close()


class UdpEndpoint(_Endpoint):
    """Datagrams on loopback: to a fixed companion port (``remote_port``), or to the last sender."""

    def __init__(self, sysid: int, bind_port: int = 0, remote_port: int | None = None) -> None:
        super().__init__(sysid)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((LOOPBACK, bind_port))
        self._sock.setblocking(False)
        self.port: int = self._sock.getsockname()[1]
        self._fixed = remote_port is not None
        self._remote = (LOOPBACK, remote_port) if remote_port is not None else None
        self.url = f"udpin://{LOOPBACK}:{remote_port}" if remote_port else f"udpout://{LOOPBACK}:{self.port}"
        self._parser = _parser()

    @property
    def clients(self) -> int:
        return int(self._remote is not None)

    def poll(self) -> list[mavlink.MAVLink_message]:
        received: list[mavlink.MAVLink_message] = []
        while True:
            try:
                data, sender = self._sock.recvfrom(65536)
            except BlockingIOError:
                return received
            except OSError:  # e.g. ECONNREFUSED from an earlier send to a port nobody listens on
                continue
            if sender[0] != LOOPBACK:
                self.bad_packets += 1
                continue
            if not self._fixed:  # udpout: answer whoever spoke last; udpin: always the companion
                self._remote = sender
            self._decode(self._parser, data, received)

    def send(self, messages: list[mavlink.MAVLink_message]) -> None:
        if not messages or self._remote is None:
            return
        for msg in messages:  # one message a datagram, as autopilots send them
            try:
                self.bytes_sent += self._sock.sendto(self._encode([msg]), self._remote)
            except OSError:  # nobody listening yet, or the buffer is full: UDP drops
                return

    def close(self) -> None:
        self._sock.close()


Endpoint = TcpEndpoint | UdpEndpoint


def open_endpoint(url: str, sysid: int) -> Endpoint:
    """The endpoint that serves a companion whose MAVSDK connects with ``url`` (loopback only)."""
    parts = urlsplit(url)
    if parts.hostname != LOOPBACK or parts.port is None:
        raise ConfigError(f"vehicle link {url!r}: only {LOOPBACK} with an explicit port is allowed")
    if parts.scheme == "tcpout":
        return TcpEndpoint(parts.port, sysid)
    if parts.scheme == "udpin":
        return UdpEndpoint(sysid, remote_port=parts.port)
    if parts.scheme == "udpout":
        return UdpEndpoint(sysid, bind_port=parts.port)
    raise ConfigError(f"vehicle link {url!r}: the simulator serves tcpout://, udpin:// or udpout:// URLs")
