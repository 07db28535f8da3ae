"""The vehicle's velocity response (gammawatch.response): identified from flight, and the
stopping point that makes the single-integrator rows hold on a lagging vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gammawatch.errors import ConfigError
from gammawatch.response import Response, ResponseEstimator, VelocityError, flown_against
from gammawatch.sitl.vehicles.dynamics import Dynamics, DynamicsConfig

PERIOD, TICK = 0.05, 0.01  # the companion's control period, the simulator's step


def fly(config: DynamicsConfig, estimator: ResponseEstimator, seconds: float, seed: int = 0) -> Response:
    """Random velocity steps (every second) flown through ``config``'s response at 20 Hz."""
    rng = np.random.default_rng(seed)
    d = Dynamics(config, (0.0, 0.0, 1.0), 0.0)
    u, v_before = np.zeros(2), np.zeros(2)
    steps = round(PERIOD / TICK)
    for k in range(int(seconds / PERIOD)):
        if k % 20 == 0:
            u = rng.uniform(-0.25, 0.25, size=2)
        v_before = d.velocity[:2].copy()
        for _ in range(steps):
            d.step(TICK, np.r_[u, 0.0], None)
        estimator.update(PERIOD, u, v_before, d.velocity[:2].copy())
    return estimator.value


@pytest.mark.parametrize("tau", [0.15, 0.3, 0.8])
def test_a_first_order_time_constant_is_found_from_a_wrong_prior(tau: float) -> None:
    est = ResponseEstimator(0.5, u_max=0.3, period=PERIOD)
    found = fly(DynamicsConfig(time_constant_s=tau, max_accel=50.0), est, 60.0)
    assert found.tau == pytest.approx(tau, rel=0.1)  # the prior (0.5 s) still weighs a little
    assert found.overshoot < 0.05  # a first-order loop never goes faster than it was told (but a 5 % tail)


def test_an_underdamped_response_shows_overshoot_and_a_longer_lag() -> None:
    est = ResponseEstimator(0.3, u_max=0.3, period=PERIOD)
    found = fly(DynamicsConfig(response="second", damping=0.5), est, 60.0)
    assert found.overshoot > 0.08  # ζ = 0.5 overshoots a step by 16 %
    assert found.tau > 0.3  # its slow start reads as more lag: the stopping point leads further


