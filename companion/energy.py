"""The battery as Algorithm 1 sees it: E in the mission's units, and K_chg estimated online.

Autopilots report the remaining charge in percent (ArduPilot: integrated current, whole
percents). ``E = percent / 100 · E_full``; with the defaults 100 % is E_max = 4000, the
paper's units. The drain rate K_chg of eq. 10 and 16 is the config's value until flight
shows the real one.
"""

from __future__ import annotations

import math
from collections import deque


def gauge_step(E_full: float) -> float:
    """E of one percent: the resolution of every MAVLink gauge (``battery_remaining`` is a whole
    percent). A drone riding its energy row's boundary (h_chg = 0) dips this far below it at
    each step of the gauge, and climbs back as the row pulls it home: no certificate failed."""
    return E_full / 100.0


def energy(percent: float, E_full: float) -> float:
    """E from a remaining percentage; NaN until the autopilot has reported one."""
    return percent / 100.0 * E_full if math.isfinite(percent) else math.nan


class DrainEstimator:
    """K_chg = −dE/dt in flight: a least-squares slope over a window, blended with the prior.

    The prior counts as ``prior_weight_s`` seconds of flight and every second flown since
    start as one more, so the estimate moves to the measured slope as evidence accumulates
    and whole-percent steps average out. A landing ends a window (charging is not draining)
    but not the evidence.

    The blend may make a drain look faster than measured, never slower: once the window spans
    ``trusted_span_s`` the estimate is at least the measured slope. Algorithm 1's reserves and
    the energy row read it, and a prior that lags a pack draining twice as fast as the config
    says had it land from E_min + 80 where E_min + 150 was needed (the fault tests: 1275 aloft,
    the autopilot's own failsafe level).
    """

    def __init__(
        self, prior: float, window_s: float = 30.0, prior_weight_s: float = 20.0, trusted_span_s: float = 10.0,
    ) -> None:
        if not (prior > 0 and math.isfinite(prior)):
            raise ValueError(f"the K_chg prior must be a positive rate, got {prior!r}")
        self.prior, self.window_s, self.prior_weight_s, self.trusted_span_s = prior, window_s, prior_weight_s, trusted_span_s
        self._samples: deque[tuple[float, float]] = deque()  # (t − t0, E)
        # running sums of the window (n, Σt, ΣE, Σt², ΣtE): a tick costs O(1), not O(window)
        self._sums = [0, 0.0, 0.0, 0.0, 0.0]
        self._t0 = 0.0  # times are kept relative to the window's start, so the sums stay small
        self._last = prior
        self._flown = 0.0  # seconds of flight seen

    @property
    def value(self) -> float:
        return self._last

    def _add(self, t: float, E: float, sign: int) -> None:
        s = self._sums
        s[0] += sign
        s[1] += sign * t
        s[2] += sign * E
        s[3] += sign * t * t
        s[4] += sign * t * E

    def update(self, t: float, E: float, flying: bool) -> float:
        if not flying or not math.isfinite(E):
            self._samples.clear()
            self._sums = [0, 0.0, 0.0, 0.0, 0.0]
            return self._last
        if self._samples:
            self._flown += t - self._t0 - self._samples[-1][0]
        else:
            self._t0 = t
        sample = (t - self._t0, E)
        self._samples.append(sample)
        self._add(*sample, 1)
        while sample[0] - self._samples[0][0] > self.window_s:
            self._add(*self._samples.popleft(), -1)
        n, st, sE, stt, stE = self._sums
        span = sample[0] - self._samples[0][0]
        if span < 2.0 or n < 3:
            return self._last
        den = stt - st * st / n
        slope = -(stE - st * sE / n) / den if den > 0 else self.prior
        measured = max(slope, 0.0)
        w = self._flown
        blended = (self.prior * self.prior_weight_s + measured * w) / (self.prior_weight_s + w)
        trusted = measured if span >= self.trusted_span_s else 0.0
        # never below a tenth of the prior: a stalled gauge must not promise endless flight
        self._last = max(blended, trusted, 0.1 * self.prior)
        return self._last
