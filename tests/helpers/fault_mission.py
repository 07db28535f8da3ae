"""A real mission to break, and what a reader can check afterwards (issue 13's fault tests).

The ground station and one companion per drone run as separate processes (``sitl.demo``'s
``Processes``: logs in the work directory, children that die with the test); the built-in
vehicles run in the test process, so that their own truth — position, pack, phase, mode — is
sampled while the mission flies. Faults are real: a process killed by signal, a link cut in a
relay (``helpers.relay``), a clock set off by libfaketime, a camera registered by name, a pack
draining faster than the config says, a disk that is full (``TmpfsNamespace``).

``Safety`` reads the verdict from that truth alone: the closest pair of flying drones, the
farthest any got outside Q, the lowest charge of a drone in the air.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from msgspec.structs import replace

from gammawatch.config import Deployment, dumps
from gammawatch.sitl.demo import Processes
from gammawatch.sitl.processes import die_with_parent
from gammawatch.sitl.vehicles import Layout, ServerConfig, VehicleConfig, VehicleServer
from gammawatch.sitl.vehicles.vehicle import Phase
from helpers.processes import TESTS
from helpers.record import record_rows

SAMPLE_HZ = 20.0
PLUGINS = TESTS / "faults" / "plugins"  # the fault tests' camera sources, found by entry point


def faketime_env(offset_s: float) -> dict[str, str]:
    """The environment that sets a process's wall clock ``offset_s`` off (libfaketime, monotonic
    untouched): Python, Zenoh's Rust and MAVSDK's server all read the shifted clock."""
    import libfaketime

    _, env = libfaketime.get_reload_information()
    return env | {"FAKETIME": f"{offset_s:+g}", "FAKETIME_DONT_FAKE_MONOTONIC": "1"}


def with_plugins(env: dict[str, str]) -> dict[str, str]:
    return env | {"PYTHONPATH": os.pathsep.join([str(PLUGINS), env.get("PYTHONPATH", "")])}


@dataclass(frozen=True)
class Truth:
    """The vehicles' own state: ``t`` (n,) wall, ``pos`` and ``vel`` (n, k, 3), ``E`` (n, k) as the config's
    E (pack share × E_full), ``in_air`` (n, k), ``mode`` (n, k) ArduCopter custom mode."""

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    E: np.ndarray
    in_air: np.ndarray
    mode: np.ndarray

    def window(self, t0: float, t1: float = np.inf) -> Truth:
        keep = (self.t >= t0) & (self.t <= t1)
        return Truth(self.t[keep], self.pos[keep], self.vel[keep], self.E[keep], self.in_air[keep], self.mode[keep])

    def speed(self, k: int) -> np.ndarray:
        """Horizontal speed of vehicle ``k`` (m/s), the simulator's own, (n,)."""
        return np.linalg.norm(self.vel[:, k, :2], axis=1)


@dataclass(frozen=True)
class Safety:
    """Every vehicle safe, from the truth: closest flying pair, farthest outside Q, lowest charge aloft."""

    closest_m: float
    closest_pair: tuple[str, str]
    closest_t: float
    outside_m: float
    outside_s: float
    lowest_E: dict[str, float]

    def text(self) -> str:
        lowest = ", ".join(f"{d} {e:.0f}" for d, e in self.lowest_E.items())
        return (
            f"closest flying pair {self.closest_m:.3f} m ({'–'.join(self.closest_pair)}), "
            f"{self.outside_s:.2f} s outside Q (farthest {self.outside_m:.3f} m), lowest E aloft: {lowest}"
        )


