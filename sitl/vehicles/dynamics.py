"""How the simulated copter moves: a velocity response with acceleration and speed limits.

The response is first order (``τ v̇ = u − v``, ArduCopter's in SITL is close to it) or, as an
option, second order with overshoot (``v̈ = ω² (u − v) − 2ζω v̇``, PX4's velocity loop is
underdamped), with the same mean lag ``2ζ/ω = τ``: the companion's margins are then tested
on a vehicle that is not what they were first measured on (docs/design.md §6).

As a further option the vehicle's velocity *estimate* drifts from the truth (``estimate_bias``:
a wandering bias b, as PX4 SIH's does, docs/px4.md), and its velocity loop regulates the estimate
to the command: it reports ``v + b`` and flies ``u − b``, its reported position the truth's.

Position and velocity live in the field's local ENU frame (metres, z up, z = 0 the ground). Yaw is
a heading in degrees as ArduPilot reports it (0 north, clockwise), slewed at a bounded rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from gammawatch.errors import ConfigError


@dataclass(frozen=True, slots=True)
class DynamicsConfig:
    time_constant_s: float = 0.3  # velocity response: the first order's τ, the second's mean lag 2ζ/ω
    response: Literal["first", "second"] = "first"
    damping: float = 0.5  # ζ of the second-order response: 0.5 overshoots a step by 16 %
    max_accel: float = 2.5  # m/s², norm of the horizontal and vertical command change
    max_speed_xy: float = 2.0  # m/s
    max_speed_z: float = 1.5  # m/s, up or down
    max_yaw_rate_deg: float = 90.0
    # m/s RMS per horizontal axis of the velocity estimate's bias: an Ornstein-Uhlenbeck process of
    # this correlation time, smoothed over a second (PX4 SIH: 0.076 m/s RMS off its truth, about
    # 0.05 per axis, mostly below 0.5 Hz, its truth 0.004 m/s RMS above 1 Hz, docs/px4.md); 0:
    # the estimate is the truth
    estimate_bias: float = 0.0
    estimate_bias_time_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "max_accel", "max_speed_xy", "max_speed_z", "max_yaw_rate_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"dynamics.{name} must be a positive number, got {value!r}")
        if self.response not in ("first", "second"):
            raise ConfigError(f"dynamics.response must be 'first' or 'second', got {self.response!r}")
        if not (math.isfinite(self.estimate_bias) and 0.0 <= self.estimate_bias <= 1.0):
            raise ConfigError(f"dynamics.estimate_bias must be in [0, 1] m/s, got {self.estimate_bias!r}")
        if not (math.isfinite(self.estimate_bias_time_s) and self.estimate_bias_time_s > 0):
            raise ConfigError(f"dynamics.estimate_bias_time_s must be positive, got {self.estimate_bias_time_s!r}")
        if not 0.0 < self.damping <= 2.0:
            raise ConfigError(f"dynamics.damping must be in (0, 2], got {self.damping!r}")

    @property
    def step_overshoot(self) -> float:
        """How far past a step the velocity goes, as a share of the step: ``e^(−πζ/√(1−ζ²))`` for
        an underdamped second order, 0 for a first order or a damped one."""
        if self.response == "first" or self.damping >= 1.0:
            return 0.0
        return math.exp(-math.pi * self.damping / math.sqrt(1.0 - self.damping**2))


_SMOOTH_S = 1.0  # s: the bias's smoothing, so that it wanders below 1 Hz as SIH's does


def clip_norm(vector: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    return vector if norm <= limit else vector * (limit / norm)


class Dynamics:
    def __init__(
        self, config: DynamicsConfig, position: tuple[float, float, float], yaw_deg: float,
        rng: np.random.Generator | None = None,
    ) -> None:
        if config.estimate_bias > 0 and rng is None:
            raise ConfigError("dynamics.estimate_bias needs a random generator: the run's seed")
        self.config = config
        self.position = np.array(position, dtype=float)
        self.velocity = np.zeros(3)
        self.acceleration = np.zeros(3)
        self.yaw_deg = yaw_deg % 360.0
        self.bias = np.zeros(3)  # the velocity estimate's, horizontal
        self._wander = np.zeros(2)  # the process the bias smooths
        self._rng = rng

    @property
    def reported_velocity(self) -> np.ndarray:
        """The velocity estimate the autopilot reports (and its loop regulates): the truth plus the bias."""
        return self.velocity + self.bias

    def step(self, dt: float, velocity_command: np.ndarray, yaw_command_deg: float | None) -> None:
        """Advance ``dt`` seconds towards ``velocity_command`` (ENU, m/s), clipped to the limits."""
        c = self.config
        if c.estimate_bias > 0 and dt > 0 and self._rng is not None:
            # exact discretisation of dw = −w/T dt + σ_w √(2/T) dW, then b low-passed over
            # _SMOOTH_S; σ_w = σ √((T + s)/T) gives b the stationary RMS σ per axis
            T = c.estimate_bias_time_s
            fade, sigma_w = math.exp(-dt / T), c.estimate_bias * math.sqrt((T + _SMOOTH_S) / T)
            self._wander = fade * self._wander + sigma_w * math.sqrt(1.0 - fade * fade) * self._rng.normal(size=2)
            self.bias[:2] += (self._wander - self.bias[:2]) * (1.0 - math.exp(-dt / _SMOOTH_S))
        command = np.empty(3)
        # the loop drives the estimate to the command: the truth to the command less the bias
        command[:2] = clip_norm(np.asarray(velocity_command[:2], dtype=float), c.max_speed_xy) - self.bias[:2]
        command[2] = min(c.max_speed_z, max(-c.max_speed_z, float(velocity_command[2])))
        if dt <= 0:
            self.acceleration = np.zeros(3)
        elif c.response == "first":
            # exact discretisation of the first-order response, then the acceleration limit
            wanted = (command - self.velocity) * (1.0 - math.exp(-dt / c.time_constant_s))
            self.acceleration = clip_norm(wanted, c.max_accel * dt) / dt
        else:
            # semi-implicit Euler of v̈ = ω² (u − v) − 2ζω v̇ (stable for ω dt < 2 at the 100 Hz tick)
            omega = 2.0 * c.damping / c.time_constant_s
            jerk = omega * omega * (command - self.velocity) - 2.0 * c.damping * omega * self.acceleration
            self.acceleration = clip_norm(self.acceleration + jerk * dt, c.max_accel)
        self.velocity = self.velocity + self.acceleration * dt
        self.position = self.position + self.velocity * dt
        if self.position[2] <= 0.0:  # the ground stops a descent
            self.position[2] = 0.0
            self.velocity[2] = max(0.0, self.velocity[2])
        if yaw_command_deg is not None:
            error = (yaw_command_deg - self.yaw_deg + 180.0) % 360.0 - 180.0
            limit = c.max_yaw_rate_deg * dt
            self.yaw_deg = (self.yaw_deg + min(limit, max(-limit, error))) % 360.0

    def stop_on_ground(self) -> None:
        self.bias[:] = 0.0  # an EKF at rest on the ground fuses zero velocity: no drift there
        self._wander[:] = 0.0
        self.velocity[:] = 0.0
        self.acceleration[:] = 0.0
        self.position[2] = 0.0
