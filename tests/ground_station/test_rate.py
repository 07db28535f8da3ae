import time

import pytest

from gammawatch.rate import AsyncRateLimiter


@pytest.mark.timeout(10)
async def test_deadlines_are_absolute_so_the_loop_does_not_drift():
    limiter = AsyncRateLimiter(50.0, warn=False)
    start = time.monotonic()
    for k in range(25):
        time.sleep(0.01 if k % 2 else 0.0)  # uneven work within the period
        await limiter.sleep()
    assert time.monotonic() - start == pytest.approx(25 / 50.0, abs=0.03)
    assert limiter.measured_period == pytest.approx(0.02, abs=0.015)


@pytest.mark.timeout(10)
async def test_a_late_iteration_skips_missed_ticks():
    limiter = AsyncRateLimiter(100.0, warn=False)
    await limiter.sleep()
    time.sleep(0.055)  # five and a half periods of work
    await limiter.sleep()
    assert limiter.slack < 0 and limiter.missed >= 4
    before = time.monotonic()
    await limiter.sleep()
    assert time.monotonic() - before < 0.02  # back on the grid, not a burst of catch-ups


def test_frequency_must_be_positive():
    with pytest.raises(ValueError):
        AsyncRateLimiter(0.0)
