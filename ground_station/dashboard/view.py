"""What the dashboard knows of the mission: the latest validated messages, an event log, the J series.

Zenoh callbacks (other threads) hand it only messages the protocol's ``Inbox`` passed, so
nothing dropped is ever shown; it keeps each drone's latest state, the globals, the rota, the
custody of each object, the newest coded bytes of every φ block (forwarded to the browser as
they came) and the events an operator wants to see: take-offs and landings (read from each
drone's FSM changes), failsafes, detections, hand-overs, drops, commands and acks.

What is latest is the receiver's to say, as a companion says it (gammawatch.protocol.ordering):
the station's globals, tiles and rota are those of the epoch followed (``StationFollow``: a
huge ``epoch`` does not win, another is followed only when a companion would switch to it,
within ``ground.restart_after``), and within it the globals and rota last received win; a
drone's states are its stream's (``SenderOrder``), so a ``t`` stamped ahead does not hide the next.
``frame`` is what one WebSocket push carries, from what a client has already seen.
"""

from __future__ import annotations

import base64
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gammawatch.config import Deployment
from gammawatch.protocol import Ack, Command, Custody, CustodyAction, Detection, DroneState, DropCounter, Fsm, Globals, PhiPatch, Refusal
from gammawatch.protocol.codec import deflate_phi
from gammawatch.protocol.messages import Quant, Roster, Rota

EVENTS_KEPT = 500  # the log a late-opened page starts from
SERIES_KEPT = 3000  # J samples: ten minutes at the 5 Hz the series is sampled at
SERIES_STEP = 0.2  # s between J samples: more than a chart of minutes shows
# s between two notes of rows the station's record keeps losing: a full disk loses every tick's
RECORD_NOTE_EVERY = 10.0
DETECTION_QUIET = 10.0  # s: a drone that keeps seeing the same object is said once per this
# s: a drone refusing the station's globals (DroneState.refused) is said when that changes, at
# most once per this: a clock at the limit of the age a message may have refuses some globals
# and takes others, and would flip it at their rate
REFUSED_QUIET = 10.0
HEADING_SPEED = 0.02  # m/s: slower, the velocity's direction is noise and the last heading stays

# what a change into each FSM state is, for the log
_FSM_EVENT = {
    Fsm.TAKING_OFF: "take_off", Fsm.LANDING: "landing", Fsm.RETURNING: "returning",
    Fsm.OVERRIDDEN: "failsafe", Fsm.LINK_LOST: "failsafe", Fsm.HOLDING: "failsafe",
}


@dataclass(frozen=True, slots=True)
class Event:
    id: int
    t: float
    kind: str
    text: str


