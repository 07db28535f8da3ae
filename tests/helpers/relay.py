"""Links a test can cut: a TCP relay (a Zenoh session's connection) and a UDP relay (a MAVLink link).

Both sit on loopback between a process and its peer and pass bytes unchanged until ``cut``; a
cut link carries nothing either way until ``restore``, as a cable pulled or a radio out of
range. TCP keeps what was sent during a cut in the sockets' buffers (the kernel's, as on a real
stalled path) and delivers it late on restore; UDP datagrams sent during a cut are lost.
"""

from __future__ import annotations

import contextlib
import selectors
import socket
import threading
import time

LOOPBACK = "127.0.0.1"
POLL_S = 0.02  # s between looks at a cut link


class _Relay:
    """A relay thread that passes traffic while not cut; ``cuts`` lists (start, end) monotonic."""

    def __init__(self, name: str) -> None:
        self._open = threading.Event()
        self._open.set()
        self._stop = threading.Event()
        self.cuts: list[tuple[float, float | None]] = []
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self):
        self._thread.start()
        return self

    @property
    def is_cut(self) -> bool:
        return not self._open.is_set()

    def cut(self) -> None:
        self._open.clear()
        self.cuts.append((time.monotonic(), None))

    def restore(self) -> None:
        self.cuts[-1] = (self.cuts[-1][0], time.monotonic())
        self._open.set()

    def close(self) -> None:
        self._stop.set()
        self._open.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        raise NotImplementedError


class TcpRelay(_Relay):
    """Accepts on a free loopback port and connects each client to ``target`` (host, port)."""

    def __init__(self, target: tuple[str, int]) -> None:
        super().__init__("tcp-relay")
        self.target = target
        self._listener = socket.create_server((LOOPBACK, 0))
        self._listener.setblocking(False)
        self.port = self._listener.getsockname()[1]
        self.connections = 0

    @property
    def endpoint(self) -> str:
        return f"tcp/{LOOPBACK}:{self.port}"

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._listener, selectors.EVENT_READ)
        peers: dict[socket.socket, socket.socket] = {}
        try:
            while not self._stop.is_set():
                if not self._open.wait(POLL_S) or self._stop.is_set():
                    continue  # cut: nothing is read, accepted or written
                for key, _ in sel.select(POLL_S):
                    sock = key.fileobj
                    assert isinstance(sock, socket.socket)
                    if sock is self._listener:
                        self._accept(sel, peers)
                    elif sock in peers:
                        self._pass(sock, peers, sel)
        finally:
            for sock in [*peers, self._listener]:
                with contextlib.suppress(OSError):
                    sock.close()
            sel.close()

    def _accept(self, sel: selectors.BaseSelector, peers: dict[socket.socket, socket.socket]) -> None:
        try:
            client, _ = self._listener.accept()
        except BlockingIOError:
            return
        try:
            upstream = socket.create_connection(self.target, timeout=1.0)
        except OSError:
            client.close()  # the peer is down: refused, as it would be without the relay
            return
        self.connections += 1
        for sock, other in ((client, upstream), (upstream, client)):
            sock.setblocking(True)  # a write waits for the reader, as the path would
            peers[sock] = other
            sel.register(sock, selectors.EVENT_READ)

    def _pass(self, sock: socket.socket, peers: dict[socket.socket, socket.socket], sel: selectors.BaseSelector) -> None:
        other = peers[sock]
        try:
            data = sock.recv(65536)
            if data:
                other.sendall(data)
                return
        except OSError:
            pass
        for s in (sock, other):  # one side closed: the other learns it, as through a real path
            sel.unregister(s)
            peers.pop(s, None)
            with contextlib.suppress(OSError):
                s.close()


class UdpRelay(_Relay):
    """MAVLink over UDP: the vehicle sends to ``port``; datagrams go on to ``companion_port``,
    and the companion's answers back to whoever sent to ``port`` last (the vehicle)."""

    def __init__(self, companion_port: int) -> None:
        super().__init__("udp-relay")
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind((LOOPBACK, 0))
        self._companion_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._companion_side.bind((LOOPBACK, 0))
        self.port = self._vehicle_side.getsockname()[1]
        self._companion = (LOOPBACK, companion_port)
        self._vehicle: tuple[str, int] | None = None
        self.dropped = 0  # datagrams lost to cuts

    @property
    def url(self) -> str:
        """The link the vehicle serves (it sends to the relay as to a companion)."""
        return f"udpin://{LOOPBACK}:{self.port}"

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        for sock in (self._vehicle_side, self._companion_side):
            sock.setblocking(False)
            sel.register(sock, selectors.EVENT_READ)
        try:
            while not self._stop.is_set():
                for key, _ in sel.select(POLL_S):
                    sock = key.fileobj
                    assert isinstance(sock, socket.socket)
                    self._pass(sock)
        finally:
            for sock in (self._vehicle_side, self._companion_side):
                sock.close()
            sel.close()

    def _pass(self, sock: socket.socket) -> None:
        while True:
            try:
                data, sender = sock.recvfrom(65536)
            except (BlockingIOError, ConnectionRefusedError):
                return
            if self.is_cut:
                self.dropped += 1
                continue
            with contextlib.suppress(OSError):  # nobody listening yet: UDP drops
                if sock is self._vehicle_side:
                    self._vehicle = sender
                    self._companion_side.sendto(data, self._companion)
                elif self._vehicle is not None:
                    self._vehicle_side.sendto(data, self._vehicle)
