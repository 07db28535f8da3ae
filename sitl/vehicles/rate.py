"""Loop pacing: a rate limiter that keeps a loop at a fixed frequency and says how well it does.

Modelled on upkie/loop-rate-limiters (``RateLimiter`` / ``AsyncRateLimiter``): ``period`` is the
target, ``measured_period`` the time between the last two ticks, ``slack`` how much time was left
before the deadline at the last tick (negative: the loop overran). A loop that overruns by more
than one period starts again from now rather than firing a burst of catch-up ticks.
"""

from __future__ import annotations

import asyncio

from .clock import Clock, RealTimeClock


class _Ticks:
    def __init__(self, frequency: float, clock: Clock | None) -> None:
        if not frequency > 0:
            raise ValueError(f"a rate limiter needs a positive frequency, got {frequency!r}")
        self.clock: Clock = clock or RealTimeClock()
        self.period = 1.0 / frequency
        self.measured_period = self.period
        self.slack = 0.0
        self.overruns = 0
        self.next_tick = self.clock.now() + self.period
        self._last_tick: float | None = None

    @property
    def frequency(self) -> float:
        return 1.0 / self.period

    def remaining(self) -> float:
        """Seconds left before the next tick (negative when late)."""
        return self.next_tick - self.clock.now()

    def _tick(self) -> None:
        now = self.clock.now()
        if self._last_tick is not None:
            self.measured_period = now - self._last_tick
        self._last_tick = now
        self.next_tick += self.period
        if self.next_tick < now:
            self.next_tick = now + self.period


class RateLimiter(_Ticks):
    """Blocking pacing for a thread's loop: call ``sleep()`` once per iteration."""

    def __init__(self, frequency: float, clock: Clock | None = None) -> None:
        super().__init__(frequency, clock)

    def sleep(self) -> None:
        self.slack = self.remaining()
        if self.slack < 0:
            self.overruns += 1
        else:
            self.clock.sleep_until(self.next_tick)
        self._tick()


class AsyncRateLimiter(_Ticks):
    """The same pacing for an asyncio task: ``await limiter.sleep()`` once per iteration."""

    def __init__(self, frequency: float) -> None:
        # asyncio.sleep waits wall-clock time, so this one always runs on the wall clock.
        super().__init__(frequency, RealTimeClock())

    async def sleep(self) -> None:
        self.slack = self.remaining()
        if self.slack < 0:
            self.overruns += 1
            await asyncio.sleep(0)
        else:
            await asyncio.sleep(self.slack)
        self._tick()