def safety(truth: Truth, drones: tuple[str, ...], cfg: Deployment, flying_above: float, of: str | None = None) -> Safety:
    """The verdict over the whole team, or (``of``) over one drone: its pairs, its breaches, its pack."""
    flying = truth.pos[:, :, 2] > flying_above
    closest, pair, when = np.inf, ("", ""), float("nan")
    for a in range(len(drones)):
        for b in range(a + 1, len(drones)):
            both = flying[:, a] & flying[:, b]
            if of is not None and of not in (drones[a], drones[b]):
                continue
            if not both.any():
                continue
            d = np.linalg.norm(truth.pos[both, a, :2] - truth.pos[both, b, :2], axis=1)
            k = int(np.argmin(d))
            if d[k] < closest:
                closest, pair, when = float(d[k]), (drones[a], drones[b]), float(truth.t[both][k])
    f = cfg.field.grid()
    mine = slice(None) if of is None else [drones.index(of)]
    x, y = truth.pos[:, mine, 0], truth.pos[:, mine, 1]
    out = np.maximum.reduce([f.x_min - x, x - f.x_max, f.y_min - y, y - f.y_max, np.zeros_like(x)])
    dt = np.diff(truth.t, prepend=truth.t[0]) if len(truth.t) else np.zeros(0)
    lowest = {
        d: float(truth.E[truth.in_air[:, k], k].min()) if truth.in_air[:, k].any() else float("nan")
        for k, d in enumerate(drones) if of in (None, d)
    }
    return Safety(
        closest_m=float(closest), closest_pair=pair, closest_t=when, outside_m=float(out.max()) if out.size else 0.0,
        outside_s=float(np.sum(dt[(out > 0).any(axis=1)])), lowest_E=lowest,
    )


class TmpfsNamespace:
    """A tiny tmpfs at ``directory`` seen only inside a user and mount namespace of its own
    (``unshare -rm``), held open by a sleeping process; what runs under ``prefix`` writes there
    and gets a real ENOSPC when it is full. Outside, its files are read at ``outside(path)``."""

    def __init__(self, directory: Path, size: str = "8m") -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.directory = directory
        script = f"mount -t tmpfs -o size={size} tmpfs {directory} && echo ready && exec sleep 100000"
        self.holder = subprocess.Popen(
            ["unshare", "-rm", "--propagation", "private", "sh", "-c", script],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, preexec_fn=die_with_parent,  # noqa: PLW1509
        )
        ready = self.holder.stdout.readline() if self.holder.stdout else ""
        if ready.strip() != "ready":
            raise RuntimeError(f"no tmpfs in a user namespace here (unshare -rm): {ready!r}, exit {self.holder.poll()}")

    @property
    def prefix(self) -> tuple[str, ...]:
        return ("nsenter", "-t", str(self.holder.pid), "-U", "-m", "--preserve-credentials")

    def outside(self, path: Path) -> Path:
        return Path(f"/proc/{self.holder.pid}/root") / path.relative_to("/")

    def fill(self) -> str:
        """Fill the tmpfs to the last byte; returns what ``dd`` said (its ENOSPC)."""
        done = subprocess.run(  # dd fails at the end: that is the point
            [*self.prefix, "dd", "if=/dev/zero", f"of={self.directory / 'filler'}", "bs=64k"],
            capture_output=True, text=True, timeout=30, check=False,
        )
        return done.stderr.strip().splitlines()[0] if done.stderr else ""

    def free_bytes(self) -> int:
        st = os.statvfs(self.outside(self.directory))
        return st.f_bavail * st.f_frsize

    def close(self) -> None:
        self.holder.kill()
        self.holder.wait()


