"""The vehicle's velocity response, identified in flight, and the stopping point it gives (docs/design.md §6).

The avoidance rows (eq. 15) and the geofence rows are barriers for a single integrator, ṗ = u.
A multicopter follows a velocity setpoint through its own velocity loop: to first order
``τ v̇ = u − v``. Then the *stopping point* ``s = p + τ v`` (where the vehicle comes to rest if
told u = 0 now) moves exactly as ``ṡ = v + τ v̇ = u``: the rows hold for s as they were written,
whatever the lag. And p is s low-passed (``ṗ = (s − p)/τ``), a weighted average of the past
stopping points with positive weights, so a convex set that always holds s (Q shrunk by the
fence margin) holds p as well.

A vehicle whose loop overshoots (PX4's, underdamped) is not first order: its velocity exceeds
anything it was told, which a first-order loop never does (its v is an average of past u).
That excess is measured per unit of the tracking error that caused it, and doubled: the
largest change the QP can ask is a reversal, 2 u_max. The QP's speed limit shrinks by it and
the margins widen by the distance it adds, ``overshoot · u_max · τ``.

``ResponseEstimator`` fits τ from commanded against measured velocity with running sums, a
prior and exponential forgetting, as ``companion.energy.DrainEstimator`` does for the drain.

A velocity loop regulates the vehicle's *estimate* of its velocity to the command, so a biased
estimate (PX4 SITL's wanders by 0.02–0.12 m/s, docs/px4.md) is flown as ``u − b``.
``VelocityError`` measures that bias from the telemetry alone: the reported velocity's integral
over a window against the position's own motion over it. Its size δ tightens each hard row by
what a velocity error of δ can do to it (an input-to-state safe barrier: ‖∇h‖ δ, i.e. δ for a
fence row and 2‖p_i − p_j‖ δ for eq. 15), so the drone keeps δ/β further in.

The same window's bias ``b̂`` may also be flown against: told ``u + b̂``, the vehicle flies
``u + b̂ − b`` (``companion.response.max_bias_correction``, off by default). δ then measures
what is left, the window's bias against the correction flown over it, ``‖mean(c) − b‖``: the rows
certify the corrected vehicle's own error, and with no correction δ is the bias as before.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

_E0_SQ = 0.01  # (m/s)²: the prior weighs as samples of a 0.1 m/s tracking error


@dataclass(frozen=True, slots=True)
class Response:
    """A vehicle's horizontal velocity response: time constant τ (s) and overshoot (the speed a
    reversal at u_max would add, as a share of u_max)."""

    tau: float
    overshoot: float = 0.0
    velocity_error: float = 0.0  # δ (m/s): how far the true velocity may lie from the reported one

    def stopping_point(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``s = p + τ v``: where the vehicle comes to rest if told to stop now; ``ṡ = u``."""
        return p + self.tau * v

    def margin(self, u_max: float) -> float:
        """The distance the overshoot adds beyond the stopping point (m)."""
        return self.overshoot * u_max * self.tau


