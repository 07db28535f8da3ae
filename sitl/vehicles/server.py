"""Many simulated vehicles in one process: one loop that reads every endpoint, flies, and reports.

Vehicle ``k`` (system id k+1) serves MAVLink on ``127.0.0.1:base_port + 10k`` (TCP), like
ArduPilot SITL instance ``-I k``; ``base_port=0`` lets the OS pick free ports (tests). ``links``
gives each vehicle the companion's URL instead (``link.open_endpoint``).

Two ways to run it:

* real time: ``with VehicleServer(...) as server:`` runs the loop in a thread at ``tick_hz``;
* lock step: ``server = VehicleServer(..., clock=LockStepClock())``, then ``server.advance(dt)``
  from the test; nothing happens between calls, so a run is reproducible for a seed.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from gammawatch.errors import ConfigError
from gammawatch.rate import RateLimiter

from . import ardupilot
from .clock import Clock, LockStepClock, RealTimeClock
from .layout import Layout
from .link import Endpoint, open_endpoint
from .mavlink_handler import handle
from .telemetry import BUILDERS
from .vehicle import Vehicle, VehicleConfig


@dataclass(frozen=True, slots=True)
class ServerConfig:
    base_port: int = ardupilot.SITL_BASE_PORT  # 0: any free port for each vehicle
    tick_hz: float = 100.0  # loop rate; bounds the fastest stream
    seed: int = 0
    links: tuple[str, ...] = ()  # one MAVSDK URL per vehicle; empty: TCP on base_port + 10k

    def __post_init__(self) -> None:
        if not (self.base_port == 0 or 1024 <= self.base_port <= 65535):
            raise ConfigError(f"base_port must be 0 (any free port) or 1024..65535, got {self.base_port}")
        if not self.tick_hz > 0:
            raise ConfigError(f"tick_hz must be positive, got {self.tick_hz}")


class VehicleServer:
    def __init__(
        self,
        layout: Layout,
        vehicle: VehicleConfig = VehicleConfig(),
        server: ServerConfig = ServerConfig(),
        clock: Clock | None = None,
    ) -> None:
        self.layout = layout
        self.config = server
        self.clock: Clock = clock or RealTimeClock()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        now = self.clock.now()
        streams = np.random.SeedSequence(server.seed).spawn(len(layout.pads))
        self.vehicles = [
            Vehicle(k, layout, vehicle, now, np.random.default_rng(streams[k])) for k in range(len(layout.pads))
        ]
        if server.links and len(server.links) != len(self.vehicles):
            raise ConfigError(f"{len(server.links)} links given for {len(self.vehicles)} vehicles")
        self.endpoints: list[Endpoint] = []
        try:
            for k, v in enumerate(self.vehicles):
                self.endpoints.append(open_endpoint(self._link(k), v.sysid))
        except OSError as error:
            self.close()
            raise ConfigError(f"cannot serve vehicle {len(self.endpoints)} on its port: {error}") from error
        self.limiter = RateLimiter(server.tick_hz, self.clock)

    def _link(self, k: int) -> str:
        if self.config.links:
            return self.config.links[k]
        port = ardupilot.sitl_port(k, self.config.base_port) if self.config.base_port else 0
        return ardupilot.connection_url(port)

    @property
    def urls(self) -> list[str]:
        """The MAVSDK connection URL of each vehicle, in instance order."""
        return [e.url for e in self.endpoints]

    def step(self) -> None:
        """One pass: read every link, act on it, move every vehicle to now, send what is due."""
        with self._lock:
            now = self.clock.now()
            for v, endpoint in zip(self.vehicles, self.endpoints, strict=True):
                for msg in endpoint.poll():
                    handle(v, msg, now)
                v.update(now)
                v.outbox.extend(BUILDERS[msg_id](v, now) for msg_id in v.streams.due(now))
                endpoint.send(v.outbox)
                v.outbox.clear()
                v.counters.bad_packets = endpoint.bad_packets
                v.counters.dropped_clients = endpoint.dropped_clients

    def push(self, k: int, offset: tuple[float, float]) -> None:
        """Displace vehicle ``k`` by ``offset`` (m, east and north) at once: a gust, or a GPS jump.

        The autopilot does not resist it (its position estimate moves with it); what brings the
        vehicle back is its companion's commands, as on a real one.
        """
        with self._lock:
            self.vehicles[k].dynamics.position[:2] += np.asarray(offset, dtype=float)

    def advance(self, dt: float, steps: int = 1) -> None:
        """Lock step only: move the clock on by ``dt`` and step, ``steps`` times."""
        if not isinstance(self.clock, LockStepClock):
            raise TypeError("advance() needs a LockStepClock; a real-time server runs on its own")
        for _ in range(steps):
            self.clock.advance(dt)
            self.step()

    def run(self) -> None:
        """Step at ``tick_hz`` until ``stop()``."""
        while not self._stop.is_set():
            self.step()
            self.limiter.sleep()

    @property
    def running(self) -> bool:
        """The real-time loop is up (False once stopped, or if it died of an error)."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> VehicleServer:
        if self._thread is None:
            self._thread = threading.Thread(target=self.run, name="sitl-vehicles", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def close(self) -> None:
        self.stop()
        for endpoint in self.endpoints:
            endpoint.close()

    def __enter__(self) -> VehicleServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
