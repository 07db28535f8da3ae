"""Where the simulator's time comes from: the wall clock, or a clock that tests advance by hand.

Every part of the simulator reads time only through one of these objects, so a lock-step run
(the test advances the clock, then steps the server) is deterministic for the same inputs.
"""

from __future__ import annotations

import time

from gammawatch.rate import Clock

__all__ = ["Clock", "LockStepClock", "RealTimeClock"]


class RealTimeClock:
    """Monotonic wall-clock time, counted from the clock's creation."""

    def __init__(self) -> None:
        self._start = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._start

    def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0:
            time.sleep(delay)


class LockStepClock:
    """Time that moves only when told to: waiting until ``t`` simply jumps there."""

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)

    def now(self) -> float:
        return self._now

    def advance(self, dt: float) -> float:
        if dt < 0:
            raise ValueError(f"a clock cannot go back in time (dt = {dt})")
        self._now += dt
        return self._now

    def sleep_until(self, t: float) -> None:
        self._now = max(self._now, t)