def _r(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else round(x, digits)


class MissionView:
    """Thread-safe: callbacks write under the lock, ``frame`` reads a consistent copy."""

    def __init__(
        self, cfg: Deployment, dashboard_drops: DropCounter, *, clock: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        """``clock``: the wall clock (receipts, staleness, events); ``monotonic``: the clock the
        messages are ordered on, as a companion's (gammawatch.protocol.ordering)."""
        self.cfg, self.clock, self.monotonic, self.drops = cfg, clock, monotonic, dashboard_drops
        # the station followed, as a companion follows it; each drone's stream, as the station hears it
        self.station, self.order = cfg.station_follow(), cfg.sender_order()
        self.roster = cfg.limits().roster
        grid = cfg.field.grid()
        self._cells = grid.nx * grid.ny
        self._lock = threading.Lock()
        self._states: dict[str, tuple[DroneState, float]] = {}  # drone → (latest state, receipt)
        self._headings: dict[str, float] = {}
        self._globals: Globals | None = None
        self._rota: Rota | None = None
        self._custody: dict[str, tuple[Custody, float]] = {}  # object → (latest custody, monotonic receipt)
        self._seen: dict[tuple[str, str], float] = {}  # (drone, object) → last detection said
        self._refused_said: dict[str, tuple[Refusal | None, float]] = {}  # drone → what of its refusal was said, when
        self._blocks: dict[tuple[int, int, int, int], _Block] = {}  # window → its newest block
        self._block_version = 0
        self._events: deque[Event] = deque(maxlen=EVENTS_KEPT)
        self._record_noted = (0, -math.inf)  # the station's lost rows last noted, and when (its t)
        self._next_event = 1
        self._series: deque[tuple[float, float, float, float | None]] = deque(maxlen=SERIES_KEPT)
        self.version = 0  # bumped by every message taken: a push with nothing new is not sent
        self._drops_told = (0, 0, 0)  # this page's, the station's and the team's drops last said

    # --- the log

    def event(self, kind: str, text: str, t: float | None = None) -> None:
        with self._lock:
            self._event(kind, text, t)

    def _event(self, kind: str, text: str, t: float | None = None) -> None:
        self._events.append(Event(self._next_event, self.clock() if t is None else t, kind, text))
        self._next_event += 1
        self.version += 1

    # --- Zenoh callbacks (validated)

    def on_state(self, m: DroneState) -> None:
        with self._lock:
            before = self._states.get(m.id)
            # the next of its stream is shown; one its stream refuses (a replay, a jump, a restart
            # within restart_after) only if newer by its t than the one shown, and the stream's
            # next replaces it all the same: a t stamped ahead hides nothing
            believed = self.order.check(m.id, m.seq, m.t, m.pos, self.monotonic()) is None
            if not believed and before is not None and before[0].t >= m.t:
                return  # one delayed behind a newer: the newer stays
            self._states[m.id] = (m, self.clock())
            if math.hypot(*m.vel) >= HEADING_SPEED:
                self._headings[m.id] = math.atan2(m.vel[1], m.vel[0])
            self.version += 1
            if before is None:
                self._event("drone", f"{m.id} heard: {m.fsm.value}, E = {m.E:.0f}", m.t)
            elif before[0].fsm is not m.fsm:
                was = before[0].fsm
                kind = _FSM_EVENT.get(m.fsm) or ("landed" if was is Fsm.LANDING else "airborne" if m.fsm is Fsm.AIRBORNE else "fsm")
                self._event(kind, f"{m.id} {was.value} → {m.fsm.value} (E = {m.E:.0f})", m.t)
            said, when = self._refused_said.get(m.id, (None, -math.inf))
            if m.refused is not said and m.t - when >= REFUSED_QUIET:
                self._refused_said[m.id] = (m.refused, m.t)
                self._event(
                    "globals_refused", f"{m.id} refuses the station's globals and holds as with no station: {m.refused.why}"
                    if m.refused is not None else f"{m.id} takes the station's globals again", m.t,
                )

    def on_globals(self, g: Globals) -> None:
        with self._lock:
            if self.station.globals(g.epoch, self.monotonic()) is not None:
                return  # another station's while the followed one is heard
            before = self._globals
            if before is None or before.epoch != g.epoch:
                # a station followed anew: what another epoch left (its tiles, its rota) goes, as a
                # companion's map starts afresh; the pages have drawn it and draw the new on top
                self._blocks = {k: b for k, b in self._blocks.items() if b.patch.message.epoch == g.epoch}
                if self._rota is not None and self._rota.epoch != g.epoch:
                    self._rota = None
            self._globals = g  # the followed station's latest received: its t does not hold the next back
            self.version += 1
            if before is None or before.epoch != g.epoch:
                self._event("station", f"ground station epoch {g.epoch}: γ = {g.gamma:g}", g.t)
            else:
                if before.gamma != g.gamma:
                    self._event("gamma", f"γ {before.gamma:g} → {g.gamma:g}", g.t)
                if before.paused != g.paused:
                    self._event("pause", "search paused" if g.paused else "search resumed", g.t)
            self._note_record_errors(before, g)
            if not self._series or g.t - self._series[-1][0] >= SERIES_STEP:
                self._series.append((g.t, g.J, g.gamma, g.J_ub))

    def _note_record_errors(self, before: Globals | None, g: Globals) -> None:
        """Say that the station's record loses rows, from its globals: the record's own event
        for it cannot be read back when what fails is the record's disk (a full one loses them all)."""
        noted, at = self._record_noted
        if before is None or before.epoch != g.epoch:
            noted, at = 0, -math.inf
        if g.record_errors > noted and g.t - at >= RECORD_NOTE_EVERY:
            self._event(
                "station", f"station: its mission record lost {g.record_errors - noted} row(s) ({g.record_errors} since it "
                "started): the record's disk or file fails, see the station's log; the mission goes on", g.t,
            )
            noted, at = g.record_errors, g.t
        self._record_noted = (noted, at)

    def on_rota(self, r: Rota) -> None:
        with self._lock:
            # as a companion takes it: the followed station's latest received, none before its globals
            if self.station.epoch is None or self.station.follows(r.epoch, "rota") is not None:
                return
            self._rota = r
            self.version += 1

    def on_custody(self, c: Custody) -> None:
        recv = self.monotonic()
        with self._lock:
            held = self._custody.get(c.object)
            # older by its t than the one shown: delayed, and dropped; but only while the one shown
            # is recent here, so that one stamped ahead holds the object's later word back no
            # longer than restart_after (a companion's ledger goes by its own rules and clock)
            if held is not None and held[0].t > c.t and recv - held[1] < self.cfg.ground.restart_after:
                return
            before = None if held is None else held[0]
            self._custody[c.object] = (c, recv)
            self.version += 1
            if before is not None and before.holder == c.holder:
                if c.heir is not None and c.heir != before.heir:  # the holder's claim calls an heir
                    self._event("call", f"{c.sender} calls {c.heir} to take {c.object} over", c.t)
                return  # the holder's repeated claim
            what = {
                CustodyAction.CLAIM: f"{c.holder} claims {c.object}",
                CustodyAction.HANDOVER: f"{c.object} handed over from {before.holder if before else c.sender} to {c.holder}",
                CustodyAction.RELEASE: f"{c.object} released by {c.sender}",
            }[c.action]
            self._event(c.action.value, what, c.t)

    def on_detection(self, d: Detection) -> None:
        with self._lock:
            key = (d.drone, d.object)
            if d.t - self._seen.get(key, -math.inf) < DETECTION_QUIET:
                return
            self._seen[key] = d.t
            self._event("detection", f"{d.drone} sees {d.object} at ({d.pos[0]:.2f}, {d.pos[1]:.2f}), confidence {d.confidence:.2f}", d.t)

    def on_command(self, c: Command) -> None:
        target = f" {c.drone}" if c.drone else ""
        gamma = f" γ = {c.gamma:g}{' (force)' if c.force else ''}" if c.gamma is not None else ""
        self.event("command", f"{c.verb.value}{target}{gamma} by {c.operator}", c.t)

    def on_ack(self, a: Ack) -> None:
        verdict = "done" if a.ok else "REFUSED"
        self.event("ack", f"{a.drone}: {a.verb.value} by {a.operator} {verdict}{': ' + a.detail if a.detail else ''}", a.t)

    def on_block(self, p: PhiPatch) -> None:
        m = p.message
        key = (m.ix0, m.iy0, m.nx, m.ny)
        with self._lock:
            # the followed station's only, as a companion takes tiles (before its first globals,
            # any: those of another epoch go when it is followed); within an epoch, by its t
            if self.station.epoch is not None and self.station.follows(m.epoch, "block") is not None:
                return
            old = self._blocks.get(key)
            if old is not None and old.patch.message.epoch == m.epoch and old.patch.message.t > m.t:
                return
            if m.nx * m.ny == self._cells:  # the whole map: the tiles it is newer than go, and other epochs'
                self._blocks = {
                    k: b for k, b in self._blocks.items() if b.patch.message.epoch == m.epoch and b.patch.message.t > m.t
                }
            self._block_version += 1
            self._blocks[key] = _Block(self._block_version, p)
            self.version += 1

    # --- housekeeping (once a second)

    def note_drops(self) -> None:
        """An event when this page, the station or a drone dropped messages since the last call."""
        with self._lock:
            station = sum(v for k, v in (self._globals.drops if self._globals else {}).items() if k != "accepted")
            team = sum(sum(m.drops.values()) for m, _ in self._states.values())
            now = (self.drops.dropped, station, team)
            told, self._drops_told = self._drops_told, now
            news = [f"{who} {n - was}" for who, n, was in zip(("dashboard", "station", "drones"), now, told, strict=True) if n > was]
            if news:
                reasons = ", ".join(f"{k} {v}" for k, v in self.drops.per_reason().items())
                self._event("drops", "messages dropped: " + ", ".join(news) + (f" (dashboard: {reasons})" if reasons else ""))

    # --- what the browser gets

    def hello(self) -> dict[str, Any]:
        """The first message of a connection: what does not change, and the J series so far."""
        cfg, grid = self.cfg, self.cfg.field.grid()
        f = cfg.field
        with self._lock:
            series = [[_r(t, 3), _r(J), _r(g), _r(ub)] for t, J, g, ub in self._series]
        return {
            "type": "hello", "mission": cfg.mission,
            "field": {"x_min": f.x_min, "x_max": f.x_max, "y_min": f.y_min, "y_max": f.y_max, "res": f.res, "nx": grid.nx, "ny": grid.ny},
            "pads": {d.id: list(d.pad) for d in cfg.drones},
            "R": cfg.search.R, "d_avd": cfg.controller.d_avd, "E_min": cfg.controller.E_min, "E_max": cfg.controller.E_max,
            "push_rate": cfg.dashboard.push_rate, "commands": cfg.dashboard.token_file is not None,
            "series": series,
        }

    def frame(self, blocks_seen: int, events_seen: int) -> dict[str, Any]:
        """One push: the team now, and the φ blocks and events newer than the client has."""
        now = self.clock()
        timeout = self.cfg.ground.drone_timeout
        with self._lock:
            states = [(m, recv, self._headings.get(m.id)) for m, recv in self._states.values()]
            g, rota = self._globals, self._rota
            custody = [c for c, _ in self._custody.values()]
            blocks = sorted((b for b in self._blocks.values() if b.version > blocks_seen), key=lambda b: b.version)
            events = [e for e in self._events if e.id > events_seen]
            version, block_version, last_event = self.version, self._block_version, self._next_event - 1
        return {
            "type": "frame", "v": version, "t": now, "blocks_seen": block_version, "events_seen": last_event,
            "drones": [_drone(m, heading, now - recv > timeout) for m, recv, heading in sorted(states, key=lambda s: s[0].id)],
            "globals": None if g is None else _globals(g, self.roster),
            "rota": None if rota is None else {"take_off": rota.take_off, "go_home": rota.go_home},
            "custody": [
                {"object": c.object, "holder": c.holder, "pos": [_r(c.pos[0]), _r(c.pos[1])], "action": c.action.value}
                for c in custody
            ],
            "drops": self.drops.per_reason(),
            "events": [{"id": e.id, "t": round(e.t, 3), "kind": e.kind, "text": e.text} for e in events],
            "blocks": [b.for_browser() for b in blocks],
        }


def _drone(m: DroneState, heading: float | None, stale: bool) -> dict[str, Any]:
    c = m.cert
    return {
        "id": m.id, "pos": [_r(m.pos[0]), _r(m.pos[1])], "alt": _r(m.alt, 2), "heading": _r(heading, 3),
        "speed": _r(math.hypot(*m.vel), 3), "fsm": m.fsm.value, "E": _r(m.E, 1), "delta": m.delta, "stale": stale,
        "cert": {
            "h_J_share": _r(c.h_J_share), "h_avd": _r(c.h_avd), "h_chg": _r(c.h_chg), "h_sur": _r(c.h_sur),
            "lambda": _r(c.slack_lambda), "mu": _r(c.slack_mu), "nu": _r(c.slack_nu),
            "solver": c.solver, "ok": c.solver_ok,
        },
        "drops": sum(m.drops.values()), "refused": None if m.refused is None else m.refused.why,
    }


def _globals(g: Globals, roster: Roster) -> dict[str, Any]:
    return {
        "t": round(g.t, 3), "epoch": g.epoch, "J": _r(g.J), "gamma": g.gamma, "J_ub": _r(g.J_ub), "n": g.n,
        "searching": roster.members(g.searching), "in_force": g.in_force, "over_subscribed": g.over_subscribed, "paused": g.paused,
        "drops": sum(v for k, v in g.drops.items() if k != "accepted"), "outside": g.outside,
    }


@dataclass(slots=True)
class _Block:
    """A window's newest φ block, and what the browser gets of it: made once, for every page."""

    version: int
    patch: PhiPatch
    coded: dict[str, Any] | None = None

    def for_browser(self) -> dict[str, Any]:
        """The block in zlib (delta-coded, byte-planed u8 / u16), which the browser inflates: the
        wire's Zstandard it cannot (gammawatch.protocol.codec). Coded when first pushed (61 µs a
        tile), not as it arrives: a window's block is replaced up to 20 times a second."""
        if self.coded is None:  # two pages at once may both code it: the same bytes
            m = self.patch.message
            data = deflate_phi(self.patch.phi, Quant(m.quant))
            self.coded = {"ix0": m.ix0, "iy0": m.iy0, "nx": m.nx, "ny": m.ny, "q": m.quant, "d": base64.b64encode(data).decode()}
        return self.coded
