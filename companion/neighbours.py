"""The other drones this one hears: kept if fresh, used only within 2R, as the paper does.

Freshness and order are the receiver's: a state is kept only as its sender's plausible next
(``SenderOrder``), expires ``max_age`` after it arrived, and is carried forward along its
velocity for the time since it arrived.

A drone last heard in the air that falls silent does not expire: its companion may have died or
its link been cut, and its vehicle is still up there. Its autopilot flies the last setpoint for
``coast_s`` (the setpoint timeout, and the control period by which that setpoint may follow the
last state) and then brakes to a hover, ``tau·vel`` further on (its identified response); later
its companion (without the station) or its own failsafe may take it home. So it stays an obstacle
at the point of that path, from where it was last carried to where it comes to rest and on to its
pad, nearest to this drone, and its pad stays reserved, until it is heard again. Measured in the
fault tests: a searcher flew to 0.09 m of a vehicle hovering after its companion was killed, and
one to 0.05 m of a drone going home while its Zenoh link was cut; with the hover taken at the end
of the coast, not where the vehicle comes to rest, a pair came to 0.498 m (d_avd 0.5) under CI's load.

Who is heard is by region (docs/design.md §9): a companion hears the regions near it
(``hear``), and a drone heard fresh in a region it no longer hears has left its hearing, not
fallen silent: it is forgotten, until the station's reply with that same last state says it fell
silent after all. One fallen silent where it was heard stays, and is asked after (``to_ask``):
the station's reply with a later state elsewhere says it only left. A state the station replies
with (``put_history``) may be old: a drone silent since is an obstacle at once.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from gammawatch.protocol import DroneState, Dropped, Fsm, SenderOrder

from .control import nearest_on_segments


@dataclass(frozen=True, slots=True)
class Near:
    ids: tuple[str, ...]
    positions: np.ndarray  # (k, 2)
    covering: np.ndarray  # (k,) bool: in the partition (airborne, covering ground)
    ties: np.ndarray  # (k,) bool: their id sorts before ours, so tied cells are theirs
    flying: np.ndarray  # (k,) bool: off the ground or taking off, so avoidance applies
    homing: np.ndarray  # (k,) bool: going home or landing, so its pad is theirs (others keep off it)
    # (k, 2): where each comes to rest (gammawatch.response): pos + tau·vel for a drone its
    # companion flies (covering ground), its position for one a pilot, an autopilot's failsafe
    # or a take-off moves, whose velocity no identified response explains
    stops: np.ndarray
    silent: np.ndarray  # (k,) bool: last heard in the air, not since max_age: where it may be
    # (k, 2): where each silent drone's vehicle is, on its way to rest (its way home left out);
    # the position of the others. Kept clear on its own: over a silent drone's way home, the row
    # of the path's nearest point has no direction, and a searcher on the pad of a companion
    # killed flew along that way to 0.45 m of its vehicle (the fault mission, d_avd 0.5)
    resting: np.ndarray
    # (k, 2): the velocity of each drone its companion flies (covering ground) or nobody does
    # (``uncommanded``), and the velocity its companion commanded, as its state gives them; 0 for
    # the others, as for ``stops``
    velocities: np.ndarray
    commands: np.ndarray
    # (k,) bool: heard in the air, flown by a pilot or an autopilot's failsafe (OVERRIDDEN): no row
    # of its own keeps it from us, so what its velocity closes counts as well as what it opens
    uncommanded: np.ndarray
    # (m, 2, 2): (position, pad) of each heard flying drone whose energy certificate fails (its
    # h_chg below minus a gauge step: it cannot keep its way home): others give way (control.clear_of)
    ways_home: np.ndarray


class Avoided(NamedTuple):
    """What the avoidance rows keep clear (eq. 15, one row each, nearest first), row by row."""

    positions: np.ndarray  # (k, 2)
    stops: np.ndarray  # (k, 2) where each comes to rest
    velocities: np.ndarray  # (k, 2)
    commands: np.ndarray  # (k, 2)
    closing: np.ndarray  # (k,) bool: nobody flies it, so what its velocity closes counts (Near.uncommanded)


def avoided(near: Near, pads: dict[str, np.ndarray]) -> Avoided:
    """The flying neighbours, then still points: where each silent drone's vehicle is, where that
    is not already the point of its path kept clear, and the pads of those going home, theirs (a
    searcher over a neighbour's pad walled it off its pad, 260 below E_min when it landed)."""
    apart = np.any(near.resting != near.positions, axis=1)
    homing = [pads[i] for i, h in zip(near.ids, near.homing, strict=True) if h and i in pads]
    still = np.vstack([near.resting[near.silent & apart], np.array(homing).reshape(-1, 2)])
    nothing = np.zeros_like(still)
    return Avoided(
        np.vstack([near.positions[near.flying], still]), np.vstack([near.stops[near.flying], still]),
        np.vstack([near.velocities[near.flying], nothing]), np.vstack([near.commands[near.flying], nothing]),
        np.concatenate([near.uncommanded[near.flying], np.zeros(len(still), dtype=bool)]),
    )


ASK_EVERY = 5.0  # s: how often a silent neighbour is asked after, while it stays silent


class Neighbours:
    def __init__(
        self, own_id: str, R: float, max_age: float, order: SenderOrder, *, flying_altitude: float = 0.2,
        coast_s: float = 1.0, pads: dict[str, np.ndarray] | None = None,
        h_chg: Callable[[np.ndarray, np.ndarray, float], float] | None = None, failing_below: float = 0.0,
        region_of: Callable[[tuple[float, float]], tuple[int, int]] | None = None,
    ) -> None:
        """``flying_altitude``: above it a drone is in the air, and avoidance applies to it;
        ``coast_s``: how long a vehicle flies its last setpoint before it hovers; ``pads``: where
        each drone goes home to; ``h_chg``: eq. 10 of a position, a pad and a charge with the
        deployment's prior drain, by which a neighbour's failing certificate is checked against
        the charge and position its state gives (else a bare claim would move others aside);
        ``failing_below``: the h_chg under which it fails, minus one gauge step (``energy.gauge_step``):
        one riding h_chg = 0 dips that far at each whole percent, and the holder of an object and its
        heir left it for 5 s giving way to such a dip (a custody demo); ``region_of``: the region a
        position's state is put in (``Tiling.region_of``), for ``hear``."""
        self.own_id, self.R, self.max_age, self.order = own_id, R, max_age, order
        self.flying_altitude, self.coast_s = flying_altitude, coast_s
        self.pads = {k: np.asarray(v, dtype=float) for k, v in (pads or {}).items()}
        self.h_chg, self.failing_below = h_chg, failing_below
        self.region_of = region_of
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[DroneState, float]] = {}
        self._heard: frozenset[tuple[int, int]] | None = None  # the regions heard; None: all
        self._asked: dict[str, float] = {}  # silent drone → when it was last asked after (monotonic)
        self._replied: dict[str, tuple[int, float]] = {}  # drone → (seq, t) of the state a reply brought
        # drone → the state it was last heard with, fresh, before it left our hearing (``near``)
        self._left: dict[str, tuple[DroneState, float]] = {}

    def put(self, state: DroneState, received: float) -> Dropped | None:
        """Keep ``state`` (``received``: monotonic) if it is its sender's next; else why not.

        One heard live outside the regions we hear is its sender's first past their edge, put
        under the region it left (``companion.hearing``): it has left our hearing, and is not
        waited for (else its last state went stale, and it read as silent)."""
        return self._keep(state, received, live=True)

    def _keep(self, state: DroneState, received: float, live: bool) -> Dropped | None:
        if state.id == self.own_id:
            return None  # our own, heard back
        with self._lock:
            if self._replied.pop(state.id, None) == (state.seq, state.t):
                return None  # the state the station's reply brought, heard live after it: no replay
        refused = self.order.check(state.id, state.seq, state.t, state.pos, received)
        if refused is None:
            with self._lock:
                left = live and self._heard is not None and self.region_of is not None and self.region_of(state.pos) not in self._heard
                (self._left if left else self._latest)[state.id] = (state, received)
                (self._latest if left else self._left).pop(state.id, None)
        return refused

    def put_history(self, state: DroneState, received: float) -> Dropped | None:
        """A drone's latest state as the station replies with it (``received``: when it would
        have arrived); one no later than what we hold says nothing new, and is no fault. Later
        by its sender's time, not by its seq: a forged state with a huge seq must not keep the
        station's later word out (its order is ``SenderOrder``'s, as for any state)."""
        with self._lock:
            held, left = self._latest.get(state.id), self._left.get(state.id)
            if held is not None and held[0].t >= state.t:
                return None
            if left is not None and left[0].t >= state.t:
                # the station heard nothing later of it than we did before it left our hearing: it
                # fell silent after. What we heard is kept (its sender's order has it already: the
                # fault mission refused that reply as a replay, and the drone going home blind was
                # no obstacle to the one that had heard it last, 0.29 m apart); a reply older
                # still, the station having missed our last, says as much. A forger gains a real
                # drone where it was really heard, until the station's later word or its own
                self._latest[state.id] = self._left.pop(state.id)
                return None
        refused = self._keep(state, received, live=False)  # where it fell silent, heard or not
        if refused is None:
            with self._lock:
                self._replied[state.id] = (state.seq, state.t)
        return refused

    def hear(self, regions: set[tuple[int, int]]) -> None:
        """Hear ``regions`` only from now on (``region_of``)."""
        with self._lock:
            self._heard = frozenset(regions)

    def to_ask(self, now: float, named: Iterable[str] = (), hearing: tuple[np.ndarray, float] | None = None) -> list[str]:
        """The drones fallen silent, to ask the station after, each every ``ASK_EVERY`` at most:
        those silent here, those the station ``named`` silent that we hold nothing of, and those
        that left our hearing within ``hearing`` (centre, radius) and were heard no more since
        (``max_age``): one that fell silent just past the edge is then known from the station's reply (the same
        last state: silent) before the station names it, drone_timeout later."""
        with self._lock:
            silent = [d for d, (s, recv) in self._latest.items() if now - recv > self.max_age and s.alt > self.flying_altitude]
            if hearing is not None:
                centre, radius = hearing
                silent += [
                    d for d, (s, recv) in self._left.items() if now - recv > self.max_age and s.alt > self.flying_altitude
                    and math.hypot(s.pos[0] - centre[0], s.pos[1] - centre[1]) <= radius
                ]
            silent += [d for d in named if d not in self._latest and d not in silent and d != self.own_id]
            ask = [d for d in silent if now - self._asked.get(d, -math.inf) >= ASK_EVERY]
            self._asked = {d: now if d in ask else self._asked.get(d, -math.inf) for d in silent}
        return ask

    def near(self, p: np.ndarray, now: float) -> Near:
        """Fresh drones within 2R of ``p``; the rest are ignored (the paper's communication range).

        ``now`` is monotonic. Positions are carried forward along each drone's velocity for
        the time since its state arrived: a state is a control period or more old when used.
        """
        with self._lock:
            if self._heard is not None and self.region_of is not None:
                # heard fresh where we no longer listen: it left our hearing (our choice), it did not fall silent
                listened, where = self._heard, self.region_of
                for d in [d for d, (m, recv) in self._latest.items() if now - recv <= self.max_age and where(m.pos) not in listened]:
                    self._left[d] = self._latest.pop(d)
            heard = [
                (s, now - recv) for s, recv in self._latest.values() if now - recv <= self.max_age or s.alt > self.flying_altitude
            ]
        states = [s for s, _ in heard]
        silent = np.array([age > self.max_age for _, age in heard], dtype=bool)
        ages = np.array([age for _, age in heard]).reshape(-1, 1)
        positions = (np.array([s.pos for s in states], dtype=float).reshape(-1, 2)
                     + np.array([s.vel for s in states], dtype=float).reshape(-1, 2) * ages)
        resting = positions.copy()
        for k in np.flatnonzero(silent):
            positions[k], resting[k] = self._where_it_may_be(states[k], float(ages[k, 0]), p)
        keep = np.sum((positions - p) ** 2, axis=1) <= (2.0 * self.R) ** 2
        order = sorted(np.flatnonzero(keep), key=lambda k: states[k].id)
        states, positions, silent = [states[k] for k in order], positions[order].reshape(-1, 2), silent[order]
        resting = resting[order].reshape(-1, 2)
        flown = np.array([s.fsm.covers and not quiet for s, quiet in zip(states, silent, strict=True)], dtype=bool).reshape(-1, 1)
        flying = np.array([s.alt > self.flying_altitude or s.fsm is Fsm.TAKING_OFF for s in states], dtype=bool) | silent
        uncommanded = flying & ~silent & np.array([s.fsm is Fsm.OVERRIDDEN for s in states], dtype=bool)
        velocities = np.array([s.vel for s in states], dtype=float).reshape(-1, 2) * (flown | uncommanded.reshape(-1, 1))
        commands = np.array([s.cmd for s in states], dtype=float).reshape(-1, 2) * flown
        lag = np.array([s.tau for s in states]).reshape(-1, 1) * velocities * flown
        failing = [
            k for k, s in enumerate(states)
            if flying[k] and not silent[k] and s.id in self.pads and s.cert.h_chg is not None and s.cert.h_chg < self.failing_below
            and self.h_chg is not None and self.h_chg(np.asarray(s.pos), self.pads[s.id], s.E) < self.failing_below
        ]
        return Near(
            ids=tuple(s.id for s in states),
            positions=positions,
            covering=np.array([s.fsm.covers for s in states], dtype=bool) & ~silent,
            ties=np.array([s.id < self.own_id for s in states], dtype=bool),
            # a drone taking off is flying from the start: armed on its pad, it climbs any
            # moment, and one that others fly over then climbs into them (measured: 0.30 m)
            flying=flying,
            stops=positions + lag,
            homing=np.array([s.fsm in (Fsm.RETURNING, Fsm.LANDING) for s in states], dtype=bool) | silent,
            silent=silent,
            resting=resting,
            velocities=velocities,
            commands=commands,
            uncommanded=uncommanded,
            ways_home=np.array([[positions[k], self.pads[states[k].id]] for k in failing]).reshape(-1, 2, 2),
        )

    def _where_it_may_be(self, s: DroneState, age: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The point nearest ``p`` of a silent drone's path: from where it flies its last setpoint
        to (``age`` after its last state, ``coast_s`` at most), to where it comes to rest, to its
        pad (if known); and the point nearest ``p`` of that path without the way home, where its
        vehicle is now. Flying ``cmd`` from ``vel`` with lag τ and braking from ``cmd``, a
        first-order vehicle comes to rest at pos + cmd·coast + vel·τ; one its companion did not
        fly is taken to fly on at ``vel`` (never nearer than the coast's end, as before)."""
        pos, vel, cmd = (np.asarray(v, dtype=float) for v in (s.pos, s.vel, s.cmd))
        if not s.fsm.covers:  # not its companion's setpoints (a pilot, a failsafe, a take-off): it flies on as it was
            cmd = vel
        flown = min(age, self.coast_s)
        lagged = s.tau * -math.expm1(-flown / s.tau) if s.tau > 0 else 0.0  # τ(1 − e^(−t/τ)): what the lag has not flown
        path = [pos + cmd * flown + (vel - cmd) * lagged, pos + cmd * self.coast_s + vel * s.tau]
        if s.id in self.pads:
            path.append(self.pads[s.id])
        points = np.array(path)
        nearest, _ = nearest_on_segments(p, points[:-1], points[1:])
        return nearest[int(np.argmin(np.sum((nearest - p) ** 2, axis=1)))], nearest[0]
