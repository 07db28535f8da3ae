"""Fixtures of the model tests: fields and smooth densities built from a seed."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from gammawatch.field import Field


def smooth_phi(field: Field, seed: int) -> np.ndarray:
    """A smooth density in (0, 1): a few random low-frequency waves."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(field.xs(), field.ys())
    phi = np.full(field.shape, 0.5)
    for _ in range(4):
        kx, ky, ph = rng.uniform(0.5, 2.5), rng.uniform(0.5, 2.5), rng.uniform(0, 2 * np.pi)
        phi += rng.uniform(0.05, 0.1) * np.sin(kx * x + ph) * np.cos(ky * y - ph)
    return np.clip(phi, 0.01, 0.99)


@pytest.fixture
def smooth() -> Callable[[Field, int], np.ndarray]:
    return smooth_phi


@pytest.fixture
def fine_field() -> Field:
    return Field(-2.0, 2.0, -2.0, 2.0, 0.005)
