"""Breaches of the field: drones whose accepted states lie outside Q (issue 10).

A state up to ``field.outside_slack`` outside Q is believed (``Validator``): the drone stays in
the partition, in every neighbour's avoidance rows and in the record, and its own fence rows
bring it back. ``Breaches`` is what the station counts of it, per drone, from the states it
accepts, at their receipt times (one clock for every drone, as the mission figures use):

* a **breach** starts with a state outside Q (``Field.contains`` is False) after states inside;
  it ends once the drone's states have stayed inside for ``settle_s``, so a drone flickering
  across the line is one breach, not one per state. Its duration runs from the first state
  outside to the first state of the return that held;
* **seconds outside**: the time from each state outside to the drone's next state, summed (the
  definition of the mission figures' ``time_outside_field_s``);
* the **largest distance outside**: the Euclidean distance from the position to Q.

``state`` returns what a caller should say: a ``Breach`` when one starts (``back`` is None) and
the same breach, completed, when it ends. The ground station logs and records these; the
mission figures replay the record through the same object.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace

from gammawatch.field import Field

SETTLE_S = 0.5  # s inside Q that end a breach


def distance_outside(field: Field, p: tuple[float, float]) -> float:
    """The distance from ``p`` to Q (m); 0 inside or on its edge."""
    x, y = p
    dx = max(field.x_min - x, 0.0, x - field.x_max)
    dy = max(field.y_min - y, 0.0, y - field.y_max)
    return math.hypot(dx, dy)


@dataclass(frozen=True, slots=True)
class Breach:
    """One excursion of a drone outside Q."""

    drone: str
    count: int  # the drone's breaches so far, this one included
    t: float  # receipt time of its first state outside
    pos: tuple[float, float]  # that state's position
    outside_m: float  # and its distance outside
    largest_m: float  # the largest distance outside during the breach (so far)
    back: float | None = None  # receipt time of the first state of the return that held
    back_pos: tuple[float, float] | None = None

    @property
    def duration(self) -> float | None:
        return None if self.back is None else self.back - self.t


@dataclass(slots=True)
class _Drone:
    count: int = 0
    seconds: float = 0.0  # outside, summed
    largest_m: float = 0.0  # over every breach
    last: tuple[float, float] | None = None  # receipt time and distance outside of its latest state
    open: Breach | None = None  # the breach under way
    inside_since: tuple[float, tuple[float, float]] | None = None  # first state inside during it


class Breaches:
    """Per-drone breach counters; ``state`` may be called from any thread."""

    def __init__(self, field: Field, settle_s: float = SETTLE_S) -> None:
        self.field, self.settle_s = field, settle_s
        self._lock = threading.Lock()
        self._drones: dict[str, _Drone] = {}

    def state(self, drone: str, pos: tuple[float, float], recv: float) -> Breach | None:
        """Take an accepted state of ``drone`` at ``pos``, received at ``recv`` (in receipt order).

        Returns the breach that started (``back`` None) or ended with it, else None.
        """
        out = distance_outside(self.field, pos)
        with self._lock:
            d = self._drones.setdefault(drone, _Drone())
            if d.last is not None and d.last[1] > 0.0:
                d.seconds += max(recv - d.last[0], 0.0)
            d.last = (recv, out)
            if out > 0.0:
                d.largest_m = max(d.largest_m, out)
                d.inside_since = None
                if d.open is None:
                    d.count += 1
                    d.open = Breach(drone, d.count, recv, pos, out, out)
                    return d.open
                if out > d.open.largest_m:
                    d.open = replace(d.open, largest_m=out)
                return None
            if d.open is None:
                return None
            if d.inside_since is None:
                d.inside_since = (recv, pos)
            if recv - d.inside_since[0] < self.settle_s:
                return None
            ended = replace(d.open, back=d.inside_since[0], back_pos=d.inside_since[1])
            d.open, d.inside_since = None, None
            return ended

    # --- what it says

    def counts(self) -> dict[str, int]:
        """Breaches per drone (drones with none left out)."""
        with self._lock:
            return {k: d.count for k, d in sorted(self._drones.items()) if d.count}

    def seconds(self) -> dict[str, float]:
        """Seconds outside per drone (drones with no breach left out)."""
        with self._lock:
            return {k: d.seconds for k, d in sorted(self._drones.items()) if d.count}

    def largest(self) -> dict[str, float]:
        """The largest distance outside per drone (m; drones with no breach left out)."""
        with self._lock:
            return {k: d.largest_m for k, d in sorted(self._drones.items()) if d.count}

    def summary(self) -> dict[str, dict]:
        """``{"breaches": …, "outside_s": …, "max_outside_m": …}``, per drone, for the record's counts."""
        return {
            "breaches": self.counts(),
            "outside_s": {k: round(v, 3) for k, v in self.seconds().items()},
            "max_outside_m": {k: round(v, 4) for k, v in self.largest().items()},
        }


def outside_text(outside: dict[str, float]) -> str:
    """``outside Q: d1 0.31 m, d3 0.05 m`` (empty with nobody outside)."""
    if not outside:
        return ""
    return "outside Q: " + ", ".join(f"{k} {m:.2f} m" for k, m in sorted(outside.items()))
