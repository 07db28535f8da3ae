"""The ground-station service: receive drone states, integrate φ, publish, record, snapshot.

One asyncio loop at the integration rate does all the work that touches φ, so the state
needs no lock; Zenoh callbacks (other threads) only validate, record and hand the latest
drone states and the operator commands over under a lock. Each tick:

1. advance φ to now under the coverage of the last tick (eq. 6, exact);
2. take the airborne drones' latest positions as the coverage from now on;
3. evaluate J, ∫_Q φ and J_ub, record the tick and publish the globals;
4. publish the tiles near the drones (local rate) and a share of the full map;
5. answer snapshot queries; write the on-disk snapshot when due.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from gammawatch.certificate import sweep_bound
from gammawatch.config import Deployment
from gammawatch.protocol import (
    Command, Custody, Detection, DroneState, Globals, Inbox, Keys, Kind, Quant, Tiling, Validator,
    Verb, encode,
)
from gammawatch.protocol.session import ground_session
from gammawatch.rate import AsyncRateLimiter

from . import snapshot
from .integrator import DensityIntegrator
from .publisher import Publisher, field_spec, local_tiles, search_spec, snapshot_message
from .record import MissionRecord

_log = logging.getLogger("ground_station")


class _Every:
    """Due once per ``period`` on absolute deadlines within a faster loop."""

    def __init__(self, period: float, now: float) -> None:
        self.period, self._next = period, now

    def due(self, now: float) -> bool:
        if now < self._next:
            return False
        # whole missed periods are skipped, not fired in a burst
        self._next += self.period * (math.floor((now - self._next) / self.period) + 1)
        return True


class GroundStation:
    """Everything but the network session lives here, so it can be stepped in-process."""

    def __init__(self, cfg: Deployment, *, clock: Callable[[], float] = time.time) -> None:
        self.cfg, self.clock = cfg, clock
        self.field = cfg.field.grid()
        self.search = cfg.search.params()
        self.u_max = cfg.controller.qp().u_max
        self.keys = Keys(cfg.mission)
        self.tiling = Tiling(self.field, cfg.ground.tile_cells)
        self.inbox = Inbox(Validator(
            self.keys, self.tiling, max_age=cfg.ground.max_age, drones=[d.id for d in cfg.drones], clock=clock,
        ))
        self.quant = Quant(cfg.ground.tile_quant)
        self.record = MissionRecord(cfg.ground.record_path)
        self.gamma = self.search.gamma
        self.paused = False
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[DroneState, float]] = {}
        self._commands: deque[Command] = deque()
        self.integ, self.epoch = self._start_or_resume()
        self.positions = np.zeros((0, 2))  # the coverage of the last tick
        self._full_cursor = 0

    # --- start, resume

    def _start_or_resume(self) -> tuple[DensityIntegrator, int]:
        now = self.clock()
        try:
            snap = snapshot.read(self.cfg.ground.snapshot_path, self.field.fingerprint(), self.field.shape)
        except snapshot.SnapshotError as exc:
            _log.error("%s: starting from φ₀ instead", exc)
            self.record.event(now, self.record.last_epoch(), "snapshot_unusable", str(exc))
            snap = None
        epoch = max(self.record.last_epoch(), snap.epoch if snap else 0) + 1
        if snap is None:
            integ = DensityIntegrator(self.field, self.search, self.cfg.ground.initial_phi, now)
            self.record.event(now, epoch, "started", json.dumps({"initial_phi": self.cfg.ground.initial_phi}))
            _log.info("mission %s: epoch %d, fresh φ = %g", self.cfg.mission, epoch, self.cfg.ground.initial_phi)
        else:
            # the drones were unwatched as far as φ knows: it regrows over the downtime
            integ = DensityIntegrator(self.field, self.search, snap.phi, snap.t)
            integ.advance(max(now, snap.t))
            info = {"snapshot_t": snap.t, "snapshot_epoch": snap.epoch, "elapsed": now - snap.t}
            self.record.event(now, epoch, "resumed", json.dumps(info))
            _log.info("mission %s: epoch %d, resumed from the snapshot of %.3f s ago", self.cfg.mission, epoch, now - snap.t)
        self.record.flush()
        return integ, epoch

    # --- Zenoh callbacks (any thread): validated by the inbox before they get here

    def on_state(self, m: DroneState) -> None:
        recv = self.clock()
        with self._lock:
            self._latest[m.id] = (m, recv)
        self.record.state(m, encode(m), recv)

    def on_detection(self, m: Detection) -> None:
        self.record.detection(m, encode(m), self.clock())

    def on_custody(self, m: Custody) -> None:
        self.record.custody(m, encode(m), self.clock())

    def on_command(self, m: Command) -> None:
        self.record.command(m, encode(m), self.clock())
        with self._lock:
            self._commands.append(m)

    # --- the tick

    def airborne(self, now: float) -> tuple[list[str], np.ndarray]:
        """Ids and positions of the drones covering ground: airborne, heard from recently."""
        with self._lock:
            fresh = [
                m for m, recv in self._latest.values()
                if m.fsm.covers and now - recv <= self.cfg.ground.drone_timeout
            ]
        fresh.sort(key=lambda m: m.id)
        return [m.id for m in fresh], np.array([m.pos for m in fresh], dtype=float).reshape(-1, 2)

    def J_ub(self, n: int) -> float | None:
        """SPEC §3.6 for the live team; the box |u_x|, |u_y| ≤ u_max allows speeds up to √2 u_max."""
        if n == 0 or self.u_max is None:
            return None
        s = self.search
        return sweep_bound(self.field.area, n, s.R, math.sqrt(2.0) * self.u_max, s.b, s.rates.growth)

    def _apply_commands(self, now: float, J_ub: float | None) -> None:
        with self._lock:
            commands, self._commands = list(self._commands), deque()
        for c in commands:
            if c.verb is Verb.SET_GAMMA and (c.gamma is None or c.gamma >= 0):
                _log.warning("refused γ = %s from %s: γ must be negative", c.gamma, c.operator)
                self.record.event(now, self.epoch, "refused", f"γ = {c.gamma} by {c.operator}")
            elif c.verb is Verb.SET_GAMMA:
                self.gamma = c.gamma
                warn = J_ub is not None and c.gamma > J_ub
                text = f"γ = {c.gamma:g} by {c.operator}" + (f", above J_ub = {J_ub:.3g}: cannot be held" if warn else "")
                (_log.warning if warn else _log.info)(text)
                self.record.event(now, self.epoch, "gamma", text)
            elif c.verb in (Verb.PAUSE, Verb.RESUME):
                self.paused = c.verb is Verb.PAUSE
                self.record.event(now, self.epoch, c.verb.value, f"by {c.operator}")
            # LAND and RETURN_ALL are the companions' to carry out; the record has them

    def step(self, now: float) -> Globals:
        """One integration tick at wall-clock time ``now``; returns the globals to publish."""
        self.integ.advance(max(now, self.integ.t))
        ids, positions = self.airborne(now)
        self.integ.cover(positions)
        self.positions = positions
        J, phi_total, J_ub = self.integ.J(), self.integ.phi_total(), self.J_ub(len(ids))
        sum_xi, sum_a2 = self.team_sums(ids)
        self._apply_commands(now, J_ub)
        self.record.tick(self.integ.t, self.epoch, ids, positions, J, self.gamma, J_ub, phi_total)
        return Globals(
            field=self.field.fingerprint(), t=self.integ.t, epoch=self.epoch, n=len(ids),
            airborne=ids, phi_total=phi_total, area=self.field.area, J=J, gamma=self.gamma,
            J_ub=J_ub, field_spec=field_spec(self.cfg), search=search_spec(self.cfg, self.gamma),
            tile_cells=self.tiling.cells, paused=self.paused, drops=self.inbox.counter.as_dict(),
            sum_xi=sum_xi, sum_a2=sum_a2,
        )

    def team_sums(self, ids: list[str]) -> tuple[float | None, float | None]:
        """Σ ξ_j and Σ ‖∂J/∂p_j‖² over the airborne drones' latest states (controller.team_share)."""
        if not ids:
            return None, None
        with self._lock:
            latest = [self._latest[i][0] for i in ids if i in self._latest]
        return sum(m.xi for m in latest), sum(m.a2 for m in latest)

    def local_tiles(self) -> set[tuple[int, int]]:
        radius = self.tiling.local_radius(self.search.R, self.cfg.ground.tile_margin)
        return local_tiles(self.tiling, self.positions, radius)

    def full_map_share(self) -> list[tuple[int, int]]:
        """The next tiles of a round robin that sends the whole map at the full-map rate."""
        tiles = self.tiling.all()
        per_tick = math.ceil(len(tiles) * self.cfg.ground.full_map_rate / self.cfg.ground.integration_rate)
        share = [tiles[(self._full_cursor + i) % len(tiles)] for i in range(min(per_tick, len(tiles)))]
        self._full_cursor = (self._full_cursor + per_tick) % len(tiles)
        return share

    def _write_snapshot(self, integ: DensityIntegrator) -> None:
        snap = snapshot.PhiSnapshot(t=integ.t, epoch=self.epoch, field_hash=self.field.fingerprint(), phi=integ.phi())
        snapshot.write(self.cfg.ground.snapshot_path, snap)

    # --- the service

    async def run(self, stop: asyncio.Event) -> None:
        """Serve until ``stop`` is set; then write a last snapshot and close everything."""
        g = self.cfg.ground
        session = ground_session(self.cfg.zenoh)
        subscribers = [
            session.declare_subscriber(self.keys.states, self.inbox.callback(Kind.STATE, self.on_state)),
            session.declare_subscriber(self.keys.detections, self.inbox.callback(Kind.DETECTION, self.on_detection)),
            session.declare_subscriber(self.keys.custodies, self.inbox.callback(Kind.CUSTODY, self.on_custody)),
            session.declare_subscriber(self.keys.commands, self.inbox.callback(Kind.COMMAND, self.on_command)),
        ]
        queries = session.declare_queryable(self.keys.snapshot)
        publisher = Publisher(session, self.keys, self.tiling, self.quant)
        limiter = AsyncRateLimiter(g.integration_rate, "ground integration")
        now = time.monotonic()
        local, snap_due = _Every(1.0 / g.local_rate, now), _Every(g.snapshot_period, now)
        writing: asyncio.Future | None = None
        _log.info("serving %s on %s", self.keys.prefix, ", ".join(self.cfg.zenoh.listen))
        try:
            while not stop.is_set():
                publisher.globals(self.step(self.clock()))
                now = time.monotonic()
                if local.due(now):
                    publisher.tiles(self.integ, sorted(self.local_tiles()), self.epoch)
                publisher.tiles(self.integ, self.full_map_share(), self.epoch)
                self._answer(queries)
                self.record.flush()  # before the snapshot: the record never lags what φ holds
                if snap_due.due(now) and (writing is None or writing.done()):
                    # φ is materialised (O(field)) in the writer thread, from a copy of the state
                    writing = asyncio.ensure_future(asyncio.to_thread(self._write_snapshot, self.integ.copy()))
                await limiter.sleep()
        finally:
            if writing is not None:
                await writing
            self._write_snapshot(self.integ)
            totals = {"drops": self.inbox.counter.as_dict(), "bytes_sent": publisher.bytes_sent}
            self.record.event(self.clock(), self.epoch, "stopped", json.dumps(totals))
            self.record.close()
            for sub in subscribers:
                sub.undeclare()
            queries.undeclare()
            session.close()
            _log.info("stopped; %s", totals)

    def _answer(self, queries) -> None:
        """Reply to every pending ``phi/snapshot`` query with the map as it is now."""
        payload = None
        while (query := queries.try_recv()) is not None:
            payload = payload or encode(snapshot_message(self.integ, self.epoch, self.quant))
            query.reply(self.keys.snapshot, payload)
