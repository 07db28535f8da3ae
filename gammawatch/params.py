"""Validated parameters of the search model (docs/design.md §2–3, paper Table 1).

These are the values that the ground station and every companion must share; they travel
in the mission globals and are checked when a process starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ConfigError


def _require_finite(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{owner}.{name} must be a finite number, got {value!r}")


@dataclass(frozen=True, slots=True)
class Rates:
    """The two density rates, named for what they do (docs/design.md §2: the paper's δ̄, δ̲ named by role)."""

    decay: float = 1.0  # δ_decay: watched cells lose importance, dφ/dt = −δ_decay φ
    growth: float = 0.05  # δ_growth: unwatched cells regain it, dφ/dt = δ_growth (1 − φ)

    def __post_init__(self) -> None:
        _require_finite("rates", decay=self.decay, growth=self.growth)
        if self.decay <= 0 or self.growth <= 0:
            raise ConfigError(
                f"density rates must be positive (decay = {self.decay}, growth = {self.growth})"
            )


@dataclass(frozen=True, slots=True)
class SearchParams:
    """Footprint radius R, uncovered weight b, level γ, CBF gain k, density rates."""

    R: float = 0.6
    b: float = -1.0
    gamma: float = -2.0  # Table 1 (the experiment); the simulation of Section 5 used −4 and −2.5
    k: float = 0.3
    rates: Rates = Rates()

    def __post_init__(self) -> None:
        _require_finite("search", R=self.R, b=self.b, gamma=self.gamma, k=self.k)
        if self.R <= 0:
            raise ConfigError(f"search.R (footprint radius) must be positive, got {self.R}")
        if self.b > -self.R**2:
            # eq. 5 needs b ≤ −R²: an unwatched cell must cost at least as much as the
            # worst watched one, or J rewards leaving ground unwatched.
            raise ConfigError(f"search.b must be ≤ −R² = {-self.R**2:g}, got {self.b}")
        if self.gamma >= 0:
            raise ConfigError(f"search.gamma must be negative (J ≤ 0 always), got {self.gamma}")
        if self.k <= 0:
            raise ConfigError(f"search.k (class-K gain of h_J) must be positive, got {self.k}")
