"""The one pacing rule (``gammawatch.rate``), on clocks the test moves; ``AsyncTrigger`` waits on
asyncio's own timers, so its tests run on the wall clock and assert orderings, not durations."""

from __future__ import annotations

import asyncio

import pytest

from gammawatch.rate import AsyncRateLimiter, AsyncTrigger, Deadlines, RateLimiter


class StepClock:
    """Time that moves only when the loop body says it worked, or a limiter waits."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)

    async def pause(self, seconds: float) -> None:
        self.t += seconds


def test_deadlines_are_absolute_so_uneven_work_does_not_drift() -> None:
    clock = StepClock()
    limiter = RateLimiter(50.0, clock)
    for k in range(25):
        clock.t += 0.01 if k % 2 == 0 else 0.0  # uneven work within the period
        limiter.sleep()
    assert clock.t == pytest.approx(25 / 50.0)
    assert limiter.measured_period == pytest.approx(0.02)
    assert limiter.slack == pytest.approx(0.01)


def test_a_late_iteration_skips_the_missed_deadlines_and_stays_on_the_grid() -> None:
    clock = StepClock()
    limiter = RateLimiter(100.0, clock)
    limiter.sleep()  # t = 0.01
    clock.t += 0.055  # five and a half periods of work
    limiter.sleep()
    assert limiter.slack == pytest.approx(-0.045) and limiter.missed == 4
    assert clock.t == pytest.approx(0.065)  # less than a period behind the grid now: no wait
    limiter.sleep()
    assert clock.t == pytest.approx(0.07) and limiter.missed == 4  # on the grid, no burst of catch-ups


async def test_the_async_limiter_keeps_the_same_rule() -> None:
    clock = StepClock()
    limiter = AsyncRateLimiter(100.0, warn=False, clock=clock.now, pause=clock.pause)
    await limiter.sleep()
    clock.t += 0.055
    await limiter.sleep()
    assert limiter.missed == 4 and clock.t == pytest.approx(0.065)
    await limiter.sleep()
    assert clock.t == pytest.approx(0.07)
    for _ in range(3):
        clock.t += 0.004
        await limiter.sleep()
    assert clock.t == pytest.approx(0.10) and limiter.measured_period == pytest.approx(0.01)


def test_work_due_at_a_slower_rate_fires_once_per_period_however_late() -> None:
    every = Deadlines(0.5, start=0.0)
    fired = [t for t in (0.1, 0.49, 0.5, 0.6, 0.99, 1.0, 2.7, 2.8, 3.0) if every.due(t)]
    assert fired == [0.5, 1.0, 2.7, 3.0]  # 2.7: late by three deadlines, fired once
    assert every.missed == 2 and every.next == pytest.approx(3.5)


@pytest.mark.parametrize("frequency", [0.0, -1.0, float("nan"), float("inf")])
def test_frequency_must_be_a_positive_number(frequency: float) -> None:
    with pytest.raises(ValueError):
        RateLimiter(frequency, StepClock())
    with pytest.raises(ValueError):
        AsyncRateLimiter(frequency)


async def test_a_trigger_wakes_at_its_event_no_sooner_than_the_cap_and_without_one_at_the_watchdog() -> None:
    trigger, event = AsyncTrigger(10.0, 20.0, "test"), asyncio.Event()
    # an event 30 ms after the last wake: woken by it, long before the 100 ms watchdog
    asyncio.get_running_loop().call_later(0.03, event.set)
    await trigger.sleep(event)
    assert trigger.missed == 0 and not event.is_set()
    # events every 10 ms: woken by them, never sooner than 50 ms (the 20 Hz cap) apart
    async def burst() -> None:
        for _ in range(40):
            event.set()
            await asyncio.sleep(0.01)
    task = asyncio.create_task(burst())
    periods = []
    for _ in range(4):
        await trigger.sleep(event)
        periods.append(trigger.measured_period)
    await task
    assert trigger.missed == 0 and min(periods) >= 0.05 - 2e-3, periods
    # no event: the watchdog wakes it 100 ms after the last wake (at once: the burst ran on after
    # the fourth), and counts it
    event.clear()
    await trigger.sleep(event)
    assert trigger.missed == 1
    await trigger.sleep(event)
    assert trigger.missed == 2 and trigger.measured_period >= 0.1 - 2e-3


@pytest.mark.parametrize("frequency, cap", [(0.0, 10.0), (20.0, 10.0), (10.0, float("inf")), (float("nan"), 10.0)])
def test_a_trigger_needs_a_watchdog_rate_within_its_cap(frequency: float, cap: float) -> None:
    with pytest.raises(ValueError):
        AsyncTrigger(frequency, cap)
