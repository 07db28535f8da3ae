"""The ground-station service: receive drone states, integrate φ, publish, record, snapshot.

One asyncio loop at the integration rate does all the work that touches φ, so the state
needs no lock; Zenoh callbacks (other threads) only validate, record and hand the latest
drone states and the operator commands over under a lock. A drone's states are ordered by
the station's clock (``SenderOrder``), not by the seq and t the sender chose. Each tick:

1. advance φ to now under the coverage of the last tick (eq. 6, exact);
2. take the airborne drones' latest positions as the coverage from now on;
3. evaluate J, ∫_Q φ and J_ub, record the tick and publish the globals;
4. publish the tiles near the drones (local rate) and a share of the full map;
5. answer snapshot queries; write the on-disk snapshot when due.

No message ends the service: a record write that fails loses only its rows, which are
counted, logged and reported (``Globals.record_errors``); a tick that fails is logged and
counted, and the next one runs. A drone refused for its clock or its search parameters is
named in the log and the record, and its clock offset in ``Globals.skew``.

A drone outside Q (within ``field.outside_slack``, which the validator believes) is a breach:
it stays in the covering set and the record as before; the station logs when it goes out and
when it is back, records both (``breach`` table), counts them per drone (``Breaches``, also
in the record's ``counts`` events) and names it in ``Globals.outside`` while it is out. One
refused as beyond the slack is named in the log and the record.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from gammawatch.certificate import sweep_bound
from gammawatch.config import Deployment
from gammawatch.protocol import (
    Ack,
    Command,
    Custody,
    Detection,
    DroneState,
    Dropped,
    DropReason,
    Globals,
    Inbox,
    Keys,
    Kind,
    Partial,
    Quant,
    Tiling,
    Validator,
    Verb,
    encode,
    search_spec,
)
from gammawatch.protocol.messages import Rota
from gammawatch.protocol.session import companion_session, ground_session
from gammawatch.protocol.validation import MAX_CLOCK_SKEW
from gammawatch.rate import AsyncRateLimiter, Deadlines, Throttle

from . import snapshot
from .breaches import Breach, Breaches, distance_outside
from .certificate_watch import CertificateWatch, team_sums
from .integrator import DensityIntegrator
from .publisher import Publisher, field_spec, snapshot_message
from .record import MissionRecord
from .rota import RotaPlanner
from .shard import Parts, Region, Shard, band_areas, least

_log = logging.getLogger("ground_station")

WARN_EVERY = 10.0  # s: a warning that would repeat at the message rate is said once per this, per drone
SKEW_SHOWN = 5.0  # s: a drone stays in Globals.skew this long after its last state refused for skew
COUNTS_EVERY = 5.0  # s: the station's counts (drops, lost rows) go into the record this often, if they changed
PARTIAL_TICKS = 3  # a shard's partial counts this many ticks of its own time: then its band counts at its least
# queries for the latest states: those held for the next tick (beyond, the oldest go and their
# askers time out: a companion asks after a silent drone again every ASK_EVERY, after a region's
# drones once, as it begins to hear it, where the globals' silent list covers the fallen; a full
# FIFO would block Zenoh's thread, every client's routing with it), those answered per tick, and
# the replies after which a tick answers no further query: a flood waits its turn
STATE_QUERIES_HELD = 1024
STATE_QUERIES_PER_TICK = 256
STATE_REPLIES_PER_TICK = 512
SNAPSHOT_QUERIES_HELD = 16  # each is answered with the whole map: a late joiner's


class GroundStation:
    """Everything but the network session lives here, so it can be stepped in-process."""

    def __init__(self, cfg: Deployment, *, clock: Callable[[], float] = time.time, shard: Shard = Shard()) -> None:
        self.cfg, self.clock, self.shard = cfg, clock, shard
        self.field = cfg.field.grid()
        self.search = cfg.search.params()
        self.u_max = cfg.controller.qp().u_max
        self.keys = Keys(cfg.mission)
        self.tiling = Tiling(self.field, cfg.ground.tile_cells)
        # the band of Q this process integrates (all of it unsharded): ground_station.shard
        self.region = Region.of(shard, self.tiling)
        self.snapshot_path = shard.path(Path(cfg.ground.snapshot_path))
        self.band_areas = band_areas(shard.n, self.tiling)
        self._partials: dict[int, Partial] = {}  # elected: each other shard's newest, by its own t
        self._missing: set[int] = set()  # elected: the shards whose band counts at its least
        self._starts: dict[int, float] = {}  # elected: when each shard said its φ started
        # the elected shard's epoch, from its globals, that this shard's tiles carry (as a companion follows it)
        self.station = cfg.station_follow()
        self.limits = cfg.limits()
        self.inbox = Inbox(
            Validator(self.keys, self.tiling, self.limits, max_age=cfg.ground.max_age, clock=clock),
            on_drop=self.on_drop,
        )
        self.order = cfg.sender_order()
        self.quant = Quant(cfg.ground.tile_quant)
        # a shard other than 0 records its own band's ticks and what it heard, beside shard 0's record
        self.record = MissionRecord(shard.record(Path(cfg.ground.record_path)))
        self.gamma = self.search.gamma
        self.paused = False
        # J_ub of the last tick with a searching team: a level is checked against it while nobody
        # searches (a hand-over, every drone charging), as the operator's page last showed it;
        # the record's, after a restart
        self.last_J_ub = self.record.last_J_ub()
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[DroneState, float]] = {}
        self._latest_put: dict[str, tuple[tuple[int, int], str, bytes]] = {}  # drone → its latest state's region, key and payload, as put
        self.watch = CertificateWatch(margin=cfg.controller.certify_margin)  # whether the team certificate is in force
        self.breaches = Breaches(self.field)  # drones outside Q, from the states accepted
        self.rota = RotaPlanner.of(cfg) if cfg.rota.enabled else None
        self._rota_standing: set[tuple[str, str]] = set()  # the calls already recorded, while they stand
        self._skew: dict[str, tuple[float, float]] = {}  # drone → (receipt − t, wall time of the refusal)
        self._commands: deque[Command] = deque()
        self._warn_due = Throttle(WARN_EVERY)
        self.record_errors = 0  # rows the record lost
        self.failures: Counter[str] = Counter()  # ticks and snapshot writes that failed
        self.started, self.resumed = clock(), False
        self.integ, self.epoch = self._start_or_resume()
        self._flush()
        self.positions = np.zeros((0, 2))  # the coverage of the last tick
        self._full_cursor = 0
        self._counts_told: tuple[dict[str, int], int, dict[str, dict]] = ({}, 0, self.breaches.summary())
        self._writing: asyncio.Future | None = None

    # --- start, resume

    def _start_or_resume(self) -> tuple[DensityIntegrator, int]:
        now = self.clock()
        try:
            band = self.region.field
            snap = snapshot.read(self.snapshot_path, band.fingerprint(), band.shape)
        except snapshot.SnapshotError as exc:
            _log.error("%s: starting from φ₀ instead", exc)
            self.record.event(now, self.record.last_epoch(), "snapshot_unusable", str(exc))
            snap = None
        epoch = max(self.record.last_epoch(), snap.epoch if snap else 0) + 1
        if snap is None:
            integ = DensityIntegrator(self.field, self.search, self.cfg.ground.initial_phi, now, self.region.rows)
            self.record.event(now, epoch, "started", json.dumps({"initial_phi": self.cfg.ground.initial_phi}))
            _log.info("mission %s: epoch %d, fresh φ = %g", self.cfg.mission, epoch, self.cfg.ground.initial_phi)
        else:
            # the drones were unwatched as far as φ knows: it regrows over the downtime
            integ = DensityIntegrator(self.field, self.search, snap.phi, snap.t, self.region.rows)
            self.resumed = True
            integ.advance(max(now, snap.t))
            info = {"snapshot_t": snap.t, "snapshot_epoch": snap.epoch, "elapsed": now - snap.t}
            self.record.event(now, epoch, "resumed", json.dumps(info))
            _log.info("mission %s: epoch %d, resumed from the snapshot of %.3f s ago", self.cfg.mission, epoch, now - snap.t)
        return integ, epoch

    # --- what goes wrong is said, and the service goes on

    def _warn(self, key: tuple[str, str], text: str) -> None:
        """Log ``text`` and write it as an event of kind ``key[0]``, once per ``WARN_EVERY`` per key."""
        if self._warn_due(key):
            _log.warning(text)
            self.record.event(self.clock(), self.epoch, key[0], text)

    def _flush(self) -> None:
        """Write the queued rows; those lost are counted, logged and written as an event if they can be."""
        lost = self.record.flush()
        if not lost:
            return
        self.record_errors += len(lost)
        causes = Counter(f"{row.table}: {row.error}" for row in lost)
        text = f"a record write failed, {len(lost)} row(s) lost ({self.record_errors} since the start): " + "; ".join(
            f"{n} × {cause}" for cause, n in causes.items()
        )
        if self._warn_due(("record_error", "")):
            _log.error(text)
        self.record.event(self.clock(), self.epoch, "record_error", text)

    def _failed(self, what: str) -> None:
        """Count a failed ``what`` (inside an ``except``) and log it with its traceback, throttled."""
        self.failures[what] += 1
        if self._warn_due(("failed", what)):
            _log.exception("%s failed (%d so far); the service goes on", what, self.failures[what])

    # --- Zenoh callbacks (any thread): validated by the inbox before they get here

    def on_state(self, m: DroneState) -> Dropped | None:
        """Take a state as its drone's latest, unless it is not a plausible next one (then refused)."""
        refused = self.order.check(m.id, m.seq, m.t, m.pos, time.monotonic())
        if refused is not None:
            return refused  # neither coverage nor record; the inbox counts it
        recv, payload = self.clock(), encode(m)
        with self._lock:
            self._latest[m.id] = (m, recv)
            region = self.tiling.region_of(m.pos)
            self._latest_put[m.id] = (region, self.keys.state(m.id, region), payload)
        self.watch.state(m, recv)
        self.record.state(m, payload, recv)
        # the breaches are the elected shard's to count and say, as the record is
        if self.shard.elected and (breach := self.breaches.state(m.id, m.pos, recv)) is not None:
            self._breach(breach)
        return None

    def _breach(self, b: Breach) -> None:
        """Say and record a breach that starts or ends: once each, never throttled (``Breaches``
        makes one of a drone flickering across the line)."""
        self.record.breach(b, self.epoch)
        if b.back is None:
            _log.warning(
                "%s is outside Q at (%.2f, %.2f), %.2f m out (breach %d); still believed up to %g m out",
                b.drone, *b.pos, b.outside_m, b.count, self.limits.outside_slack,
            )
        else:
            _log.warning(
                "%s is back inside Q after %.2f s (breach %d, at most %.2f m out)",
                b.drone, b.duration, b.count, b.largest_m,
            )

    def on_drop(self, kind: Kind, dropped: Dropped) -> None:
        """Name a drone whose states are refused for its clock, its search parameters or a position beyond
        the outside slack."""
        drone = dropped.sender
        # only a listed drone is named: anyone may put a state on any key
        if kind is not Kind.STATE or drone not in self.limits.drones:
            return
        if dropped.reason in (DropReason.STALE, DropReason.FUTURE) and dropped.age is not None:
            with self._lock:
                self._skew[drone] = (dropped.age, self.clock())
            side = "behind" if dropped.age > 0 else "ahead of"
            self._warn(("clock_skew", drone), (
                f"{drone}'s states are refused as {dropped.reason.value}: receipt − t = {dropped.age:+.3f} s, "
                f"its clock {abs(dropped.age):.3f} s {side} the ground station's (or its states delayed)"
            ))
        elif dropped.reason is DropReason.OUTSIDE:
            self._warn(("outside", drone), (
                f"{drone}'s states are refused as outside Q by more than field.outside_slack = "
                f"{self.limits.outside_slack:g} m: {dropped.detail}"
            ))
        elif dropped.reason is DropReason.MISMATCH:
            self._warn(("mismatch", drone), (
                f"{drone}'s states are refused, {dropped.detail} (here: the ground station, there: {drone})"
            ))

    def on_detection(self, m: Detection) -> None:
        self.record.detection(m, encode(m), self.clock())

    def on_custody(self, m: Custody) -> None:
        self.record.custody(m, encode(m), self.clock())

    def on_ack(self, m: Ack) -> None:
        self.record.ack(m, encode(m), self.clock())

    def on_partial(self, m: Partial) -> Dropped | None:
        """Another shard's part of the globals (the elected shard sums them). One of another count
        of shards, or from itself, is refused, and so is one its band could not produce: a band
        of another area, more ∫φ than its area, a J below the least it can hold. The newest by
        its own time is kept."""
        if m.shards != self.shard.n or m.shard == self.shard.k:
            return Dropped(DropReason.MISMATCH, f"a partial of shard {m.shard}/{m.shards}, this is {self.shard}")
        area = self.band_areas[m.shard]
        if abs(m.area - area) > 1e-9 * area or m.phi_total > area * (1.0 + 1e-9) or m.J < least(area, self.search).J:
            return Dropped(DropReason.IMPLAUSIBLE, f"shard {m.shard}'s band (|Q_k| {area:.6g}) cannot give {m}")
        with self._lock:
            kept = self._partials.get(m.shard)
            if kept is None or m.t > kept.t:
                self._partials[m.shard] = m
        return None

    def on_globals(self, m: Globals) -> Dropped | None:
        """A shard other than 0 follows the elected shard's epoch, as a companion does: its tiles carry it."""
        return self.station.globals(m.epoch, time.monotonic())

    def on_command(self, m: Command) -> None:
        self.record.command(m, encode(m), self.clock())
        with self._lock:
            self._commands.append(m)

    # --- the tick

    def outside(self, now: float) -> dict[str, float]:
        """The drones whose latest state, heard within ``drone_timeout``, lies outside Q: how far (m)."""
        with self._lock:
            fresh = [m for m, recv in self._latest.values() if now - recv <= self.cfg.ground.drone_timeout]
        return {m.id: out for m in sorted(fresh, key=lambda m: m.id) if (out := distance_outside(self.field, m.pos)) > 0.0}

    def silent(self, now: float) -> list[str]:
        """The drones last heard in the air and not heard for ``drone_timeout`` since, by id."""
        with self._lock:
            return sorted(
                m.id for m, recv in self._latest.values()
                if now - recv > self.cfg.ground.drone_timeout and m.alt > self.cfg.companion.flying_altitude
            )

    def covering(self, now: float) -> list[DroneState]:
        """The latest states of the drones covering ground (airborne, heard from recently), by id."""
        with self._lock:
            fresh = [
                m for m, recv in self._latest.values()
                if m.fsm.covers and now - recv <= self.cfg.ground.drone_timeout
            ]
        return sorted(fresh, key=lambda m: m.id)

    def J_ub(self, n: int) -> float | None:
        """The sweep bound (docs/design.md §7) for ``n`` searching drones at the QP's speed limit u_max."""
        if n == 0 or self.u_max is None:
            return None
        s = self.search
        return sweep_bound(self.field.area, n, s.R, self.u_max, s.b, s.rates.growth)

    def _apply_commands(self, now: float, J_ub: float | None) -> None:
        with self._lock:
            commands, self._commands = list(self._commands), deque()
        for c in commands:
            if c.verb is Verb.SET_GAMMA:
                self._set_gamma(now, c, J_ub)
            elif c.verb in (Verb.PAUSE, Verb.RESUME):
                self.paused = c.verb is Verb.PAUSE
                self.record.event(now, self.epoch, c.verb.value, f"by {c.operator}")
            # LAND and RETURN_ALL are the companions' to carry out; the record has them

    def _set_gamma(self, now: float, c: Command, J_ub: float | None) -> None:
        gamma = c.gamma
        if gamma is None or not -self.limits.J <= gamma < 0:
            # below −J_bound no J can reach γ, and every companion would refuse the globals
            _log.warning("refused γ = %s from %s: γ must lie in [%.4g, 0)", gamma, c.operator, -self.limits.J)
            self.record.event(now, self.epoch, "refused", f"γ = {gamma} by {c.operator}")
            return
        above = J_ub is not None and gamma > J_ub
        if above and not c.force:
            # the searching team cannot hold it even sweeping perfectly: say so, unless told
            text = f"γ = {gamma:g} by {c.operator}: above J_ub = {J_ub:.3g}, what the searching team can hold"
            _log.warning("refused %s (force to set it)", text)
            self.record.event(now, self.epoch, "refused", text)
            return
        self.gamma = gamma
        text = f"γ = {gamma:g} by {c.operator}" + (f", above J_ub = {J_ub:.3g}: forced" if above else "")
        (_log.warning if above else _log.info)(text)
        self.record.event(now, self.epoch, "gamma", text)

    def parts(self, now: float) -> Parts:
        """J and ∫φ over Q: this band's, plus (elected) every other shard's latest partial heard
        at most ``PARTIAL_TICKS`` ticks old by its own t, or the least its band can hold (``shard.least``)."""
        own = Parts(self.integ.J(), self.integ.phi_total(), self.region.field.area)
        if not self.shard.elected or self.shard.n == 1:
            return own
        with self._lock:
            heard = dict(self._partials)
        total, missing = own, set()
        for k in range(self.shard.n):
            if k == self.shard.k:
                continue
            part = heard.get(k)
            # by its own time: a partial the validator let in up to max_age old had counted
            # for max_age more after it came, a drone crossing bands counted in both
            if part is not None and -MAX_CLOCK_SKEW <= now - part.t <= PARTIAL_TICKS / self.cfg.ground.integration_rate:
                total += Parts.of(part)
                self._said_start(k, part, now)
            else:
                total += least(self.band_areas[k], self.search)
                missing.add(k)
        for k in sorted(missing ^ self._missing):
            text = f"shard {k}/{self.shard.n} " + ("silent: its band counts at its least J" if k in missing else "heard again")
            (_log.warning if k in missing else _log.info)(text)
            self.record.event(now, self.epoch, "shard", text)
        self._missing = missing
        return total

    def _said_start(self, k: int, part: Partial, now: float) -> None:
        """Log and record, once, when shard ``k`` started its φ and whether from its band's snapshot."""
        if self._starts.get(k) == part.since:
            return
        self._starts[k] = part.since
        text = f"shard {k}/{self.shard.n} " + (
            "resumed its band from its snapshot" if part.resumed
            else f"started its band afresh at φ₀ = {self.cfg.ground.initial_phi:g} (no snapshot of it)"
        )
        _log.info(text)
        self.record.event(now, self.epoch, "shard", text)

    def step(self, now: float) -> Globals:
        """One integration tick at wall-clock time ``now``; returns the globals to publish."""
        self.integ.advance(max(now, self.integ.t))
        covering = self.covering(now)  # one reading of the states for φ, the sums and the record
        ids = [m.id for m in covering]
        positions = np.array([m.pos for m in covering], dtype=float).reshape(-1, 2)
        self.integ.cover(self.region.reaching(positions, self.search.R))
        self.positions = positions
        sum_xi, sum_a2, seekers = team_sums(covering)
        parts = self.parts(now)
        J, phi_total, J_ub = parts.J, parts.phi_total, self.J_ub(len(seekers))
        self.last_J_ub = J_ub if J_ub is not None else self.last_J_ub
        self._apply_commands(now, self.last_J_ub)
        in_force = self.watch.update(now, seekers, J, self.gamma)
        over = J_ub is not None and self.gamma > J_ub
        self.record.tick(
            self.integ.t, self.epoch, ids, positions, J, self.gamma, J_ub, phi_total, seekers, in_force, over,
        )
        roster = self.limits.roster
        return Globals(
            field=self.field.fingerprint(), t=self.integ.t, epoch=self.epoch, n=len(ids),
            roster=roster.digest, airborne=roster.bits(ids), phi_total=phi_total, area=self.field.area, J=J, gamma=self.gamma,
            J_ub=J_ub, field_spec=field_spec(self.cfg), search=search_spec(self.search, self.gamma),
            tile_cells=self.tiling.cells, paused=self.paused, drops=self.inbox.counter.as_dict(),
            record_errors=self.record_errors, skew=self.skew(now), sum_xi=sum_xi, sum_a2=sum_a2,
            searching=roster.bits(seekers), in_force=in_force, over_subscribed=over, outside=self.outside(now),
            silent=self.silent(now),
        )

    def partial(self) -> Partial | None:
        """This shard's part of the globals, for the elected shard; None until that one is heard."""
        epoch = self.station.epoch
        if epoch is None:
            return None
        return Partial(
            field=self.field.fingerprint(), t=self.integ.t, epoch=epoch, shard=self.shard.k, shards=self.shard.n,
            J=self.integ.J(), phi_total=self.integ.phi_total(), area=self.region.field.area,
            since=self.started, resumed=self.resumed,
        )

    def tile_epoch(self) -> int | None:
        """The epoch this process's tiles carry: its own, or the elected shard's it follows."""
        return self.epoch if self.shard.elected else self.station.epoch

    def rota_calls(self, now: float) -> Rota | None:
        """The charging rota's calls from every fresh drone's latest state (None with no rota)."""
        if self.rota is None:
            return None
        with self._lock:
            team = [m for m, recv in self._latest.values() if now - recv <= self.cfg.ground.drone_timeout]
        calls = self.rota.calls(now, team)
        # a call stands, and is sent, every tick until its drone acts on it: it is recorded once,
        # when made (a drone that could not act filled the record with 20 events a second)
        standing = {(d, verb) for verb, ids in (("take_off", calls.take_off), ("go_home", calls.go_home)) for d in ids}
        for d, verb in sorted(standing - self._rota_standing):
            self.record.event(now, self.epoch, "rota", f"{d} {verb}")
        self._rota_standing = standing
        return Rota(
            field=self.field.fingerprint(), t=now, epoch=self.epoch, take_off=calls.take_off, go_home=calls.go_home,
        )

    def skew(self, now: float) -> dict[str, float]:
        """receipt − t of each drone refused for its clock in the last ``SKEW_SHOWN`` seconds."""
        with self._lock:
            return {d: age for d, (age, when) in self._skew.items() if now - when <= SKEW_SHOWN}

    def local_tiles(self) -> set[tuple[int, int]]:
        radius = self.tiling.local_radius(self.search.R, self.cfg.ground.tile_margin)
        return {t for t in self.tiling.near_any(self.positions, radius) if self.region.owns(t)}

    def full_map_share(self) -> list[tuple[int, int]]:
        """The next tiles of a round robin that sends the whole map (of this band) at the full-map rate."""
        tiles = self.region.tiles()
        per_tick = math.ceil(len(tiles) * self.cfg.ground.full_map_rate / self.cfg.ground.integration_rate)
        share = [tiles[(self._full_cursor + i) % len(tiles)] for i in range(min(per_tick, len(tiles)))]
        self._full_cursor = (self._full_cursor + per_tick) % len(tiles)
        return share

    def _write_snapshot(self, integ: DensityIntegrator) -> None:
        snap = snapshot.PhiSnapshot(t=integ.t, epoch=self.epoch, field_hash=self.region.field.fingerprint(), phi=integ.phi())
        try:
            snapshot.write(self.snapshot_path, snap)
        except Exception:  # a full disk: the previous snapshot stays whole, φ goes on in memory
            self._failed("the snapshot write")

    def counts(self) -> dict:
        """The station's drops per reason (and accepted), the record's lost rows and the breaches
        per drone (count, seconds outside, largest distance outside), so far."""
        return {"drops": self.inbox.counter.as_dict(), "record_errors": self.record_errors} | self.breaches.summary()

    def record_counts(self) -> None:
        """``counts`` into the record as a ``counts`` event when a drop, a lost row or a breach was added.

        The mission figures read them there while the station runs, and after a crash that
        left no ``stopped`` event.
        """
        counts = self.counts()
        # the breaches' seconds change while a drone is outside: an event at most every COUNTS_EVERY
        breaches = {k: counts[k] for k in ("breaches", "outside_s", "max_outside_m")}
        news = ({k: v for k, v in counts["drops"].items() if k != "accepted"}, self.record_errors, breaches)
        if news != self._counts_told:  # not every accepted message: only what went wrong
            self._counts_told = news
            self.record.event(self.clock(), self.epoch, "counts", json.dumps(counts))

    # --- the service

    async def run(self, stop: asyncio.Event) -> None:
        """Serve until ``stop`` is set; then write a last snapshot and close everything."""
        g, shard = self.cfg.ground, self.shard
        # the elected shard listens (and routes) as the single station does; the others connect to it
        session = ground_session(self.cfg.zenoh) if shard.elected else companion_session(self.cfg.zenoh)
        heard: list[tuple[str, Kind, Callable[[Any], Dropped | None]]] = [
            (key, Kind.STATE, self.on_state) for key in self.states_heard()
        ]
        if shard.elected:
            heard.append((self.keys.detections, Kind.DETECTION, self.on_detection))
            heard.append((self.keys.custodies, Kind.CUSTODY, self.on_custody))
            heard.append((self.keys.commands, Kind.COMMAND, self.on_command))
            heard.append((self.keys.acks, Kind.ACK, self.on_ack))
            if shard.n > 1:
                heard.append((self.keys.partials, Kind.PARTIAL, self.on_partial))
        else:
            heard.append((self.keys.globals, Kind.GLOBALS, self.on_globals))
        subscribers = [session.declare_subscriber(key, self.inbox.callback(kind, handler)) for key, kind, handler in heard]
        # a shard holds a band, not the map a snapshot reply promises: late joiners fill from tiles
        queries = session.declare_queryable(self.keys.snapshot, zenoh.handlers.RingChannel(SNAPSHOT_QUERIES_HELD)) if shard.n == 1 else None
        # the elected shard hears every drone: it answers for the latest state of each (docs/design.md §9)
        state_queries = (
            session.declare_queryable(self.keys.states, zenoh.handlers.RingChannel(STATE_QUERIES_HELD)) if shard.elected else None
        )
        publisher = Publisher(session, self.keys, self.tiling, self.quant, self.region if shard.n > 1 else None)
        limiter = AsyncRateLimiter(g.integration_rate, "ground integration")
        now = time.monotonic()
        # each first due now (a deadline one period back), then once a period
        due = {
            name: Deadlines(period, now - period)
            for name, period in (("local", 1.0 / g.local_rate), ("snapshot", g.snapshot_period), ("counts", COUNTS_EVERY))
        }
        where = ", ".join(self.cfg.zenoh.listen)
        if shard.n == 1:
            _log.info("serving %s on %s", self.keys.prefix, where)
        else:
            _log.info(
                "serving %s as shard %s (tile rows %d..%d of %d)%s %s", self.keys.prefix, shard,
                self.region.ty0, self.region.ty1 - 1, self.tiling.shape[0], ", listening on" if shard.elected else ", connected to", where,
            )
        try:
            while not stop.is_set():
                try:
                    self._serve_tick(publisher, queries, due)
                    if state_queries is not None:
                        self._answer_states(state_queries)
                except Exception:
                    self._failed("a tick")
                await limiter.sleep()
        finally:
            if self._writing is not None:
                await self._writing
            self._write_snapshot(self.integ)
            totals = self.counts() | {"bytes_sent": publisher.bytes_sent, "failures": dict(self.failures)}
            self.record.event(self.clock(), self.epoch, "stopped", json.dumps(totals))
            self._flush()
            self.record.close()
            for sub in subscribers:
                sub.undeclare()
            for queryable in (queries, state_queries):
                if queryable is not None:
                    queryable.undeclare()
            session.close()
            _log.info("stopped; %s", totals)

    def _serve_tick(self, publisher: Publisher, queries, due: dict[str, Deadlines]) -> None:
        if self.shard.elected:
            publisher.globals(self.step(self.clock()))
            if (calls := self.rota_calls(self.clock())) is not None:
                publisher.rota(calls)
        else:
            self.step(self.clock())
            if (part := self.partial()) is not None:
                publisher.partial(part)
        now = time.monotonic()
        epoch = self.tile_epoch()
        if epoch is not None:  # a shard that has not heard the elected one yet: its tiles would be refused
            if due["local"].due(now):
                publisher.tiles(self.integ, sorted(self.local_tiles()), epoch)
            publisher.tiles(self.integ, self.full_map_share(), epoch)
        if queries is not None:
            self._answer(queries)
        if due["counts"].due(now):
            self.record_counts()
        self._flush()  # before the snapshot: the record never lags what φ holds
        if due["snapshot"].due(now) and (self._writing is None or self._writing.done()):
            # φ is materialised (O(field)) in the writer thread, from a copy of the state
            self._writing = asyncio.ensure_future(asyncio.to_thread(self._write_snapshot, self.integ.copy()))

    def states_heard(self) -> list[str]:
        """The state keys this process subscribes to: every drone's for the elected shard (its
        record, rota and breaches are the whole team's), else the rows of regions whose drones
        may reach its band or the tiles it sends near them (``Region.heard_rows``)."""
        if self.shard.elected:
            return [self.keys.states]
        radius = self.tiling.local_radius(self.search.R, self.cfg.ground.tile_margin)
        return [self.keys.states_in_row(ty) for ty in self.region.heard_rows(radius)]

    def _answer_states(self, queries) -> None:
        """Reply to pending queries for drone states with the latest state of the drone, or of
        every drone in the region, they ask after: a companion that begins to hear a region
        learns who was last heard there, a drone fallen silent included (Zenoh keeps nothing put
        before a subscriber existed), and where a neighbour gone quiet was last heard.

        Only a companion's two questions are answered (``Keys.state_query``): a query for every
        drone's states at once would be a thousand replies for one. A tick answers at most
        ``STATE_QUERIES_PER_TICK`` queries, and none after ``STATE_REPLIES_PER_TICK`` replies (the
        last may add a region's drones), each query looked up, not matched against every drone."""
        replies, answered = 0, 0
        by_region: dict[tuple[int, int], list[tuple[tuple[int, int], str, bytes]]] | None = None
        latest: dict[str, tuple[tuple[int, int], str, bytes]] = {}
        while answered < STATE_QUERIES_PER_TICK and replies < STATE_REPLIES_PER_TICK:
            if (query := queries.try_recv()) is None:
                return
            answered += 1
            if (asked := self.keys.state_query(str(query.key_expr))) is None:
                continue  # unanswered: its asker times out
            if by_region is None:  # once a tick, if anything is asked
                with self._lock:
                    latest = dict(self._latest_put)
                by_region = {}
                for put in latest.values():
                    by_region.setdefault(put[0], []).append(put)
            drone, region = asked
            one = None if drone is None else latest.get(drone)
            found = by_region.get(region, []) if region is not None else [one] if one is not None else []
            for _, key, payload in found:
                if query.key_expr.intersects(key):  # what Zenoh would refuse is never sent
                    query.reply(key, payload)
            replies += len(found)

    def _answer(self, queries) -> None:
        """Reply to every pending ``phi/snapshot`` query with the map as it is now."""
        payload = None
        while (query := queries.try_recv()) is not None:
            payload = payload or encode(snapshot_message(self.integ, self.epoch, self.quant))
            query.reply(self.keys.snapshot, payload)
