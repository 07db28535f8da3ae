"""One drone's companion: the fixed-rate loop that ties the autopilot, Zenoh and the QP together.

Each tick (default 20 Hz, on absolute deadlines): read the vehicle's latest telemetry,
advance Algorithm 1 (``mission``), fly what the state asks for — the QP of eq. 17 while
searching, the way home while returning, zero while holding, nothing while someone else
flies — and publish this drone's state. Zenoh callbacks run on other threads and only
validate and store; the loop never waits on the network.

What a message may change is bounded here too: neighbours only as their senders' plausible
next states (``SenderOrder``), globals and tiles only from the ground station followed
(``StationFollow``) and tiles only as eq. 6 could have changed them (``LocalPhi``).
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Literal, Protocol

import numpy as np
import zenoh

from gammawatch.config import Deployment
from gammawatch.controller import CbfQp
from gammawatch.field import Window
from gammawatch.protocol import (
    Ack,
    Certificate,
    Command,
    DroneState,
    Dropped,
    DropReason,
    Fsm,
    Globals,
    Inbox,
    Keys,
    Kind,
    PhiPatch,
    Refusal,
    Tiling,
    Validator,
    Verb,
    encode,
    search_spec,
)
from gammawatch.protocol.messages import Rota
from gammawatch.protocol.session import companion_session
from gammawatch.rate import AsyncRateLimiter, AsyncTrigger, Throttle
from gammawatch.response import ResponseEstimator, VelocityError, flown_against

from .autopilots import LastLine
from .control import SearchGlobals, Situation, Step, control_step
from .energy import DrainEstimator, energy, gauge_step
from .hearing import Hearing, StatePublisher
from .link import Link
from .local_phi import LocalPhi
from .mission import Action, Orders, Rules, Seen, State, advance, land, obey
from .neighbours import Neighbours, avoided
from .telemetry import Intake, TelemetryLimits

_log = logging.getLogger("companion")

# the autopilot's fence lies this far beyond what the team believes (Q and field.outside_slack),
# and its ceiling this far above the mission altitude: it catches a runaway, not a breach
LAST_LINE_MARGIN_M = 0.5
# the autopilot's low-battery failsafe lies below E_min by this many landings' drain (a landing
# takes half of rota.turnaround_s), and never below these shares of the pack: PX4's lowest
# BAT_LOW_THR, and a critical level above its emergency one (5 %)
LAST_LINE_LANDINGS = 1.5
LAST_LINE_LOW, LAST_LINE_CRITICAL = 0.12, 0.06
# the pose-triggered step's watchdog fires this many periods of control_rate after the last step
WATCHDOG_PERIODS = 1.5
# s a companion keeps saying one cause of its station's globals refused before it says another
REFUSAL_HOLD_S = 10.0


class Watcher(Protocol):
    """Object detection and custody: tells the loop which object, if any, this drone surveils."""

    def start(self, session) -> None: ...

    def target(
        self, now: float, p: np.ndarray, alt: float, fsm: Fsm, heading: float = 0.0, *, h_chg: float | None = None,
    ) -> np.ndarray | None:
        """p_o while this drone holds an object (Δ = 1), else None; called every tick with the
        vehicle's heading (deg from north, NaN unknown) and its last step's h_chg (eq. 10), by
        which it hands its object over before its energy row calls it home."""

    def drops(self) -> dict[str, int]:
        """The messages it dropped so far, per ``DropReason`` value."""

    def close(self) -> None: ...


class Companion:
    def __init__(
        self, cfg: Deployment, drone_id: str, *, wall: Callable[[], float] = time.time,
        watcher: Watcher | None = None,
    ) -> None:
        drones = {d.id: d for d in cfg.drones}
        if drone_id not in drones:
            raise KeyError(f"drone {drone_id!r} is not in the config (drones: {', '.join(drones)})")
        self.cfg, self.me, self.wall = cfg, drones[drone_id], wall
        self.field = cfg.field.grid()
        self.search = cfg.search.params()
        self.qp = CbfQp(cfg.controller.qp())
        self.keys = Keys(cfg.mission)
        self.tiling = Tiling(self.field, cfg.ground.tile_cells)
        limits = cfg.limits()
        self.roster = limits.roster
        self.inbox = Inbox(
            Validator(self.keys, self.tiling, limits, max_age=cfg.ground.max_age, clock=wall),
            on_drop=self.on_drop,
        )
        self.local = LocalPhi(self.tiling, self.search.rates)
        self.station = cfg.station_follow()
        order = cfg.sender_order()
        self.pad = np.array(self.me.pad, dtype=float)
        self.pads = {d.id: np.array(d.pad, dtype=float) for d in cfg.drones}
        self.neighbours = Neighbours(
            drone_id, self.search.R, cfg.ground.drone_timeout, order, flying_altitude=cfg.companion.flying_altitude,
            # its last setpoint may follow its last state by a control period
            coast_s=cfg.companion.setpoint_timeout + 1.0 / cfg.companion.control_rate, pads=self.pads, h_chg=self.qp.params.h_chg,
            failing_below=-gauge_step(cfg.companion.E_full), region_of=self.tiling.region_of,
        )
        # the paper's communication range 2R, and the travel the tiles allow for (docs/design.md §9)
        self.hearing = Hearing(
            self.keys, self.tiling, self.inbox, self.neighbours, 2.0 * self.search.R + cfg.ground.tile_margin,
            self.on_state, self.on_history_state,
        )
        self.rules = Rules.of(cfg)
        self.drain = DrainEstimator(cfg.controller.K_chg)
        r, u_max = cfg.companion.response, cfg.controller.u_max
        self.responder = ResponseEstimator(
            r.tau, u_max=u_max if u_max is not None else cfg.ground.max_speed, tau_min=r.tau_min, tau_max=r.tau_max,
            prior_weight_s=r.prior_weight_s, memory_s=r.memory_s, max_overshoot=r.max_overshoot,
            period=1.0 / cfg.companion.control_rate, prior_overshoot=r.overshoot,
        )
        self.velocity_error = VelocityError(r.velocity_error_window_s, r.max_velocity_error, r.velocity_error_hold_s)
        self._flown: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, setpoint sent, v measured then)
        self._correction = np.zeros(2)  # flown against the velocity estimate's bias since then (§6)
        self.state = State()
        self.globals: Globals | None = None
        self.globals_heard = -math.inf  # monotonic
        self.rota: Rota | None = None  # the followed station's latest charging rota
        self.rota_heard = -math.inf  # monotonic
        self.tiles_ok = -math.inf  # monotonic time φ around the drone was last complete and fresh
        self.seq = 0
        self.last_step: Step | None = None
        self._busy: asyncio.Task | None = None  # a one-shot command in flight (take-off can take long)
        self._queued: Action | None = None  # asked for while another ran: runs next (the latest wins)
        self._failed: tuple[Action, str] | None = None  # refused since the last tick: for Algorithm 1
        self._say = Throttle(10.0)  # per kind of warning: "skew", "mismatch <message kind>"
        # (why, monotonic time since that is said, of the latest) of the globals refused for this
        # clock (stale or future) or as another deployment's: the station is there, and Algorithm 1
        # names the cause where it would say "no ground station"
        self._refused: tuple[Refusal, float, float] | None = None
        self._tile_subs: dict[tuple[int, int], zenoh.Subscriber] = {}
        self.watcher = watcher
        self.intake: Intake | None = None  # the link's, once it is open
        # seconds from the arrival of the pose a setpoint was computed from to its sending
        self.latencies: deque[float] = deque(maxlen=4096)
        self._lock = threading.Lock()
        self.orders = Orders()  # the operator's standing orders (mission.obey)
        self._commands: deque[Command] = deque()  # taken on Zenoh's threads, obeyed by the loop
        # the t of the latest command obeyed per kind of order: an older one (delayed, or
        # replayed within max_age) would undo a newer one, and is dropped
        self._obeyed_t: dict[str, float] = {}
        self.p_o: np.ndarray | None = None  # the object surveilled (Δ = 1), if any
        self.au = 0.0  # (∂J/∂p_i)ᵀu of this tick's velocity
        self.previous_au = 0.0  # and of the last state published: what the station has

    # --- Zenoh callbacks (other threads)

    def on_globals(self, g: Globals) -> Dropped | None:
        recv = time.monotonic()
        refused = self.station.globals(g.epoch, recv)
        if refused is None:
            self.globals, self.globals_heard = g, recv
            offset = self.wall() - g.t  # our clock ahead of the station's (plus the latency)
            if abs(offset) > 0.2 and self._say("skew"):
                _log.warning("%s: this clock is %+.3f s off the ground station's", self.me.id, offset)
        return refused

    def on_state(self, s: DroneState) -> Dropped | None:
        return self.neighbours.put(s, time.monotonic())

    def on_history_state(self, s: DroneState) -> Dropped | None:
        """A drone's latest state from the station (``hearing``): taken as arrived when it was sent."""
        return self.neighbours.put_history(s, time.monotonic() - max(0.0, self.wall() - s.t))

    def on_rota(self, r: Rota) -> Dropped | None:
        if self.station.epoch is None:
            return None  # before the station's first globals: not yet knowable, and no fault
        refused = self.station.follows(r.epoch, "rota")
        if refused is None:
            self.rota, self.rota_heard = r, time.monotonic()
        return refused

    def last_line(self) -> LastLine:
        """The autopilot's own protections for this drone (docs/design.md §11): a fence around
        home (its pad) that holds Q and the breaches the team still believes, a ceiling, the
        setpoint timeout after which the vehicle hovers, and battery failsafes below what a
        landing from E_min leaves, so that they never cut into the companion's own landing."""
        f, c = self.field, self.cfg.companion
        corners = np.array([[f.x_min, f.y_min], [f.x_min, f.y_max], [f.x_max, f.y_min], [f.x_max, f.y_max]])
        reach = float(np.linalg.norm(corners - self.pad, axis=1).max())
        landing = LAST_LINE_LANDINGS * self.cfg.controller.K_chg * self.cfg.rota.turnaround_s / 2.0
        low = max(LAST_LINE_LOW, (self.rules.E_min - landing) / c.E_full)
        return LastLine(
            radius_m=reach + self.cfg.field.outside_slack + LAST_LINE_MARGIN_M, ceiling_m=c.altitude + LAST_LINE_MARGIN_M,
            setpoint_timeout_s=c.setpoint_timeout, battery_low=low, battery_critical=max(LAST_LINE_CRITICAL, low / 2.0),
            altitude_m=c.altitude,
        )

    def globals_refused(self, now: float) -> Refusal | None:
        """Why the station's globals are refused, while they are and none has been taken for
        ``ground_timeout`` (else None): then the drone holds as with no station."""
        refused, timeout = self._refused, self.cfg.companion.ground_timeout
        if refused is None or now - refused[2] > timeout or now - self.globals_heard <= timeout:
            return None  # none refused lately, or the station is heard
        return refused[0]

    def rota_calls(self, now: float) -> tuple[bool, bool] | None:
        """(called up, called home) by a rota heard within ground_timeout; None: Algorithm 1 alone."""
        if self.rota is None or now - self.rota_heard > self.cfg.companion.ground_timeout:
            return None
        return self.me.id in self.rota.take_off, self.me.id in self.rota.go_home

    def on_command(self, c: Command) -> Dropped | None:
        if c.verb is Verb.SET_GAMMA or (c.verb.one_drone and c.drone != self.me.id):
            return None  # the station's, or another drone's
        group = "pause" if c.verb in (Verb.PAUSE, Verb.RESUME) else "home"
        with self._lock:
            if c.t <= self._obeyed_t.get(group, -math.inf):
                return Dropped(DropReason.ORDER, f"{c.verb.value} of t = {c.t:.3f}, not after the last one obeyed")
            self._obeyed_t[group] = c.t
            self._commands.append(c)
        return None

    def obey_commands(self, session, now: float) -> None:
        """Take the commands heard since the last tick, in order, and answer each (``Ack``)."""
        with self._lock:
            commands, self._commands = list(self._commands), deque()
        for c in commands:
            done = obey(self.state, self.orders, c.verb, now)
            before = self.state
            self.state, self.orders = done.state, done.orders
            (_log.info if done.ok else _log.warning)(
                "%s: %s by %s: %s%s", self.me.id, c.verb.value, c.operator, "" if done.ok else "refused: ", done.detail,
            )
            if self.state is not before:
                _log.info("%s: %s → %s (%s)", self.me.id, before.fsm.value, self.state.fsm.value, self.state.reason)
            ack = Ack(
                field=self.field.fingerprint(), t=self.wall(), drone=self.me.id, verb=c.verb, command_t=c.t,
                operator=c.operator, ok=done.ok, detail=done.detail,
            )
            session.put(self.keys.ack(self.me.id), encode(ack))

    def on_tile(self, patch: PhiPatch) -> Dropped | None:
        return self.local.put(patch, self.station.epoch, time.monotonic(), age=self.wall() - patch.message.t)

    def on_drop(self, kind: Kind, dropped: Dropped) -> None:
        """Say what would otherwise be silent: the station's globals refused for our clock, or as another deployment's."""
        if kind is Kind.GLOBALS and (refusal := Refusal.CLOCK if dropped.age is not None else dropped.refusal) is not None:
            now, held = time.monotonic(), self._refused
            # a cause said is kept REFUSAL_HOLD_S while refusals go on: a forger alternating causes
            # would otherwise have the reason, and so the log, change every tick
            if held is not None and now - held[2] <= self.cfg.companion.ground_timeout and now - held[1] < REFUSAL_HOLD_S:
                self._refused = (held[0], held[1], now)
            else:
                self._refused = (refusal, now, now)
        if kind is Kind.GLOBALS and dropped.age is not None and self._say("skew"):
            _log.warning(
                "%s: the ground station's globals refused as %s: this clock is %+.3f s off the station's",
                self.me.id, dropped.reason.value, dropped.age,
            )
        elif (dropped.reason is DropReason.MISMATCH or dropped.refusal is not None) and self._say(f"mismatch {kind.value}"):
            _log.warning("%s: %s refused: %.200s", self.me.id, kind.value, dropped.detail)  # the detail may quote a sender

    # --- the loop

    async def run(self, stop: asyncio.Event) -> None:
        session = companion_session(self.cfg.zenoh)
        subs = [
            session.declare_subscriber(self.keys.globals, self.inbox.callback(Kind.GLOBALS, self.on_globals)),
            session.declare_subscriber(self.keys.rota, self.inbox.callback(Kind.ROTA, self.on_rota)),
            session.declare_subscriber(self.keys.commands, self.inbox.callback(Kind.COMMAND, self.on_command)),
        ]
        publisher = StatePublisher(session, self.keys, self.tiling, self.me.id)
        if self.watcher is not None:
            self.watcher.start(session)
        try:
            async with Link.open(self.me.mavlink, self.cfg.field.origin, limits=self.telemetry_limits()) as link:
                self.intake = link.intake
                if (limit := self.autopilot_speed_limit()) is not None:
                    room = self.cfg.companion.response.max_bias_correction
                    await link.limit_speed(
                        limit, "the QP's u_max" + (f" + {room:g} m/s flown against the velocity estimate's bias" if room else ""),
                    )
                await link.hold_last_line(self.last_line(), apply=self.cfg.companion.autopilot_failsafes)
                c, name = self.cfg.companion, f"{self.me.id} control"
                limiter: AsyncTrigger | AsyncRateLimiter
                wait: Callable[[], Awaitable[None]]
                if c.step_on_pose:
                    # the watchdog waits half a period more than the poses' rate, so that a pose a
                    # little late is still the one the step runs on
                    trigger = limiter = AsyncTrigger(c.control_rate / WATCHDOG_PERIODS, c.step_cap, name)
                    wait = functools.partial(trigger.sleep, link.pose)
                else:
                    limiter = AsyncRateLimiter(c.control_rate, name)
                    wait = limiter.sleep
                while not stop.is_set():
                    await self.tick(link, session, publisher, limiter)
                    await wait()
                await self.land_before_exit(link, session, publisher, limiter, wait)
        finally:
            if self.watcher is not None:
                self.watcher.close()
            for sub in [*subs, *self._tile_subs.values()]:
                sub.undeclare()
            self.hearing.close()
            publisher.undeclare()
            session.close()
            _log.info("%s stopped; messages %s", self.me.id, self.inbox.counter.as_dict())

    async def tick(self, link: Link, session, publisher, limiter: AsyncTrigger | AsyncRateLimiter) -> None:
        now, wall = time.monotonic(), self.wall()
        v = link.state
        # NaN while the gauge is silent: Algorithm 1 then takes the battery for empty
        E = energy(link.battery_percent(self.cfg.companion.battery_timeout), self.cfg.companion.E_full)
        K_chg = self.drain.update(now, E, flying=v.in_air and self.state.fsm.covers)
        p = v.p if np.all(np.isfinite(v.p)) else self.pad
        if v.in_air:
            self.velocity_error.update(v.heard, v.p, v.vel, self._correction)  # at the pose's own time
        else:
            self.velocity_error.reset()
            self._correction = np.zeros(2)
        # φ around the drone, cut once a tick: Algorithm 1 asks whether it is there, the QP uses it
        phi = self.local.window(p, self.search.R, now, 2.0 * self.cfg.ground.max_age)
        if self.state.fsm not in (Fsm.AIRBORNE, Fsm.HOLDING) or phi is not None:
            self.tiles_ok = now  # needed to search: asked after while searching or waiting to
        failed, self._failed = self._failed, None
        self.obey_commands(session, now)
        seen = Seen(
            # until the landed state is in, nothing is known of what the vehicle is doing
            t=now, link_ok=link.fresh(self.cfg.companion.link_timeout) and v.landed_known,
            on_ground=v.on_ground,
            armed=v.armed, commanded=link.commanded(), alt=v.alt, E=E,
            pad_distance=float(np.linalg.norm(p - self.pad)), ground_age=now - self.globals_heard,
            position_ok=bool(np.all(np.isfinite(v.p)) and self.field.contains(v.p)),
            pad_clear=self.state.fsm is not Fsm.CHARGING or self.pad_clear(p, now),  # asked only there
            tiles_age=now - self.tiles_ok, failed=failed, busy=self._busy is not None, rota=self.rota_calls(now),
            takeoff_commanded=link.quirks.takeoff_commanded, commanded_landing=self.commanded_landing(link),
            orders=self.orders, refused=self.globals_refused(now),
            speed=float(np.hypot(*v.vel[:2])) if np.all(np.isfinite(v.vel[:2])) else math.inf,
            landing=link.landing(), landing_reserve=max(0.0, K_chg - self.cfg.controller.K_chg) * self.cfg.rota.turnaround_s / 2.0,
        )
        before = self.state
        self.state, command = advance(self.state, seen, self.rules)
        if self.state.fsm is not before.fsm or self.state.reason != before.reason:
            _log.info("%s: %s → %s (%s)", self.me.id, before.fsm.value, self.state.fsm.value, self.state.reason)
        if command is not None:
            self.start(command, link)
        alt = v.alt if math.isfinite(v.alt) else 0.0
        self.p_o = self.watcher.target(
            now, p, alt, self.state.fsm, heading=v.heading,
            h_chg=self.last_step.certificate.h_chg if self.last_step is not None else None,
        ) if self.watcher is not None else None
        if self._flown is not None:  # what the velocity flown since the last tick led to
            t0, u0, v0 = self._flown
            self.responder.update(now - t0, u0, v0, v.vel)
        self._flown = None
        # an autopilot that takes off in offboard (PX4) climbs under the QP, and one that lands
        # in the commanded mode descends under it: over its pad, in Q
        climbing = self.state.fsm is Fsm.TAKING_OFF and link.quirks.offboard_takeoff and link.commanded()
        descending = self.state.fsm is Fsm.LANDING and not self.state.touchdown and link.commanded()
        u = self.velocity(p, self.moving(v.vel), E, K_chg, now, phi, over_pad=climbing or descending)
        if u is not None and link.commanded() and self._busy is None:
            c = self.cfg.companion
            to = 0.0 if descending else c.altitude  # down through the touchdown altitude, not slowing to it
            climb = float(np.clip(c.altitude_gain * (to - v.alt), -c.max_climb, c.max_climb)) if math.isfinite(v.alt) else 0.0
            sent = self.corrected(u)
            await link.fly(sent, climb)
            self._flown = (now, sent, v.vel.copy())
            self.latencies.append(time.monotonic() - v.heard)
        elif not link.commanded():
            self._correction = np.zeros(2)  # the vehicle flies no setpoint of ours: nothing corrected
        self.follow_tiles(session, p)
        # after the setpoint: it waits for nothing of this
        self.hearing.follow(session, p, now, self.globals.silent if self.globals is not None else ())
        self.publish(publisher, wall, p, v, E, limiter)

    def commanded_landing(self, link: Link) -> bool:
        """Whether a landing descends in the commanded mode first: the deployment says, or else
        the autopilot's quirks (``companion.commanded_landing``)."""
        wanted = self.cfg.companion.commanded_landing
        return link.quirks.commanded_landing if wanted is None else wanted

    def autopilot_speed_limit(self) -> float | None:
        """The autopilot's own horizontal speed limit, as every companion sets it: the QP's u_max
        and room for the bias flown against (docs/design.md §6), or the way back it is added to
        would be cut. A pilot or a failsafe may fly that fast: others count it closing that fast."""
        u_max = self.cfg.controller.u_max
        return None if u_max is None else u_max + self.cfg.companion.response.max_bias_correction

    def moving(self, vel: np.ndarray) -> np.ndarray:
        """The velocity the position moves at, as best known: the reported one less the bias
        flown against (docs/design.md §6). Its stopping point and every neighbour's use of it
        (extrapolation, stopping points, a silent drone's path) are in the position's frame: told
        u = 0, a corrected vehicle settles reporting the correction, and is still."""
        return np.asarray(vel, dtype=float)[:2] - self._correction

    def asked(self) -> np.ndarray | None:
        """The QP's u of this tick's setpoint (the setpoint less its correction); None if none was sent."""
        return None if self._flown is None else self._flown[1] - self._correction

    def corrected(self, u: np.ndarray) -> np.ndarray:
        """The setpoint for the QP's ``u``, flown against the velocity estimate's bias (§6); the
        correction kept is the one sent, since δ measures what it leaves."""
        sent = flown_against(u, self.velocity_error.bias, self.cfg.companion.response.max_bias_correction)
        self._correction = sent - u
        return sent

    def pad_clear(self, p: np.ndarray, now: float) -> bool:
        """No flying drone within the certified avoidance distance of this drone, where it sits.

        Measured from the drone, not from its pad's centre: a drone lands anywhere within d_chg
        of it, and from a spot 0.24 m off its pad one climbed 0.38 m from a neighbour landing on
        the next pad (0.625 m away), which the pad's centre showed 0.61 m off.
        """
        prm = self.qp.params
        near = self.neighbours.near(p, now)
        d = np.linalg.norm(near.positions[near.flying] - p, axis=1)
        return not np.any(d < prm.d_avd + prm.avoid_margin)

    def velocity(
        self, p: np.ndarray, vel: np.ndarray, E: float, K_chg: float, now: float, phi: tuple[Window, np.ndarray] | None,
        *, over_pad: bool = False,
    ) -> np.ndarray | None:
        """What to fly this tick; None when the companion must not command the vehicle.

        A covering drone's terms of the team certificate (ξ_i, ‖a_i‖², a_iᵀu_i) are computed in
        every covering state, holding included: the searching drones pay for them. ``over_pad``:
        a take-off or a landing in the commanded mode, held over the pad by the same rows as the
        way home.
        """
        f = self.state.fsm
        self.au = 0.0
        if f not in (Fsm.AIRBORNE, Fsm.RETURNING, Fsm.HOLDING) and not over_pad:
            self.last_step = None
            return None
        g = self.globals
        near = self.neighbours.near(p, now)
        if over_pad:
            phi = None  # it covers no ground: its only task is to stay over its pad
        elif f is not Fsm.RETURNING and (phi is None or g is None):
            self.last_step = None
            return np.zeros(2)  # tiles not in yet (just took off, or moved fast): hover
        team = SearchGlobals(
            n=g.n if g else 1, phi_total=g.phi_total if g else 0.0, gamma=g.gamma if g else self.search.gamma,
            sum_xi=g.sum_xi if g else None, sum_a2=g.sum_a2 if g else None,
        )
        counted: Literal["searching", "covering", "none"] = "none" if g is None else (
            "searching" if self.roster.has(g.searching, self.me.id)
            else "covering" if self.roster.has(g.airborne, self.me.id) else "none"
        )
        kept = avoided(near, self.pads)
        last = self.last_step
        situation = Situation(
            # a silent gauge (NaN) counts as E_min: the energy row then asks for home at once
            p=p, E=E if math.isfinite(E) else self.rules.E_min, K_chg=K_chg, pad=self.pad,
            avoid=kept.positions,
            cut=near.positions[near.covering], ties=near.ties[near.covering], phi=phi,
            target=self.pad if f is Fsm.RETURNING or over_pad else None if f is Fsm.HOLDING else self.p_o,
            counted=counted, previous_xi=last.xi if last else 0.0, previous_a2=last.a2 if last else 0.0,
            previous_au=self.previous_au, v=vel,
            response=dataclasses.replace(self.responder.value, velocity_error=self.velocity_error.value),
            avoid_stops=kept.stops, avoid_vel=kept.velocities, avoid_cmd=kept.commands, avoid_closing=kept.closing,
            closing_speed=self.autopilot_speed_limit(),
            ways_home=near.ways_home, giving_way=last.gave_way if last is not None else False,
        )
        self.last_step = step = control_step(
            self.qp, self.field, self.search, team, situation, self.cfg.controller.certify_margin,
            home_radius=self.rules.home_radius if f is Fsm.RETURNING or over_pad else None,
            over_pad=over_pad,
        )
        u = np.zeros(2) if f is Fsm.HOLDING else step.solution.u
        self.au = float(step.a @ u) if step.a is not None else 0.0
        return u

    def start(self, command: Action, link: Link) -> None:
        """Run ``command``; its failure goes to Algorithm 1 on the next tick (``Seen.failed``).

        One command runs at a time; one asked for meanwhile runs after it (the latest asked
        for wins: it is the one the current state wants).
        """
        if self._busy is not None:
            _log.info("%s: %s waits for the command under way", self.me.id, command.value)
            self._queued = command
            return

        async def run() -> None:
            try:
                if command is Action.TAKE_OFF:
                    await link.take_off(self.rules.altitude)
                elif command is Action.START_OFFBOARD:
                    await link.start_offboard()
                elif command is Action.LAND:
                    await link.land()
            except Exception as exc:
                _log.error("%s: %s failed: %s", self.me.id, command.value, exc)
                await asyncio.sleep(1.0)  # a refusal is answered at once: retries at 1 Hz, not 20
                self._failed = (command, f"{type(exc).__name__}: {exc}")
            finally:
                self._busy = None
            queued, self._queued = self._queued, None
            if queued is not None:
                self.start(queued, link)

        self._busy = asyncio.create_task(run())

    def follow_tiles(self, session, p: np.ndarray) -> None:
        """Subscribe to the tiles meeting the disk around the drone; drop the others.

        Only once a ground station is followed: before its first globals every tile would be
        refused as of an epoch not followed.
        """
        radius = self.tiling.local_radius(self.search.R, self.cfg.ground.tile_margin)
        wanted = set(self.tiling.near(p, radius)) if self.station.epoch is not None else set()
        for tile in set(self._tile_subs) - wanted:
            self._tile_subs.pop(tile).undeclare()
        for tx, ty in wanted - set(self._tile_subs):
            self._tile_subs[(tx, ty)] = session.declare_subscriber(
                self.keys.tile(tx, ty), self.inbox.callback(Kind.TILE, self.on_tile)
            )
        self.local.keep_only(wanted)

    def publish(self, publisher: StatePublisher, wall: float, p: np.ndarray, v, E: float, limiter: AsyncTrigger | AsyncRateLimiter) -> None:
        step = self.last_step
        cert = step.certificate if step is not None else Certificate(h_J_share=0.0)
        self.seq += 1
        moving = self.moving(v.vel)
        state = DroneState(
            field=self.field.fingerprint(), t=wall, id=self.me.id, seq=self.seq,
            pos=(float(p[0]), float(p[1])), alt=float(v.alt) if math.isfinite(v.alt) else 0.0,
            vel=(float(moving[0]), float(moving[1])), E=float(E) if math.isfinite(E) else 0.0,
            fsm=self.state.fsm, delta=int(self.p_o is not None and self.state.fsm is Fsm.AIRBORNE), cert=cert,
            loop_period=limiter.measured_period,
            xi=step.xi if step else 0.0, a2=step.a2 if step else 0.0, au=self.au,
            search=search_spec(self.search, self.globals.gamma if self.globals else None),
            tau=self.responder.value.tau, drops=self.drops(),
            refused=self.globals_refused(time.monotonic()),
            # the QP's u, the setpoint less the correction: the motion its reported stopping point makes
            cmd=(float(asked[0]), float(asked[1])) if (asked := self.asked()) is not None else (0.0, 0.0),
        )
        publisher.put(state)
        self.previous_au = self.au

    def telemetry_limits(self) -> TelemetryLimits:
        """The autopilot's readings believed: those of a state the others would believe (``Deployment.limits``)."""
        lim = self.cfg.limits()
        return TelemetryLimits(max_speed=lim.max_speed, max_alt=lim.max_alt, max_percent=100.0 * lim.E_max / self.cfg.companion.E_full)

    def drops(self) -> dict[str, int]:
        """What this companion dropped so far, per reason: its own inbox, its autopilot's telemetry
        (``telemetry_…``) and its watcher's."""
        drops = self.inbox.counter.per_reason() | (self.intake.per_reason() if self.intake is not None else {})
        for reason, count in (self.watcher.drops() if self.watcher is not None else {}).items():
            drops[reason] = drops.get(reason, 0) + count
        return drops

    async def land_before_exit(
        self, link: Link, session, publisher, limiter: AsyncTrigger | AsyncRateLimiter,
        wait: Callable[[], Awaitable[None]], timeout: float = 45.0,
    ) -> None:
        """Leave the vehicle safe: on its pad if we were flying it, untouched otherwise.

        The loop keeps running (and publishing) through the landing, so that the ground
        station and the record see it as any other.
        """
        if self._busy is not None:
            await asyncio.gather(self._busy, return_exceptions=True)
        descending = self.state.fsm is Fsm.LANDING and not self.state.touchdown
        flying = self.state.fsm in (Fsm.AIRBORNE, Fsm.RETURNING, Fsm.HOLDING, Fsm.TAKING_OFF) or descending
        if not (flying and link.state.in_air):
            return
        _log.info("%s: landing before exit", self.me.id)
        if not descending:  # else our descent goes on: the ticks below hand it over
            # a descent only over the pad: one steered to a pad it is far from would end anywhere,
            # so elsewhere the autopilot lands where it is (an unknown position, NaN, is over none)
            over_pad = self.rules.over_pad(float(np.linalg.norm(link.state.p - self.pad)))
            self.state, command = land(
                self.state, time.monotonic(), "the companion is stopping: landing first",
                descend=self.commanded_landing(link) and link.commanded() and over_pad,
            )
            if command is not None:
                self.start(command, link)
        deadline = time.monotonic() + timeout
        while self.state.fsm is Fsm.LANDING and time.monotonic() < deadline:
            await self.tick(link, session, publisher, limiter)
            await wait()
        if self.state.fsm is Fsm.LANDING:
            _log.error("%s: not landed %g s after the command; the autopilot has it", self.me.id, timeout)
