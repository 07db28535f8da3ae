"""Loop pacing for a thread: a blocking rate limiter on an injectable clock.

The asyncio twin is ``gammawatch.rate.AsyncRateLimiter``; this one is for the simulator's own
thread, and runs on a ``LockStepClock`` too. Modelled on upkie/loop-rate-limiters: ``period`` is the
target, ``measured_period`` the time between the last two ticks, ``slack`` how much time was left
before the deadline at the last tick (negative: the loop overran). A loop that overruns by more
than one period starts again from now rather than firing a burst of catch-up ticks.
"""

from __future__ import annotations

from .clock import Clock, RealTimeClock


class RateLimiter:
    """Call ``sleep()`` once per iteration of the loop."""

    def __init__(self, frequency: float, clock: Clock | None = None) -> None:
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

    def sleep(self) -> None:
        self.slack = self.remaining()
        if self.slack < 0:
            self.overruns += 1
        else:
            self.clock.sleep_until(self.next_tick)
        self._tick()
