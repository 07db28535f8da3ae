"""The other drones this one hears: kept if fresh, used only within 2R, as the paper does."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from gammawatch.protocol import DroneState


@dataclass(frozen=True, slots=True)
class Near:
    ids: tuple[str, ...]
    positions: np.ndarray  # (k, 2)
    covering: np.ndarray  # (k,) bool: in the partition (airborne, covering ground)
    ties: np.ndarray  # (k,) bool: their id sorts before ours, so tied cells are theirs
    flying: np.ndarray  # (k,) bool: off the ground, so avoidance applies


class Neighbours:
    def __init__(self, own_id: str, R: float, max_age: float) -> None:
        self.own_id, self.R, self.max_age = own_id, R, max_age
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[DroneState, float]] = {}

    def put(self, state: DroneState, received: float) -> None:
        if state.id == self.own_id:
            return
        with self._lock:
            old = self._latest.get(state.id)
            if old is None or state.seq > old[0].seq or state.t > old[0].t:
                self._latest[state.id] = (state, received)

    def near(self, p: np.ndarray, now: float, wall: float | None = None) -> Near:
        """Fresh drones within 2R of ``p``; the rest are ignored (the paper's communication range).

        ``now`` is monotonic (freshness); given ``wall`` (the clock of the messages' ``t``),
        positions are carried forward along each drone's velocity to that time, since a state
        is a control period or more old when it is used.
        """
        with self._lock:
            states = [s for s, heard in self._latest.values() if now - heard <= self.max_age]
        ahead = [max(0.0, min(wall - s.t, self.max_age)) if wall is not None else 0.0 for s in states]
        positions = np.array(
            [(s.pos[0] + s.vel[0] * dt, s.pos[1] + s.vel[1] * dt) for s, dt in zip(states, ahead, strict=True)],
            dtype=float,
        ).reshape(-1, 2)
        keep = np.sum((positions - p) ** 2, axis=1) <= (2.0 * self.R) ** 2
        order = sorted(np.flatnonzero(keep), key=lambda k: states[k].id)
        states, positions = [states[k] for k in order], positions[order].reshape(-1, 2)
        return Near(
            ids=tuple(s.id for s in states),
            positions=positions,
            covering=np.array([s.fsm.covers for s in states], dtype=bool),
            ties=np.array([s.id < self.own_id for s in states], dtype=bool),
            flying=np.array([s.alt > 0.2 for s in states], dtype=bool),
        )
