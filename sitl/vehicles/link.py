"""One vehicle's MAVLink endpoint: a loopback TCP server, as ArduPilot SITL serves its SERIAL0.

Every connected client receives everything the vehicle sends; each has its own parser, so garbage
from one client never corrupts another's stream. Sockets are non-blocking: ``poll`` never waits.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

LOOPBACK = "127.0.0.1"
# A client that lets this much pile up unread is cut off rather than let the simulator's memory grow.
MAX_BACKLOG_BYTES = 1 << 20


@dataclass(slots=True)
class _Client:
    sock: socket.socket
    parser: mavlink.MAVLink
    pending: bytearray = field(default_factory=bytearray)


def _parser() -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True  # bad bytes come back as BAD_DATA instead of raising
    return parser


class TcpEndpoint:
    def __init__(self, port: int, sysid: int) -> None:
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((LOOPBACK, port))
        self._listener.listen(4)
        self._listener.setblocking(False)
        self.port: int = self._listener.getsockname()[1]
        self._clients: list[_Client] = []
        self._encoder = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.bad_packets = 0
        self.dropped_clients = 0
        self.bytes_sent = 0

    @property
    def clients(self) -> int:
        return len(self._clients)

    def fileno(self) -> int:
        return self._listener.fileno()

    def poll(self) -> list[mavlink.MAVLink_message]:
        """Accept new clients and return every complete message that arrived since the last poll."""
        self._accept()
        received: list[mavlink.MAVLink_message] = []
        for client in list(self._clients):
            try:
                while data := client.sock.recv(65536):
                    for msg in client.parser.parse_buffer(data) or ():
                        if msg.get_type() == "BAD_DATA":
                            self.bad_packets += 1
                        else:
                            received.append(msg)
                else:  # recv returned b"": the client closed
                    self._drop(client)
            except BlockingIOError:
                continue
            except OSError:
                self._drop(client)
        return received

    def send(self, messages: list[mavlink.MAVLink_message]) -> None:
        """Encode ``messages`` once and queue them for every client, then write what the sockets take."""
        if not messages:
            return
        data = bytearray()
        for msg in messages:
            data += msg.pack(self._encoder)
            self._encoder.seq = (self._encoder.seq + 1) % 256
        for client in list(self._clients):
            client.pending += data
            self._flush(client)

    def _flush(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.pending)
        except BlockingIOError:
            sent = 0
        except OSError:
            self._drop(client)
            return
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
