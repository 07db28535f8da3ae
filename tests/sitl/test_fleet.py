"""The lock-step mission the planner flies (gammawatch.sitl.fleet): deterministic, charging, and
a certificate that says it is in force only when J ≥ γ."""

from __future__ import annotations

import numpy as np
import pytest

from gammawatch.sitl.demo import demo_deployment
from gammawatch.sitl.fleet import fly


@pytest.fixture(scope="module")
def cfg(tmp_path_factory: pytest.TempPathFactory):
    return demo_deployment(3, tmp_path_factory.mktemp("fleet"), 4.0)  # flights of 25 s, charges of 12


@pytest.fixture(scope="module")
def trace(cfg):
    return fly(cfg, -3.0, 120.0)


def test_the_same_mission_flies_the_same(cfg, trace) -> None:
    again = fly(cfg, -3.0, 120.0)
    np.testing.assert_array_equal(again.J, trace.J)
    np.testing.assert_array_equal(again.searching, trace.searching)


def test_every_drone_lands_charges_and_flies_again(cfg, trace) -> None:
    assert all(n >= 2 for n in trace.landings.values()), trace.landings
    # E_min as Algorithm 1 reads it, less the landing's descent over the pad at K_chg
    assert trace.min_E >= cfg.controller.E_min - cfg.controller.K_chg * cfg.rota.turnaround_s, trace.min_E
    assert trace.airborne.max() == 3 and trace.searching.max() >= 2


def test_in_force_means_J_at_or_above_the_level(trace) -> None:
    assert trace.in_force.any()  # it was in force at times, or this says nothing
    assert np.mean(trace.J[trace.in_force] >= trace.gamma) >= 0.999


def test_a_laxer_level_is_held_more_often(cfg, trace) -> None:
    lax = fly(cfg, -8.0, 120.0)
    assert lax.share_held(1) > trace.share_held(1)
    assert trace.level(1) <= trace.gamma or trace.share_held(1) >= 0.95