class FaultMission:
    """One mission: ``cfg`` flown by the built-in vehicles (``vehicle``), a station and companions."""

    def __init__(self, workdir: Path, cfg: Deployment, vehicle: VehicleConfig) -> None:
        workdir.mkdir(parents=True, exist_ok=True)
        self.workdir, self.cfg, self.vehicle = workdir, cfg, vehicle
        self.drones = tuple(d.id for d in cfg.drones)
        self.config_path = self.write_config("mission", cfg)
        self.team = Processes(workdir)
        self.server: VehicleServer | None = None
        self.record_path = Path(cfg.ground.record_path)  # as this process reads it
        self.record_elsewhere: Path | None = None  # the record's path in another namespace, seen from here
        self._truth: deque[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = deque(maxlen=int(SAMPLE_HZ * 900))
        self._sampling = threading.Event()
        self._sampler: threading.Thread | None = None
        self.station_prefix: tuple[str, ...] = ()

    def write_config(self, name: str, cfg: Deployment) -> Path:
        path = self.workdir / f"{name}.toml"
        path.write_text(dumps(cfg))
        return path

    # --- start, stop

    def start_vehicles(self, links: dict[str, str] | None = None) -> None:
        """The built-in vehicles; ``links``: a drone's vehicle serves this URL instead of its companion's."""
        urls = tuple((links or {}).get(d.id, d.mavlink) for d in self.cfg.drones)
        self.server = VehicleServer(Layout.from_deployment(self.cfg), self.vehicle, ServerConfig(seed=0, links=urls))
        self.server.start()
        self._sampler = threading.Thread(target=self._sample, name="fault-truth", daemon=True)
        self._sampler.start()

    def start_station(self) -> None:
        self.team.start("ground_station", "-m", "gammawatch.ground_station", "--config", str(self.config_path), prefix=self.station_prefix)
        host, port = self.cfg.zenoh.listen[0].split("/", 1)[1].rsplit(":", 1)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            if not self.alive("ground_station"):
                raise RuntimeError(f"the ground station exited:\n{self.log('ground_station')[-3000:]}")
            with contextlib.suppress(OSError):
                socket.create_connection((host, int(port)), timeout=0.2).close()
                return
            time.sleep(0.05)
        raise TimeoutError("the ground station never listened")

    def start_companion(self, drone: str, config: Path | None = None, env: dict[str, str] | None = None) -> None:
        self.team.start(
            f"companion-{drone}", "-m", "gammawatch.companion", "--config", str(config or self.config_path), "--drone", drone,
            env=with_plugins(dict(os.environ) | (env or {})),
        )

    def start_dashboard(self, port: int) -> None:
        """The operator's dashboard, beside the station (in its namespace: it reads the station's record)."""
        self.team.start(
            "dashboard", "-m", "gammawatch.ground_station", "dashboard", "--config", str(self.config_path), "--port", str(port),
            prefix=self.station_prefix,
        )

    def kill(self, name: str) -> int:
        """SIGKILL ``name``: no handler runs, nothing is flushed or landed."""
        p = self.team.processes[name]
        p.send_signal(signal.SIGKILL)
        return p.wait(timeout=10.0)

    def stop(self) -> None:
        self.team.stop([f"companion-{d}" for d in self.drones], timeout=30.0)
        self.team.stop(["ground_station", "dashboard"], timeout=10.0)
        self._sampling.set()
        if self._sampler is not None:
            self._sampler.join()
        if self.server is not None:
            self.server.close()

    # --- reading it

    def _sample(self) -> None:
        assert self.server is not None
        E_full, period = self.cfg.companion.E_full, 1.0 / SAMPLE_HZ
        while not self._sampling.wait(period):
            vs = self.server.vehicles
            self._truth.append((
                time.time(),
                np.array([v.dynamics.position for v in vs], dtype=float),
                np.array([v.dynamics.velocity for v in vs], dtype=float),
                np.array([v.battery.remaining_mah / v.battery.capacity_mah * E_full for v in vs]),
                np.array([v.phase != Phase.ON_GROUND for v in vs]),
                np.array([int(v.mode) for v in vs]),
            ))

    def truth(self) -> Truth:
        rows, k = list(self._truth), len(self.drones)
        return Truth(
            np.array([r[0] for r in rows]), np.array([r[1] for r in rows]).reshape(-1, k, 3),
            np.array([r[2] for r in rows]).reshape(-1, k, 3), np.array([r[3] for r in rows]).reshape(-1, k),
            np.array([r[4] for r in rows]).reshape(-1, k), np.array([r[5] for r in rows]).reshape(-1, k),
        )

    def safety(self, of: str | None = None, t0: float = -np.inf, t1: float = np.inf) -> Safety:
        return safety(self.truth().window(t0, t1), self.drones, self.cfg, self.cfg.companion.flying_altitude, of)

    def vehicle_of(self, drone: str):
        assert self.server is not None
        return self.server.vehicles[self.drones.index(drone)]

    def record(self, query: str, *args: object) -> list[tuple]:
        """Rows of the station's record; one in another mount namespace (``record_elsewhere``) is
        read from a copy: SQLite resolves ``/proc/PID/root`` to a path of this namespace."""
        if self.record_elsewhere is None:
            return record_rows(self.record_path, query, *args)
        db = sqlite3.connect(copy_record(self.record_elsewhere, self.workdir / "record-view"), timeout=5.0)
        try:
            return db.execute(query, args).fetchall()
        finally:
            db.close()

    def fsm(self, drone: str, since: float = 0.0) -> str | None:
        """The drone's state as the station last recorded it (received after ``since``, wall)."""
        rows = self.record("SELECT fsm FROM drone_state WHERE drone = ? AND recv > ? ORDER BY rowid DESC LIMIT 1", drone, since)
        return rows[0][0] if rows else None

    def alive(self, name: str) -> bool:
        p = self.team.processes.get(name)
        return p is not None and p.poll() is None

    def log(self, name: str) -> str:
        path = self.workdir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else f"(no {path})"

    def wait_until(self, what: str, ok, timeout: float) -> float:
        """Wait until ``ok()``; returns when (wall); fails with the logs' tails if not in time."""
        deadline, error = time.monotonic() + timeout, ""
        while time.monotonic() < deadline:
            try:
                if ok():
                    return time.time()
            except Exception as exc:  # the record may not exist yet
                error = f" (last: {type(exc).__name__}: {exc})"
            time.sleep(0.2)
        tails = "\n".join(f"--- {n}\n{self.log(n)[-1500:]}" for n in self.team.processes)
        raise TimeoutError(f"not within {timeout:g} s: {what}{error}\n{tails}")

    def airborne(self, drone: str, since: float = 0.0) -> bool:
        """At the mission altitude by the vehicle's own altitude, searching by the station's record."""
        v = self.vehicle_of(drone)
        return v.dynamics.position[2] > self.cfg.companion.altitude - 0.15 and self.fsm(drone, since) == "airborne"

    def with_drone(self, drone: str, **changes: object) -> Deployment:
        """The deployment with ``drone``'s section changed."""
        return replace(self.cfg, drones=tuple(replace(d, **changes) if d.id == drone else d for d in self.cfg.drones))


class DashboardFeed:
    """The dashboard's event log as its page receives it: a WebSocket client of ``/ws`` in a thread."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.events: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dashboard-feed", daemon=True)

    def start(self) -> DashboardFeed:
        self._thread.start()
        return self

    def _run(self) -> None:
        import json

        from websockets.sync.client import connect

        while not self._stop.is_set():
            try:
                with connect(f"ws://127.0.0.1:{self.port}/ws", open_timeout=2.0) as ws:
                    while not self._stop.is_set():
                        with contextlib.suppress(TimeoutError):
                            frame = json.loads(ws.recv(timeout=0.5))
                            self.events.extend(frame.get("events", []))
            except OSError:
                self._stop.wait(0.5)  # not serving yet

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


def copy_record(path: Path, into: Path) -> Path:
    """A copy of the SQLite record at ``path`` and its WAL in ``into``; the copy's path."""
    into.mkdir(parents=True, exist_ok=True)
    for suffix in ("-shm", "", "-wal"):  # the WAL last: frames committed meanwhile are only more
        (into / (path.name + suffix)).unlink(missing_ok=True)
    for suffix in ("", "-wal"):
        source = path.with_name(path.name + suffix)
        if source.exists():
            shutil.copyfile(source, into / source.name)
    return into / path.name
