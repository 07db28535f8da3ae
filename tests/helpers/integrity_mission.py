"""A real mission to attack, and an outsider's Zenoh session to attack it with (docs/design.md §10).

The ground station and one companion per drone run as separate processes (``gammawatch.sitl.demo``'s
``Processes``: logs in the work directory, children that die with the test). The built-in
vehicles run in the test process (``VehicleServer``, as ``gammawatch.sitl.inprocess`` starts them), so
that the true positions, velocities and altitudes can be read while the mission flies.

The attacker is one Zenoh client session on the ground station's loopback endpoint, with no
credentials. It publishes hand-made payloads (``gammawatch.protocol.messages`` + ``encode``)
on the mission's keys and also listens, as any client may, to what the mission publishes.
What it published itself is remembered byte for byte and never counted as the mission's.

The mission: three drones on the demo's pads. d1 has the simulated camera and an ArUco
marker next to its pad, so it claims it right after take-off and hovers over it
(surveilling, Δ = 1); d2 and d3 have no camera and search. The battery runs at a quarter
of the paper's drain, so nobody has to go and charge during the tests.
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import zenoh

from gammawatch.config import SimObject, SimSection, dumps
from gammawatch.protocol.keys import Keys
from gammawatch.protocol.messages import DroneState, Fsm, Globals, Message, Tile, encode
from gammawatch.protocol.tiling import Tiling
from gammawatch.sitl.demo import Processes, demo_deployment, pack_rates
from gammawatch.sitl.swarm import MISSION_PARAMS
from gammawatch.sitl.vehicles import BatteryConfig, Layout, ServerConfig, VehicleConfig, VehicleServer
from helpers.record import record_rows

BATTERY_SPEED = 0.25  # K_chg a quarter of the paper's: ~400 s from E_max to E_min
SEED = 0  # the vehicles' and the camera scene's random draws
DRONES = ("d1", "d2", "d3")
SURVEILLING, SEARCHING = "d1", ("d2", "d3")
MARKER_OFFSET = (0.35, 0.4)  # m from d1's pad: in d1's view as soon as it is up
SAMPLE_HZ = 20.0  # true positions are sampled this often
STEADY = 0.03  # m: d1 moved less than this in 2 s, hovering over its marker


def outsider_session(endpoint: str) -> zenoh.Session:
    """A plain Zenoh client on the ground station's endpoint: no credentials, no scouting."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("listen/endpoints", json.dumps([]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


@dataclass(frozen=True)
class Truth:
    """True positions and velocities from the simulator: ``t`` (n,), ``pos`` (n, k, 3), ``vel`` (n, k, 3)."""

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray

    def of(self, drone: str) -> tuple[np.ndarray, np.ndarray]:
        k = DRONES.index(drone)
        return self.pos[:, k], self.vel[:, k]