class ResponseEstimator:
    """τ from ``Δv = (1 − e^(−dt/τ)) (u − v)``, least squares over the horizontal samples.

    Each ``update`` takes the velocity commanded over the last period, the velocity measured at
    its start and now. Data fade with ``memory_s``; the prior (``prior_weight_s`` seconds of a
    0.1 m/s error) does not, so a vehicle that hovers keeps its last estimate and a new one
    starts at the prior. τ stays within ``[tau_min, tau_max]``; a delay between command and
    effect reads as a longer τ, which is the safe side for a stopping point. The overshoot starts
    at ``prior_overshoot`` (what the deployment knows of its vehicle; 0 by default) and is then
    what the vehicle's steps show.
    """

    def __init__(
        self, prior_tau: float, *, u_max: float, tau_min: float = 0.05, tau_max: float = 1.5,
        prior_weight_s: float = 2.0, memory_s: float = 30.0, max_overshoot: float = 0.5, period: float = 0.05,
        prior_overshoot: float = 0.0,
    ) -> None:
        if not (0 < tau_min <= prior_tau <= tau_max and math.isfinite(tau_max)):
            raise ConfigError(f"response: need 0 < tau_min ≤ tau ≤ tau_max, got {tau_min}, {prior_tau}, {tau_max}")
        if not (u_max > 0 and period > 0 and memory_s > 0 and prior_weight_s > 0 and 0 <= max_overshoot <= 1):
            raise ConfigError("response: u_max, period, memory_s and prior_weight_s must be positive, max_overshoot in [0, 1]")
        if not 0 <= prior_overshoot <= max_overshoot:
            raise ConfigError(f"response: need 0 ≤ prior overshoot ≤ max_overshoot, got {prior_overshoot}, {max_overshoot}")
        self.u_max, self.tau_min, self.tau_max = u_max, tau_min, tau_max
        self.memory_s, self.max_overshoot = memory_s, max_overshoot
        self.period = period  # the nominal control period: β of the fit is per period
        samples = prior_weight_s / period
        self._prior = (samples * _E0_SQ, samples * _E0_SQ * self._beta(prior_tau))  # (Σ eᵀe, Σ eᵀΔv)
        self._see = self._sez = 0.0
        # held until the vehicle's own steps are read, and then fading as they are, as a learned one
        self._overshoot = prior_overshoot
        self._commands: deque[tuple[float, float, float]] = deque()  # (t, ‖u‖, ‖u − v‖) of the last 5τ
        self._t = 0.0
        self.value = Response(prior_tau, prior_overshoot)

    def _beta(self, tau: float) -> float:
        return 1.0 - math.exp(-self.period / tau)

    def update(self, dt: float, u: np.ndarray, v_before: np.ndarray, v_now: np.ndarray) -> Response:
        """One period: ``u`` flown since ``v_before`` was measured, ``v_now`` measured now."""
        if not (dt > 0 and np.all(np.isfinite(u)) and np.all(np.isfinite(v_before)) and np.all(np.isfinite(v_now))):
            return self.value
        self._t += dt
        fade = math.exp(-dt / self.memory_s)
        e = np.asarray(u, dtype=float) - v_before
        # a sample of another length than the nominal period: scale its Δv to one period
        dv = (v_now - v_before) * (self.period / dt)
        self._see = fade * self._see + float(e @ e)
        self._sez = fade * self._sez + float(e @ dv)
        beta = (self._sez + self._prior[1]) / (self._see + self._prior[0])
        beta = min(max(beta, self._beta(self.tau_max)), self._beta(self.tau_min))
        tau = -self.period / math.log(1.0 - beta)
        # overshoot (docs/design.md §6): faster than any command of the last 5τ (99 % of a
        # first-order loop's memory, so its tail reads as none), per unit of the largest error
        # u − v the loop was given in that time: an underdamped loop overshoots by a share of the
        # step it is given, and the largest step the QP can give is a reversal, 2 u_max. Read off
        # a start from rest alone, a later reversal would exceed u_max by twice what was learned.
        self._commands.append((self._t, float(np.linalg.norm(u)), float(np.linalg.norm(e))))
        while self._t - self._commands[0][0] > 5.0 * tau:
            self._commands.popleft()
        asked = max(speed for _, speed, _ in self._commands)
        step = max(error for _, _, error in self._commands)
        excess = max(0.0, float(np.linalg.norm(v_now)) - asked)
        # read only off a step of half u_max or more, while the loop was told to move: noise σ
        # then reads as at most 4σ/u_max, and a vehicle pushed about while told to stay (a gust,
        # a drift on take-off) as none. The peak fades only as new steps are read: faded over
        # half a minute of smooth search, it let the first reversal after it fly 0.358 m/s.
        if step >= 0.5 * self.u_max and asked >= 0.25 * self.u_max:
            self._overshoot = min(self.max_overshoot, max(2.0 * excess / step, self._overshoot * fade))
        self.value = Response(tau, self._overshoot)
        return self.value


