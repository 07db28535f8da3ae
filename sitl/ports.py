"""Free loopback ports for the simulated missions, picked below the kernel's ephemeral range.

A port found free by ``bind(0)`` and released is the kernel's next pick for any socket another
process binds to port 0 in the meantime: the simulator's own sockets, MAVSDK's, another test's.
So a companion's MAVLink port was once taken before its MAVSDK bound it (``BIND_ERROR``, the
flood test in CI). Below ``ip_local_port_range`` the kernel never picks a port by itself, and
only another explicit pick can take one; a random pick among thousands, checked free, makes
that unlikely too.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
_LOWEST = 10000  # above the well-known and most registered services' ports
_TRIES = 200
_pick = random.SystemRandom()  # not the missions' seeded streams: a port is no input of a mission


def _ephemeral_start() -> int:
    try:
        return int(_RANGE_FILE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default, where /proc cannot tell


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A loopback port no socket of ``kind`` holds now, outside the kernel's ephemeral range."""
    top = _ephemeral_start() - 1
    if top <= _LOWEST:  # a range that starts low leaves no room below it: let the kernel pick
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])
    for _ in range(_TRIES):
        port = _pick.randint(_LOWEST, top)
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise OSError(f"no free loopback port in {_LOWEST}–{top} after {_TRIES} tries")