class Mission:
    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        workdir.mkdir(parents=True, exist_ok=True)
        cfg = demo_deployment(len(DRONES), workdir, BATTERY_SPEED)
        pad = cfg.drones[0].pad
        marker = SimObject(x=pad[0] + MARKER_OFFSET[0], y=pad[1] + MARKER_OFFSET[1], id=0)
        self.cfg = msgspec.structs.replace(
            cfg,
            drones=tuple(msgspec.structs.replace(d, camera="sim" if d.id == SURVEILLING else "none") for d in cfg.drones),
            sim=SimSection(objects=(marker,), seed=SEED),
        )
        self.marker = np.array([marker.x, marker.y])
        self.config_path = workdir / "mission.toml"
        self.config_path.write_text(dumps(self.cfg))
        self.keys = Keys(self.cfg.mission)
        self.field = self.cfg.field.grid()
        self.fingerprint = self.field.fingerprint()
        self.tiling = Tiling(self.field, self.cfg.ground.tile_cells)
        self.centre = np.array([(self.field.x_min + self.field.x_max) / 2, (self.field.y_min + self.field.y_max) / 2])
        self.record_path = Path(self.cfg.ground.record_path)
        self.team = Processes(workdir)
        self.server: VehicleServer | None = None
        self.session: zenoh.Session | None = None
        self._subs: list = []
        self._lock = threading.Lock()
        self.sent: set[bytes] = set()
        # what was heard, as (receipt time, payload): bytes, not decoded messages, because the
        # cyclic collector walks every container this process holds, and 80 000 decoded states
        # made its full passes stop the vehicles' thread for 0.5 s idle, over the 1 s link
        # timeout under load (the flood); each reader decodes what it reads
        self.states: dict[str, deque[tuple[float, bytes]]] = {d: deque(maxlen=20000) for d in DRONES}
        self.globals: deque[tuple[float, bytes]] = deque(maxlen=20000)
        self.tiles: dict[str, bytes] = {}
        self._truth: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=int(SAMPLE_HZ * 900))
        self._sampling = threading.Event()
        self._sampler: threading.Thread | None = None
        self._state_decoder = msgspec.msgpack.Decoder(DroneState)
        self._globals_decoder = msgspec.msgpack.Decoder(Globals)

    # --- start, stop

    def start(self) -> Mission:
        drain, charge = pack_rates(self.cfg)
        vehicle = VehicleConfig(
            battery=BatteryConfig(initial_mah=5000.0, drain_mah_per_s=drain, charge_mah_per_s=charge),
            ekf_settle_s=0.5, params=tuple(MISSION_PARAMS.items()),
        )
        links = tuple(d.mavlink for d in self.cfg.drones)
        self.server = VehicleServer(Layout.from_deployment(self.cfg), vehicle, ServerConfig(seed=SEED, links=links))
        self.server.start()
        self._sampler = threading.Thread(target=self._sample, name="integrity-truth", daemon=True)
        self._sampler.start()
        config = str(self.config_path)
        self.team.start("ground_station", "-m", "gammawatch.ground_station", "--config", config)
        self._wait_listening(self.endpoint)
        for d in self.cfg.drones:
            self.team.start(f"companion-{d.id}", "-m", "gammawatch.companion", "--config", config, "--drone", d.id)
        self.session = outsider_session(self.endpoint)
        self._subs = [
            self.session.declare_subscriber(self.keys.states, self._on_state),
            self.session.declare_subscriber(self.keys.globals, self._on_globals),
            self.session.declare_subscriber(self.keys.tiles, self._on_tile),
        ]
        return self

    @property
    def endpoint(self) -> str:
        return self.cfg.zenoh.listen[0]

    def _wait_listening(self, endpoint: str, timeout: float = 20.0) -> None:
        host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.team.dead():
                raise RuntimeError(f"the ground station exited:\n{self.log_tail('ground_station')}")
            try:
                socket.create_connection((host, int(port)), timeout=0.2).close()
                return
            except OSError:
                time.sleep(0.05)
        raise TimeoutError(f"the ground station never listened on {endpoint}")

    def stop(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(Exception):
                sub.undeclare()
        self._subs = []
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
            self.session = None
        # the companions land their drones first, then the station goes
        self.team.stop([f"companion-{d}" for d in DRONES], timeout=20.0)
        self.team.stop(["ground_station"], timeout=10.0)
        self._sampling.set()
        if self._sampler is not None:
            self._sampler.join()
        if self.server is not None:
            self.server.close()

    # --- what the mission publishes (Zenoh threads)

    def _on_state(self, sample) -> None:
        payload = sample.payload.to_bytes()
        if payload in self.sent:
            return
        try:
            s = self._state_decoder.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            return
        if s.id in self.states:
            self.states[s.id].append((time.time(), payload))

    def _on_globals(self, sample) -> None:
        payload = sample.payload.to_bytes()
        if payload in self.sent:
            return
        try:
            self._globals_decoder.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            return
        self.globals.append((time.time(), payload))

    def _on_tile(self, sample) -> None:
        payload = sample.payload.to_bytes()
        if payload not in self.sent:
            with self._lock:
                self.tiles[str(sample.key_expr)] = payload

    def _sample(self) -> None:
        period = 1.0 / SAMPLE_HZ
        while not self._sampling.wait(period):
            vehicles = self.server.vehicles
            pos = np.array([v.dynamics.position for v in vehicles], dtype=float)
            vel = np.array([v.dynamics.velocity for v in vehicles], dtype=float)
            self._truth.append((time.time(), pos, vel))

    # --- reading it

    def truth(self, t0: float = -np.inf, t1: float = np.inf) -> Truth:
        rows = [r for r in list(self._truth) if t0 <= r[0] <= t1]
        return Truth(
            np.array([r[0] for r in rows]), np.array([r[1] for r in rows]).reshape(-1, len(DRONES), 3),
            np.array([r[2] for r in rows]).reshape(-1, len(DRONES), 3),
        )

    def xy(self, drone: str) -> np.ndarray:
        """The drone's true position now (field frame, m)."""
        return np.array(self.server.vehicles[DRONES.index(drone)].dynamics.position[:2], dtype=float)

    def altitude(self, drone: str) -> float:
        return float(self.server.vehicles[DRONES.index(drone)].dynamics.position[2])

    def displacement(self, drone: str, t0: float, t1: float) -> float:
        """The farthest the drone got, in the plane, from where it was at ``t0``."""
        pos, _ = self.truth(t0, t1).of(drone)
        return float(np.max(np.linalg.norm(pos[:, :2] - pos[0, :2], axis=1))) if len(pos) else float("nan")

    def mean_speed(self, drones: tuple[str, ...], t0: float, t1: float) -> float:
        truth = self.truth(t0, t1)
        speeds = [np.linalg.norm(truth.of(d)[1][:, :2], axis=1) for d in drones]
        return float(np.mean(np.concatenate(speeds))) if speeds and len(truth.t) else float("nan")

    def heard_states(self, drone: str, t0: float = -np.inf, t1: float = np.inf) -> list[tuple[float, DroneState]]:
        """(receipt time, state) of every state for ``drone`` that parsed, heard between ``t0`` and ``t1``:
        the drone's own and any that an outsider other than this session put on the key."""
        return [(t, self._state_decoder.decode(p)) for t, p in list(self.states[drone]) if t0 <= t <= t1]

    def published(self, drone: str, t0: float = -np.inf, t1: float = np.inf) -> list[DroneState]:
        """The drone's own states (not the attacker's) heard between ``t0`` and ``t1``."""
        return [s for _, s in self.heard_states(drone, t0, t1)]

    def latest(self, drone: str) -> tuple[float, DroneState] | None:
        states = self.states[drone]
        if not states:
            return None
        t, payload = states[-1]
        return t, self._state_decoder.decode(payload)

    def heard_globals(self, t0: float = -np.inf, t1: float = np.inf) -> list[tuple[float, Globals]]:
        """(receipt time, globals) of every globals that parsed, heard between ``t0`` and ``t1``."""
        return [(t, self._globals_decoder.decode(p)) for t, p in list(self.globals) if t0 <= t <= t1]

    def station_globals(self, t0: float = -np.inf, t1: float = np.inf) -> list[Globals]:
        """What the ground station published (never the attacker's) between ``t0`` and ``t1``."""
        return [g for _, g in self.heard_globals(t0, t1)]

    def latest_globals(self) -> Globals:
        return self._globals_decoder.decode(self.globals[-1][1])

    def station_tiles(self) -> list[Tile]:
        with self._lock:
            payloads = list(self.tiles.values())
        return [msgspec.msgpack.decode(p, type=Tile) for p in payloads]

    def record(self, query: str, *args: object) -> list[tuple]:
        """Rows of the ground station's mission record."""
        return record_rows(self.record_path, query, *args)

    def alive(self, name: str) -> bool:
        p = self.team.processes.get(name)
        return p is not None and p.poll() is None

    def log_tail(self, name: str, chars: int = 3000) -> str:
        path = self.workdir / f"{name}.log"
        return path.read_text(errors="replace")[-chars:] if path.exists() else f"(no {path})"

    # --- attacking it

    def publish(self, key: str, message: Message) -> bytes:
        payload = encode(message)
        self.sent.add(payload)
        self.session.put(key, payload)
        return payload

    def publish_state(self, state: DroneState) -> bytes:
        """``state`` on the key its id and position give it (its region's), as an attacker would put it."""
        return self.publish(self.tiling.state_key(self.keys, state.id, state.pos), state)

    def away_from_centre(self, p: np.ndarray, distance: float) -> np.ndarray:
        """The point ``distance`` from ``p`` on the side away from the field's centre."""
        d = p - self.centre
        n = float(np.linalg.norm(d))
        return p + distance * (d / n if n > 1e-6 else np.array([-1.0, 0.0]))

    # --- health

    def health(self, team: bool) -> str | None:
        """None when the mission is as the tests need it, else what is wrong."""
        dead = self.team.dead()
        if dead:
            return f"exited: {', '.join(dead)}"
        now = time.time()
        if not self.globals or now - self.globals[-1][0] > 1.0:
            return "no globals from the ground station within 1 s"
        if not team:
            return None
        for d in DRONES:
            last = self.latest(d)
            if last is None or now - last[0] > 1.0:
                return f"{d}: no state within 1 s"
            s = last[1]
            if s.fsm is not Fsm.AIRBORNE or self.altitude(d) < 1.0:
                return f"{d}: {s.fsm.value} at {self.altitude(d):.2f} m"
            if d == SURVEILLING:
                off, moved = float(np.linalg.norm(self.xy(d) - self.marker)), self.displacement(d, now - 2.0, now)
                if not (s.delta == 1 and off < 0.15 and moved < STEADY):
                    return f"{d}: not hovering over the marker yet (Δ = {s.delta}, {off:.2f} m off, {moved:.2f} m in 2 s)"
        return None

    def wait_healthy(self, team: bool, timeout: float) -> str | None:
        deadline = time.monotonic() + timeout
        while (problem := self.health(team)) is not None and time.monotonic() < deadline:
            if self.team.dead():
                return problem
            time.sleep(0.2)
        if problem is None:
            # steady for a moment: a fresh claim or take-off has settled
            time.sleep(1.0)
            problem = self.health(team)
        return problem


class Missions:
    """One mission shared by the module's tests; a new one only if an attack broke the last."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.current: Mission | None = None
        self.started = 0

    def ready(self, team: bool = True, *, fresh: bool = False) -> Mission:
        """The current mission once healthy, else (or when ``fresh``) a new one."""
        m = self.current
        if m is not None and not fresh and m.wait_healthy(team, timeout=20.0) is None:
            return m
        if m is not None:
            m.stop()
        self.started += 1
        m = self.current = Mission(self.root / f"mission-{self.started}").start()
        problem = m.wait_healthy(team, timeout=120.0)
        if problem is not None:
            logs = "\n".join(f"--- {n}\n{m.log_tail(n, 1500)}" for n in m.team.processes)
            raise RuntimeError(f"the mission never became ready: {problem}\n{logs}")
        return m

    def close(self) -> None:
        if self.current is not None:
            self.current.stop()
            self.current = None


class Checks:
    """Collects every failed expectation of a test, so that one run shows all of them."""

    def __init__(self) -> None:
        self.failed: list[str] = []

    def __call__(self, ok: bool, text: str) -> None:
        if not ok:
            self.failed.append(text)

    def done(self) -> None:
        assert not self.failed, "\n".join(self.failed)