def test_an_underdamped_vehicle_told_less_by_what_it_overshoots_stays_near_its_speed_through_reversals() -> None:
    """Full-speed starts, reversals, turns and diagonals, each commanded at u_max / (1 + overshoot)
    as the QP's limit says (companion.control): once the first start from rest has shown the
    overshoot, no later manoeuvre, a reversal twice that step included, goes much past u_max."""
    u_max = 0.3
    est = ResponseEstimator(0.3, u_max=u_max, period=PERIOD)
    d = Dynamics(DynamicsConfig(response="second", damping=0.5), (0.0, 0.0, 1.0), 0.0)
    headings = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [0.7071, 0.7071], [-0.7071, -0.7071]])
    speeds = []
    for k in range(int(40 / PERIOD)):
        u = headings[(k // 40) % len(headings)] * u_max / (1.0 + est.value.overshoot)
        v_before = d.velocity[:2].copy()
        for _ in range(round(PERIOD / TICK)):
            d.step(TICK, np.r_[u, 0.0], None)
        est.update(PERIOD, u, v_before, d.velocity[:2].copy())
        speeds.append(float(np.hypot(*d.velocity[:2])))
    first, after = max(speeds[:40]), max(speeds[40:])
    assert first <= u_max * 1.17, first  # the first start: a 16 % step overshoot, before it is known
    assert after <= u_max * 1.1, after  # read off the step alone, the reversals reach 15 % over


def test_the_overshoot_learned_on_a_start_still_holds_a_reversal_after_a_minute_of_smooth_flight() -> None:
    """A start from rest, then a minute of a slowly turning heading (no step to read the overshoot
    from), then a full reversal: what the start showed still tells the vehicle less. Faded with
    time instead, it had let the demo's first reversal after a smooth search fly 0.358 m/s."""
    u_max = 0.3
    est = ResponseEstimator(0.3, u_max=u_max, period=PERIOD)
    d = Dynamics(DynamicsConfig(response="second", damping=0.5), (0.0, 0.0, 1.0), 0.0)
    speeds = []
    for k in range(int(70 / PERIOD)):
        t = k * PERIOD
        heading = 2.0 * np.pi * min(t, 62.0) / 60.0 + (np.pi if t >= 62.0 else 0.0)  # the reversal at 62 s
        u = np.array([np.cos(heading), np.sin(heading)]) * u_max / (1.0 + est.value.overshoot)
        v_before = d.velocity[:2].copy()
        for _ in range(round(PERIOD / TICK)):
            d.step(TICK, np.r_[u, 0.0], None)
        est.update(PERIOD, u, v_before, d.velocity[:2].copy())
        speeds.append(float(np.hypot(*d.velocity[:2])))
    assert max(speeds[round(62 / PERIOD):]) <= u_max * 1.1, max(speeds[round(62 / PERIOD):])


@pytest.mark.parametrize("prior", [0.0, 2.0 * DynamicsConfig(response="second").step_overshoot])
def test_a_vehicle_declared_to_overshoot_is_told_less_from_its_first_reversal(prior: float) -> None:
    """A smooth start (a 3 s ramp: no step shows the overshoot), then a reversal. Unknown, the
    overshoot is read only off the reversal itself, which flies 27 % over u_max; declared as the
    loop's (``companion.response.overshoot``: a reversal adds twice a step's 16 %), the vehicle is
    told less from the start and the reversal stays at u_max."""
    u_max = 0.3
    est = ResponseEstimator(0.3, u_max=u_max, period=PERIOD, prior_overshoot=prior)
    d = Dynamics(DynamicsConfig(response="second", damping=0.5), (0.0, 0.0, 1.0), 0.0)
    speeds = []
    for k in range(int(10 / PERIOD)):
        t = k * PERIOD
        u = np.array([1.0 if t < 6.0 else -1.0, 0.0]) * min(1.0, t / 3.0) * u_max / (1.0 + est.value.overshoot)
        v_before = d.velocity[:2].copy()
        for _ in range(round(PERIOD / TICK)):
            d.step(TICK, np.r_[u, 0.0], None)
        est.update(PERIOD, u, v_before, d.velocity[:2].copy())
        speeds.append(float(np.hypot(*d.velocity[:2])))
    reversal = max(speeds[round(6.0 / PERIOD):])
    if prior == 0.0:
        assert reversal > u_max * 1.2, reversal  # what the prior is for
    else:
        assert reversal <= u_max * 1.02, reversal


def test_a_prior_overshoot_beyond_its_ceiling_is_refused() -> None:
    with pytest.raises(ConfigError, match="overshoot"):
        ResponseEstimator(0.3, u_max=0.3, max_overshoot=0.3, prior_overshoot=0.4)


def test_a_vehicle_pushed_about_while_told_to_stay_shows_no_overshoot() -> None:
    """Told to hover (u = 0) while a gust or a take-off drift carries it at 0.1 m/s: nothing it was
    told explains that speed, so it reads as no overshoot, not as a loop that overshoots 100 %."""
    est = ResponseEstimator(0.3, u_max=0.3, period=PERIOD)
    for k in range(200):
        drift = 0.1 * min(1.0, k / 20)
        est.update(PERIOD, np.zeros(2), np.array([drift, 0.0]), np.array([drift + 0.005, 0.0]))
    assert est.value.overshoot == 0.0


def test_the_estimate_stays_within_its_bounds_and_ignores_bad_samples() -> None:
    est = ResponseEstimator(0.3, u_max=0.3, tau_min=0.1, tau_max=1.0, period=PERIOD)
    for _ in range(2000):  # a vehicle that never moves however it is told: infinitely slow
        est.update(PERIOD, np.array([0.3, 0.0]), np.zeros(2), np.zeros(2))
    assert est.value.tau == pytest.approx(1.0)
    before = est.value
    assert est.update(PERIOD, np.array([np.nan, 0.0]), np.zeros(2), np.zeros(2)) == before
    assert est.update(0.0, np.zeros(2), np.zeros(2), np.ones(2)) == before
    with pytest.raises(ConfigError):
        ResponseEstimator(2.0, u_max=0.3, tau_max=1.0)


def test_the_stopping_point_moves_as_the_command_says() -> None:
    """ṡ = u for a first-order loop: s = p + τ v advances by exactly ∫u, however v lags."""
    tau = 0.3
    d = Dynamics(DynamicsConfig(time_constant_s=tau, max_accel=50.0), (0.0, 0.0, 1.0), 0.0)
    r = Response(tau)
    s0 = r.stopping_point(d.position[:2].copy(), d.velocity[:2].copy())
    travelled = np.zeros(2)
    rng = np.random.default_rng(1)
    for _ in range(40):
        u = rng.uniform(-0.3, 0.3, size=2)
        for _ in range(10):
            d.step(0.001, np.r_[u, 0.0], None)
            travelled += u * 0.001
    s1 = r.stopping_point(d.position[:2].copy(), d.velocity[:2].copy())
    np.testing.assert_allclose(s1 - s0, travelled, atol=2e-3)


def wander(
    bias: np.ndarray, sigma: float, seconds: float, seed: int = 0, est: VelocityError | None = None, t: float = 0.0,
    correction: np.ndarray | None = None,
) -> VelocityError:
    """A vehicle flying circles at 0.25 m/s whose reported velocity is off by ``bias`` and whose
    reported position has noise ``sigma``, sampled at 20 Hz with jittered arrival times from ``t``;
    ``correction``: what its companion flies against the bias meanwhile."""
    rng = np.random.default_rng(seed)
    est = VelocityError(window_s=3.0, limit=0.1, hold_s=0.0) if est is None else est
    for _ in range(int(seconds * 20)):
        t += rng.uniform(0.04, 0.06)
        true_p = 0.25 / 0.5 * np.array([np.sin(0.5 * t), -np.cos(0.5 * t)])
        true_v = 0.25 * np.array([np.cos(0.5 * t), np.sin(0.5 * t)])
        est.update(t, true_p + rng.normal(0.0, sigma, 2) if sigma else true_p, true_v + bias, correction)
    return est


def test_the_bias_flown_against_is_the_windows_own_and_the_velocity_error_is_what_it_leaves() -> None:
    b = np.array([0.06, -0.08])  # reported minus flown: b̂ = (∫v dt − Δp) / T
    est = wander(b, 0.0, 10.0)
    np.testing.assert_allclose(est.bias, b, atol=0.003)
    assert est.value == pytest.approx(0.1, abs=0.003)  # nothing flown against it: δ is the bias
    assert wander(b, 0.0, 10.0, correction=b).value < 0.003  # all of it flown against: none left
    assert wander(b, 0.0, 10.0, correction=0.5 * b).value == pytest.approx(0.05, abs=0.003)  # half
    assert wander(b, 0.0, 10.0, correction=-b).value == 0.1  # the wrong way: twice the bias, at the cap
    est.reset()  # landed: no bias until half a window is in again
    assert not est.bias.any()
    assert wander(b, 0.0, 10.0, correction=np.array([np.nan, 0.0])).value == 0.0  # a bad sample changes nothing


def test_a_setpoint_flown_against_the_bias_is_bounded_by_the_correction_limit_alone() -> None:
    u, b = np.array([0.1, 0.0]), np.array([0.0, 0.3])
    np.testing.assert_allclose(flown_against(u, b, 0.0), u)  # off
    np.testing.assert_allclose(flown_against(u, b, 0.2), [0.1, 0.2])  # the bias cut to the limit
    np.testing.assert_allclose(flown_against(u, 0.1 * b, 0.2), [0.1, 0.03])  # within it: all of it
    # not cut to u_max: the vehicle truly flies u, the setpoint is its estimate's (a way back
    # beside a task, with the bias at 0.17 m/s outward, PX4 SITL)
    np.testing.assert_allclose(flown_against(np.array([-0.139, 0.25]), np.array([-0.17, 0.0]), 0.2), [-0.309, 0.25])
    np.testing.assert_allclose(flown_against(u, np.zeros(2), 0.2), u)


def test_the_velocity_error_is_the_reported_velocitys_drift_from_the_positions_motion() -> None:
    assert wander(np.zeros(2), 0.0, 10.0).value < 0.002  # unbiased: nothing, trapezoid error aside
    assert wander(np.array([0.03, -0.04]), 0.0, 10.0).value == pytest.approx(0.05, abs=0.003)  # PX4 SITL's size
    assert wander(np.zeros(2), 0.02, 10.0).value < 0.03  # SITL's 2 cm of position noise: ~√2 σ / T
    assert wander(np.array([0.3, 0.0]), 0.0, 10.0).value == 0.1  # bounded: at most the configured limit
    est = wander(np.array([0.05, 0.0]), 0.0, 1.0)
    assert est.value == 0.0  # half a window in at least before it says anything
    assert est.update(float("nan"), np.zeros(2), np.zeros(2)) == 0.0  # bad samples change nothing
    assert est.update(2.0, np.array([np.inf, 0.0]), np.zeros(2)) == 0.0
    with pytest.raises(ConfigError):
        VelocityError(window_s=0.0)


def test_the_velocity_error_holds_the_largest_of_the_last_hold_of_flight_across_landings() -> None:
    est = wander(np.array([0.08, 0.0]), 0.0, 10.0, est=VelocityError(window_s=3.0, limit=0.1, hold_s=30.0))
    assert est.value == pytest.approx(0.08, abs=0.003)
    wander(np.zeros(2), 0.0, 10.0, est=est, t=10.0)  # the bias gone: 10 s of flight later, still held
    assert est.value == pytest.approx(0.08, abs=0.003)
    est.reset()  # landed: a minute on the pad shows and forgets nothing
    wander(np.array([0.0, 0.03]), 0.0, 15.0, est=est, t=80.0)  # 25 s flown since the larger bias: held
    assert est.value == pytest.approx(0.08, abs=0.003)
    wander(np.array([0.0, 0.03]), 0.0, 10.0, est=est, t=95.0)  # more than 30 s flown since it showed
    assert est.value == pytest.approx(0.03, abs=0.003)  # the smaller, later one takes over
    wander(np.zeros(2), 0.0, 35.0, est=est, t=105.0)
    assert est.value < 0.002
    assert wander(np.array([0.3, 0.0]), 0.0, 10.0, est=VelocityError(limit=0.1)).value == 0.1  # bounded


def test_a_silence_in_the_air_does_not_age_the_held_velocity_error() -> None:
    est = wander(np.array([0.08, 0.0]), 0.0, 10.0, est=VelocityError(window_s=3.0, limit=0.1, hold_s=30.0))
    wander(np.zeros(2), 0.0, 5.0, est=est, t=60.0)  # 50 s without a pose, then 5 s of flight
    assert est.value == pytest.approx(0.08, abs=0.003)
    for bad in ({"hold_s": -1.0}, {"hold_s": math.inf}, {"limit": -0.1}):
        with pytest.raises(ConfigError):
            VelocityError(**bad)
