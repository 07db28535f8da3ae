"""One autopilot SITL process per vehicle, each in its own working directory with its own log.

What the ArduPilot and PX4 swarms share: start the instances, tell which died, stop them all
(SIGTERM, then SIGKILL after a grace period). The instances also end when the thread that
started them dies (PR_SET_PDEATHSIG), so start them from one that lives as long as they should.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path

from .processes import die_with_parent
from .vehicles.layout import Layout


class SitlNotFound(RuntimeError):
    """The autopilot's SITL binary is neither named by its variable nor on PATH."""


def find_binary(variable: str, name: str, how: str) -> Path:
    """``$variable``, else ``name`` on PATH; ``SitlNotFound`` saying ``how`` to get one otherwise."""
    candidate = os.environ.get(variable) or shutil.which(name)
    if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
        return Path(candidate).resolve()
    raise SitlNotFound(how)


class Instances:
    """The processes of one swarm; ``start`` each, ``failed()`` names the dead, ``stop()`` ends all."""

    def __init__(self, log_name: str) -> None:
        self.log_name = log_name  # the file in each working directory that gets the instance's output
        self.processes: list[subprocess.Popen] = []

    def start(self, command: Sequence[str], directory: Path, env: Mapping[str, str] | None = None) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        with (directory / self.log_name).open("wb") as log:
            self.processes.append(
                subprocess.Popen(
                    list(command), cwd=directory, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                    env=None if env is None else {**os.environ, **env},
                    # PR_SET_PDEATHSIG is set in the child, between fork and exec, or not at all; other
                    # threads may run (the pad chargers), and die_with_parent only calls a prctl looked
                    # up beforehand, taking no lock
                    preexec_fn=die_with_parent,  # noqa: PLW1509
                )
            )

    def failed(self) -> list[int]:
        """Instances whose process has ended."""
        return [k for k, p in enumerate(self.processes) if p.poll() is not None]

    def stop(self, grace: float = 5.0) -> None:
        for process in self.processes:
            if process.poll() is None:
                process.terminate()
        for process in self.processes:
            try:
                process.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self.processes.clear()


class Swarm:
    """What a SITL swarm is to its user: ``start()``, ``failed()``, ``stop()``, or ``with`` it.

    A subclass starts its ``instances`` (and anything beside them) in ``start`` and returns itself.
    """

    instances: Instances

    @property
    def urls(self) -> list[str]:
        """Each vehicle's MAVLink URL for its companion, in instance order."""
        raise NotImplementedError

    def start(self) -> Swarm:
        raise NotImplementedError

    def stop(self) -> None:
        self.instances.stop()

    def failed(self) -> list[int]:
        """Instances whose process has ended."""
        return self.instances.failed()

    def run_until(self, stop: threading.Event, layout: Layout, workdir: Path) -> int:
        """Name each vehicle's link, then wait for ``stop``; 1 as soon as an instance has died."""
        for k, url in enumerate(self.urls):
            pad = layout.pads[k]
            print(f"vehicle {k} (sysid {k + 1}) pad ({pad.x:+.2f}, {pad.y:+.2f}): {url}", flush=True)
        while not stop.wait(0.5):
            if dead := self.failed():
                print(f"sitl swarm: instance(s) {dead} exited; see {workdir}/<k>/{self.instances.log_name}", file=sys.stderr)
                return 1
        return 0

    def __enter__(self) -> Swarm:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
