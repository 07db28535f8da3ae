"""Every parameter check of the model raises a ConfigError that names the value."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gammawatch import ConfigError, Field, Rates, SearchParams
from gammawatch.controller import QpParams


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"res": 0.0}, "res must be positive"),
        ({"res": -0.1}, "res must be positive"),
        ({"res": math.nan}, "finite"),
        ({"x_max": math.inf}, "finite"),
        ({"x_max": -1.999}, "smaller than one cell"),
        ({"y_max": -2.0}, "smaller than one cell"),
        ({"res": 0.03}, "not a whole number of cells"),
    ],
)
def test_field_refuses(kwargs: dict, message: str) -> None:
    args = {"x_min": -2.0, "x_max": 2.0, "y_min": -2.0, "y_max": 2.0, "res": 0.02} | kwargs
    with pytest.raises(ConfigError, match=message):
        Field(**args)


def test_field_grid() -> None:
    f = Field(-1.65, 1.65, -1.3, 1.3, 0.05)  # the experiment's 3.3 m × 2.6 m
    assert f.shape == (52, 66)
    assert f.area == pytest.approx(3.3 * 2.6)
    assert f.xs()[0] == pytest.approx(-1.625) and f.ys()[-1] == pytest.approx(1.275)
    assert f.contains(np.array([1.65, 0.0])) and not f.contains(np.array([1.66, 0.0]))
    assert not f.contains(np.array([1.6, 0.0]), margin=0.1)
    assert f.fingerprint() != Field(-1.65, 1.65, -1.3, 1.3, 0.1).fingerprint()


def test_window_is_local_and_clipped() -> None:
    small, large = Field(-2, 2, -2, 2, 0.02), Field(-500, 500, -500, 500, 0.02)
    p = np.array([0.3, -0.2])
    # (R + 2 res) either side, whatever the field: the cost of a cell does not grow with Q
    for field in (small, large):
        assert all(63 <= side <= 66 for side in field.window(p, 0.6).shape)
    corner = small.window(np.array([-2.0, -2.0]), 0.6)
    assert (corner.ix0, corner.iy0) == (0, 0) and corner.shape == (33, 33)
    outside = small.window(np.array([10.0, 10.0]), 0.6)
    assert outside.shape[0] == 0 or outside.shape[1] == 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"R": 0.0}, "R .* must be positive"),
        ({"R": -1.0}, "R .* must be positive"),
        ({"b": -0.35}, r"b must be ≤ −R²"),
        ({"gamma": 0.0}, "gamma must be negative"),
        ({"gamma": 1.0}, "gamma must be negative"),
        ({"k": 0.0}, "k .* must be positive"),
        ({"k": math.nan}, "finite"),
    ],
)
def test_search_params_refuse(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        SearchParams(**kwargs)


@pytest.mark.parametrize(("decay", "growth"), [(0.0, 0.05), (1.0, -0.05), (math.inf, 0.05)])
def test_rates_refuse(decay: float, growth: float) -> None:
    with pytest.raises(ConfigError):
        Rates(decay, growth)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"eps_lambda": -0.1},
        {"u_max": 0.0},
        {"u_max": math.inf},
        {"d_avd": 0.0},
        {"K_chg": -1.0},
        {"beta_avd": 0.0},
        {"fence_margin": -0.1},
        {"max_neighbours": -1},
    ],
)
def test_qp_params_refuse(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        QpParams(**kwargs)
