"""A fixed-rate loop timer for asyncio, scheduled on absolute deadlines so it never drifts.

Modelled on upkie/loop-rate-limiters' ``AsyncRateLimiter``: ``await limiter.sleep()`` at the
end of each iteration waits until the next deadline ``t₀ + k·period``. It reports what the
operator wants to see of a control or integration loop: the ``measured_period`` between the
last two wake-ups and the ``slack`` (time left before the deadline when the iteration ended;
negative when the loop is late).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable

_log = logging.getLogger(__name__)


class AsyncRateLimiter:
    """Wake up every ``1 / frequency`` seconds on absolute deadlines.

    A late iteration does not shift later ones: the next deadline stays on the grid
    ``t₀ + k·period``. When more than a whole period was missed, the missed deadlines are
    skipped (counted in ``missed``) instead of firing a burst of catch-up iterations.
    """

    def __init__(
        self,
        frequency: float,
        name: str = "loop",
        *,
        warn: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (frequency > 0 and math.isfinite(frequency)):
            raise ValueError(f"{name}: frequency must be a positive number, got {frequency!r}")
        self.name = name
        self.period = 1.0 / frequency
        self.warn = warn
        self._clock = clock
        self._next = clock() + self.period
        self._last_wake: float | None = None
        self.measured_period = self.period
        self.slack = 0.0
        self.missed = 0

    @property
    def frequency(self) -> float:
        return 1.0 / self.period

    @property
    def next_tick(self) -> float:
        """The clock value of the next deadline."""
        return self._next

    async def sleep(self) -> None:
        """Wait for the next deadline and advance it by one period."""
        now = self._clock()
        self.slack = self._next - now
        if self.slack < -self.period:
            behind = math.floor(-self.slack / self.period)
            self.missed += behind
            self._next += behind * self.period
            if self.warn:
                _log.warning("%s is late by %.1f ms, skipped %d ticks", self.name, -1e3 * self.slack, behind)
        if self._next > now:
            await asyncio.sleep(self._next - now)
        else:
            await asyncio.sleep(0)  # still let other tasks run when late
        wake = self._clock()
        if self._last_wake is not None:
            self.measured_period = wake - self._last_wake
        self._last_wake = wake
        self._next += self.period
