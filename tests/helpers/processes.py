"""Processes for the over-Zenoh tests: a ground station and agents, all on 127.0.0.1.

Ports come from the kernel (bind port 0), every process listens or connects on explicit
loopback endpoints, and multicast scouting stays off (the config default).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from gammawatch.sitl.ports import free_port

TESTS = Path(__file__).parents[1]  # on the agents' path: they import helpers.hostile


def write_config(directory: Path, mission: str, **ground: object) -> Path:
    """A deployment on a fresh loopback port, its files in ``directory``; ``ground`` overrides."""
    settings = {
        "snapshot_path": str(directory / "phi.snapshot"),
        "record_path": str(directory / "mission.sqlite"),
    } | ground
    lines = [
        f'mission = "{mission}"',
        "[zenoh]",
        f'listen = ["tcp/127.0.0.1:{free_port()}"]',
        "[ground]",
        *(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"' for k, v in settings.items()),
    ]
    path = directory / "deploy.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _env() -> dict[str, str]:
    return os.environ | {"PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}


class GroundProcess:
    """``python -m gammawatch.ground_station`` in a subprocess; ``stop`` (SIGTERM, SIGINT) or ``kill`` (SIGKILL)."""

    def __init__(self, config: Path, port: int | None, *args: str) -> None:
        """``port``: wait until it listens there; None (a shard that connects): until it serves."""
        self.log = config.parent / f"ground-{time.monotonic_ns()}.log"
        with self.log.open("wb") as out:  # the child writes through its own copy of the descriptor
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "gammawatch.ground_station", "--config", str(config), *args],
                stdout=out, stderr=subprocess.STDOUT, env=_env(),
            )
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, self.log.read_text()
            if port is None:
                if "serving" in self.log.read_text():
                    return
                time.sleep(0.05)
                continue
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                return
            except OSError:
                time.sleep(0.05)
        self.kill()  # no caller holds it yet to stop it: a station left running outlives the test run
        raise TimeoutError("the ground station never listened")

    def stop(self, sig: signal.Signals = signal.SIGTERM) -> int:
        self.proc.send_signal(sig)
        return self._wait()

    def kill(self) -> int:
        self.proc.kill()
        return self._wait()

    def _wait(self) -> int:
        return self.proc.wait(timeout=15.0)


def port_of(config: Path) -> int:
    from gammawatch.config import load

    return int(load(config).zenoh.listen[0].rsplit(":", 1)[1])


def agent(role: str, config: Path, **options: object) -> subprocess.Popen:
    args = [sys.executable, "-m", "helpers.agents", role, "--config", str(config)]
    for name, value in options.items():
        flag = "--" + name.replace("_", "-")
        args += [flag] if value is True else [flag, str(value)]
    return subprocess.Popen(args, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def finish(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out.decode()