class VelocityError:
    """δ: the largest ‖(∫v dt − Δp) / T‖ over a window of ``window_s``, the reported velocity's
    drift from the position's motion, seen in the last ``hold_s`` of flight; at most ``limit``.

    ``bias`` is the latest window's ``(∫v dt − Δp) / T`` itself (zero until half a window is in,
    and after ``reset``), the vector a correction flies against; ``update``'s ``correction`` is the
    one flown since the last sample, whose mean over the window δ then measures the bias against.

    A bias of the velocity estimate shows as the difference; the position estimate's own noise
    σ adds about √2 σ / T (0.01 m/s for SITL's 2 cm over 3 s; GPS's metres saturate at
    ``limit``, which is then a fixed margin). Until half a window is in, δ keeps its last value
    (0 at first). ``reset`` on the ground: a landing ends the window, not what was held.

    Why the peak, not the latest window: PX4 SIH's bias wanders by 0.05 m/s median, 0.2 at most,
    over seconds (docs/px4.md). The latest window read 0.01–0.05 m/s as a drone neared the fence,
    and the bias then rose to 0.13 within 2 s, before a window could show it: the rows certified
    too small a δ and the drone left Q by 6 cm. The vehicle's estimator is the same all flight,
    so what it did in the last ``hold_s`` of flight is what it may do next. Flight time, not wall
    time, ages the peak: a charge on a pad neither shows nor forgets a bias. A peak is stamped at
    its window's end and expires only as new windows come in, so it may outlive ``hold_s`` by a
    window: on the safe side.
    """

    def __init__(self, window_s: float = 3.0, limit: float = 0.1, hold_s: float = 30.0) -> None:
        if not (window_s > 0 and math.isfinite(window_s) and 0 <= limit < math.inf and 0 <= hold_s < math.inf):
            raise ConfigError(f"velocity error: need window_s > 0, limit ≥ 0 and hold_s ≥ 0, got {window_s}, {limit}, {hold_s}")
        self.window_s, self.limit, self.hold_s = window_s, limit, hold_s
        # (t, p, ∫v dt, ∫c dt since the window began): the reported velocity and the correction flown
        self._samples: deque[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = deque()
        self._last_v = np.zeros(2)
        self.bias = np.zeros(2)
        self._flown = 0.0  # s of flight seen, across landings: the clock the peak ages by
        self._peaks: deque[tuple[float, float]] = deque()  # (flown, δ of a window), δ decreasing
        self.value = 0.0

    def reset(self) -> None:
        self._samples.clear()
        self.bias = np.zeros(2)

    def update(self, t: float, p: np.ndarray, v: np.ndarray, correction: np.ndarray | None = None) -> float:
        """One pose at its time ``t``; ``correction``: what was flown against the bias since the last one."""
        c = np.zeros(2) if correction is None else np.asarray(correction, dtype=float)[:2]
        if not (math.isfinite(t) and np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(c))):
            return self.value
        v = np.asarray(v, dtype=float)[:2]
        if self._samples:
            t_prev, _, integral, flown = self._samples[-1]
            if t <= t_prev:
                return self.value
            integral = integral + 0.5 * (v + self._last_v) * (t - t_prev)  # trapezoid
            flown = flown + c * (t - t_prev)  # held from the last sample on, as a setpoint is
            # a silence counts as no more flight than half a window: a link lost for 30 s in the
            # air must not expire the peak with nothing measured
            self._flown += min(t - t_prev, 0.5 * self.window_s)
        else:
            integral, flown = np.zeros(2), np.zeros(2)
        self._samples.append((t, np.asarray(p, dtype=float)[:2].copy(), integral, flown))
        self._last_v = v
        while t - self._samples[0][0] > self.window_s:
            self._samples.popleft()
        t0, p0, integral0, flown0 = self._samples[0]
        span = t - t0
        if span >= 0.5 * self.window_s:
            self.bias = ((integral - integral0) - (self._samples[-1][1] - p0)) / span
            # what the vehicle flew beside what it was told to, the correction included
            latest = min(self.limit, float(np.linalg.norm((flown - flown0) / span - self.bias)))
            # a running maximum: a window's δ that a later, larger one outlives never counts again
            while self._peaks and self._peaks[-1][1] <= latest:
                self._peaks.pop()
            self._peaks.append((self._flown, latest))
            while self._flown - self._peaks[0][0] > self.hold_s:
                self._peaks.popleft()
            self.value = self._peaks[0][1]
        return self.value


def flown_against(u: np.ndarray, bias: np.ndarray, limit: float) -> np.ndarray:
    """The setpoint ``u + b̂`` for the QP's ``u`` (docs/design.md §6), ``b̂`` the bias at most
    ``limit`` long; ``limit`` 0: ``u``. Not clipped to u_max: the QP's box bounds what the vehicle
    truly flies, u, and the setpoint is the estimate's, which the bias shifts. Clipped, the
    correction was cut where it mattered: a way back of 0.139 m/s beside a task at 0.25 left too
    little of a 0.17 m/s bias flown against, and a PX4 drone left Q by 12 cm. The autopilot's own
    limit leaves it the room (``Link.limit_speed`` at u_max + ``limit``)."""
    size = float(np.linalg.norm(bias))
    if limit == 0.0 or size == 0.0:
        return np.array(u, dtype=float)
    return u + bias * min(1.0, limit / size)
