"""Fixed-rate loops on absolute deadlines, on an injected clock: the one pacing rule of every process.

Modelled on upkie/loop-rate-limiters. ``Deadlines`` is the grid ``t₀ + k·period`` and its one
catch-up rule: a loop late by a whole period or more skips the deadlines it missed (counted
in ``missed``) instead of firing a burst of catch-up iterations, and stays on the grid. On it:

* ``RateLimiter``: ``limiter.sleep()`` at the end of each iteration of a thread's loop (the
  simulator's, on a ``Clock`` that may be a lock-step one);
* ``AsyncRateLimiter``: ``await limiter.sleep()`` in an asyncio loop (companion, ground station);
* ``AsyncTrigger``: ``await trigger.sleep(event)`` in an asyncio loop that runs when something
  arrives (the companion's step on each new pose), capped in rate and with a watchdog period;
* ``Deadlines.due(now)``: work due at a slower rate within a faster loop (the ground station's
  tiles and snapshots);
* ``Throttle``: at most once per period for each key (a warning that would repeat at the tick
  rate), from any thread.

Each reports what an operator wants to see of a loop: ``measured_period`` between the last two
wake-ups and ``slack`` (time left before the deadline when the iteration ended; negative when late).
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Protocol

_log = logging.getLogger(__name__)


class Clock(Protocol):
    """Seconds on some monotonic scale, and a way to wait until a later time."""

    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...


class MonotonicClock:
    """``time.monotonic``, and ``time.sleep`` to wait."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)


class Deadlines:
    """The deadlines ``start + k·period`` (k ≥ 1), and how far a loop is behind them."""

    def __init__(self, period: float, start: float) -> None:
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"a period must be a positive number of seconds, got {period!r}")
        self.period = period
        self.next = start + period
        self.missed = 0

    def catch_up(self, now: float) -> int:
        """Skip the deadlines missed by a whole period or more; how many were skipped."""
        behind = math.floor((now - self.next) / self.period)
        if behind > 0:
            self.missed += behind
            self.next += behind * self.period
        return max(behind, 0)

    def due(self, now: float) -> bool:
        """Whether the next deadline has come; if so, the one after it is next."""
        if now < self.next:
            return False
        self.catch_up(now)
        self.next += self.period
        return True


class Throttle:
    """``throttle(key)`` is True for a key at most once per ``period``; safe from any thread."""

    def __init__(self, period: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period, self._clock = period, clock
        self._lock = threading.Lock()
        self._last: dict[object, float] = {}

    def __call__(self, key: object = None) -> bool:
        now = self._clock()
        with self._lock:
            if now - self._last.get(key, -math.inf) < self.period:
                return False
            self._last[key] = now
            return True


class _Limiter:
    """What both limiters share: the deadlines and the figures of the loop."""

    def __init__(self, frequency: float, name: str, now: float, warn: bool) -> None:
        if not (frequency > 0 and math.isfinite(frequency)):
            raise ValueError(f"{name}: frequency must be a positive number, got {frequency!r}")
        self.name, self.warn = name, warn
        self.deadlines = Deadlines(1.0 / frequency, now)
        self.measured_period = self.period
        self.slack = 0.0
        self._last_wake: float | None = None

    @property
    def period(self) -> float:
        return self.deadlines.period

    @property
    def frequency(self) -> float:
        return 1.0 / self.period

    @property
    def missed(self) -> int:
        return self.deadlines.missed

    @property
    def next_tick(self) -> float:
        """The clock value of the next deadline."""
        return self.deadlines.next

    def _before(self, now: float) -> float:
        """At the end of an iteration: the deadline to wait for."""
        self.slack = self.deadlines.next - now
        behind = self.deadlines.catch_up(now)
        if behind and self.warn:
            _log.warning("%s is late by %.1f ms, skipped %d ticks", self.name, -1e3 * self.slack, behind)
        return self.deadlines.next

    def _after(self, wake: float) -> None:
        if self._last_wake is not None:
            self.measured_period = wake - self._last_wake
        self._last_wake = wake
        self.deadlines.next += self.period


class RateLimiter(_Limiter):
    """Call ``sleep()`` once per iteration of a thread's loop."""

    def __init__(self, frequency: float, clock: Clock | None = None, name: str = "loop", *, warn: bool = False) -> None:
        self.clock: Clock = clock or MonotonicClock()
        super().__init__(frequency, name, self.clock.now(), warn)

    def sleep(self) -> None:
        self.clock.sleep_until(self._before(self.clock.now()))
        self._after(self.clock.now())


class AsyncRateLimiter(_Limiter):
    """``await sleep()`` once per iteration of an asyncio loop."""

    def __init__(
        self,
        frequency: float,
        name: str = "loop",
        *,
        warn: bool = True,
        clock: Callable[[], float] = time.monotonic,
        pause: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> None:
        """``pause(seconds)`` waits (``asyncio.sleep``; a test's own to run on its clock)."""
        self._clock, self._pause = clock, pause
        super().__init__(frequency, name, clock(), warn)

    async def sleep(self) -> None:
        """Wait for the next deadline and advance it by one period."""
        now = self._clock()
        deadline = self._before(now)
        await self._pause(max(deadline - now, 0.0))  # 0 when late: still let other tasks run
        self._after(self._clock())


class AsyncTrigger:
    """``await sleep(event)`` once per iteration: wakes when ``event`` is set (then clears it), but
    no sooner than ``1 / max_frequency`` after the last wake, and at the latest ``1 / frequency``
    after it (the watchdog), event or not.

    The companion's step waits for the next pose with it (issue 15): on the fixed grid of
    ``AsyncRateLimiter`` a setpoint left 11.5 ms (median) after the pose it was computed from
    arrived, waiting for the tick. The watchdog keeps setpoints flowing at the configured rate
    when poses stall; the cap keeps a burst of poses from running the step back to back.
    ``measured_period`` and ``missed`` (watchdog wakes) are what an operator wants to see.
    """

    def __init__(
        self, frequency: float, max_frequency: float, name: str = "loop", *, clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (0 < frequency <= max_frequency and math.isfinite(max_frequency)):
            raise ValueError(f"{name}: need 0 < frequency ≤ max_frequency, got {frequency!r} and {max_frequency!r}")
        self.name, self._clock = name, clock
        self.period, self.min_gap = 1.0 / frequency, 1.0 / max_frequency
        self.measured_period = self.period
        self.missed = 0  # wakes by the watchdog: no event within the period
        self._last_wake = clock()

    @property
    def next_tick(self) -> float:
        """The clock value of the watchdog's next wake."""
        return self._last_wake + self.period

    async def sleep(self, event: asyncio.Event) -> None:
        earliest = self._last_wake + self.min_gap
        if (gap := earliest - self._clock()) > 0:
            await asyncio.sleep(gap)
        if not event.is_set():  # (wait_for gives up at once on a timeout ≤ 0, set or not)
            try:
                await asyncio.wait_for(event.wait(), max(self.next_tick - self._clock(), 0.0))
            except TimeoutError:
                if not event.is_set():  # (set in the same turn of the loop as the timeout: not missed)
                    self.missed += 1
        event.clear()
        wake = self._clock()
        self.measured_period, self._last_wake = wake - self._last_wake, wake
