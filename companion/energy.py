"""The battery as Algorithm 1 sees it: E in the mission's units, and K_chg estimated online.

Autopilots report the remaining charge in percent (ArduPilot: integrated current, whole
percents). ``E = percent / 100 · E_full``; with the defaults 100 % is E_max = 4000, the
paper's units. The drain rate K_chg of eq. 10 and 16 is the config's value until flight
shows the real one.
"""

from __future__ import annotations

import math
from collections import deque


def energy(percent: float, E_full: float) -> float:
    """E from a remaining percentage; NaN until the autopilot has reported one."""
    return percent / 100.0 * E_full if math.isfinite(percent) else math.nan


class DrainEstimator:
    """K_chg = −dE/dt in flight: a least-squares slope over a window, blended with the prior.

    The prior counts as ``prior_weight_s`` seconds of flight and every second flown since
    start as one more, so the estimate moves to the measured slope as evidence accumulates
    and whole-percent steps average out. A landing ends a window (charging is not draining)
    but not the evidence.
    """

    def __init__(self, prior: float, window_s: float = 30.0, prior_weight_s: float = 20.0) -> None:
        if not (prior > 0 and math.isfinite(prior)):
            raise ValueError(f"the K_chg prior must be a positive rate, got {prior!r}")
        self.prior, self.window_s, self.prior_weight_s = prior, window_s, prior_weight_s
        self._samples: deque[tuple[float, float]] = deque()
        self._last = prior
        self._flown = 0.0  # seconds of flight seen

    @property
    def value(self) -> float:
        return self._last

    def update(self, t: float, E: float, flying: bool) -> float:
        if not flying or not math.isfinite(E):
            self._samples.clear()
            return self._last
        if self._samples:
            self._flown += t - self._samples[-1][0]
        self._samples.append((t, E))
        while self._samples and t - self._samples[0][0] > self.window_s:
            self._samples.popleft()
        span = self._samples[-1][0] - self._samples[0][0] if self._samples else 0.0
        if span < 2.0 or len(self._samples) < 3:
            return self._last
        ts = [s[0] for s in self._samples]
        Es = [s[1] for s in self._samples]
        tm, Em = sum(ts) / len(ts), sum(Es) / len(Es)
        num = sum((a - tm) * (b - Em) for a, b in zip(ts, Es, strict=True))
        den = sum((a - tm) ** 2 for a in ts)
        slope = -num / den if den > 0 else self.prior
        measured = max(slope, 0.0)
        w = self._flown
        blended = (self.prior * self.prior_weight_s + measured * w) / (self.prior_weight_s + w)
        # never below a tenth of the prior: a stalled gauge must not promise endless flight
        self._last = max(blended, 0.1 * self.prior)
        return self._last
