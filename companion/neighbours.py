"""The other drones this one hears: kept if fresh, used only within 2R, as the paper does.

Freshness and order are the receiver's: a state is kept only as its sender's plausible next
(``SenderOrder``), expires ``max_age`` after it arrived, and is carried forward along its
velocity for the time since it arrived.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from gammawatch.protocol import DroneState, Dropped, Fsm, SenderOrder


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


class Neighbours:
    def __init__(
        self, own_id: str, R: float, max_age: float, order: SenderOrder, *, flying_altitude: float = 0.2,
    ) -> None:
        """``flying_altitude``: above it a drone is in the air, and avoidance applies to it."""
        self.own_id, self.R, self.max_age, self.order = own_id, R, max_age, order
        self.flying_altitude = flying_altitude
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[DroneState, float]] = {}

    def put(self, state: DroneState, received: float) -> Dropped | None:
        """Keep ``state`` (``received``: monotonic) if it is its sender's next; else why not."""
        if state.id == self.own_id:
            return None  # our own, heard back
        refused = self.order.check(state.id, state.seq, state.t, state.pos, received)
        if refused is None:
            with self._lock:
                self._latest[state.id] = (state, received)
        return refused

    def near(self, p: np.ndarray, now: float) -> Near:
        """Fresh drones within 2R of ``p``; the rest are ignored (the paper's communication range).

        ``now`` is monotonic. Positions are carried forward along each drone's velocity for
        the time since its state arrived: a state is a control period or more old when used.
        """
        with self._lock:
            heard = [(s, now - recv) for s, recv in self._latest.values() if now - recv <= self.max_age]
        states = [s for s, _ in heard]
        positions = np.array(
            [(s.pos[0] + s.vel[0] * age, s.pos[1] + s.vel[1] * age) for s, age in heard], dtype=float,
        ).reshape(-1, 2)
        keep = np.sum((positions - p) ** 2, axis=1) <= (2.0 * self.R) ** 2
        order = sorted(np.flatnonzero(keep), key=lambda k: states[k].id)
        states, positions = [states[k] for k in order], positions[order].reshape(-1, 2)
        lag = np.array([[s.tau * s.vel[0], s.tau * s.vel[1]] if s.fsm.covers else [0.0, 0.0] for s in states]).reshape(-1, 2)
        return Near(
            ids=tuple(s.id for s in states),
            positions=positions,
            covering=np.array([s.fsm.covers for s in states], dtype=bool),
            ties=np.array([s.id < self.own_id for s in states], dtype=bool),
            # a drone taking off is flying from the start: armed on its pad, it climbs any
            # moment, and one that others fly over then climbs into them (measured: 0.30 m)
            flying=np.array([s.alt > self.flying_altitude or s.fsm is Fsm.TAKING_OFF for s in states], dtype=bool),
            stops=positions + lag,
            homing=np.array([s.fsm in (Fsm.RETURNING, Fsm.LANDING) for s in states], dtype=bool),
        )
