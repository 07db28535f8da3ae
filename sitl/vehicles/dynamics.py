"""How the simulated copter moves: a velocity response with acceleration and speed limits.

The response is first order (``τ v̇ = u − v``, ArduCopter's in SITL is close to it) or, as an
option, second order with overshoot (``v̈ = ω² (u − v) − 2ζω v̇``, PX4's velocity loop is
underdamped), with the same mean lag ``2ζ/ω = τ``: the companion's margins are then tested
on a vehicle that is not what they were first measured on (docs/design.md §6).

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

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "max_accel", "max_speed_xy", "max_speed_z", "max_yaw_rate_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"dynamics.{name} must be a positive number, got {value!r}")
        if self.response not in ("first", "second"):
            raise ConfigError(f"dynamics.response must be 'first' or 'second', got {self.response!r}")
        if not 0.0 < self.damping <= 2.0:
            raise ConfigError(f"dynamics.damping must be in (0, 2], got {self.damping!r}")


def clip_norm(vector: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    return vector if norm <= limit else vector * (limit / norm)


class Dynamics:
    def __init__(self, config: DynamicsConfig, position: tuple[float, float, float], yaw_deg: float) -> None:
        self.config = config
        self.position = np.array(position, dtype=float)
        self.velocity = np.zeros(3)
        self.acceleration = np.zeros(3)
        self.yaw_deg = yaw_deg % 360.0

    def step(self, dt: float, velocity_command: np.ndarray, yaw_command_deg: float | None) -> None:
        """Advance ``dt`` seconds towards ``velocity_command`` (ENU, m/s), clipped to the limits."""
        c = self.config
        command = np.empty(3)
        command[:2] = clip_norm(np.asarray(velocity_command[:2], dtype=float), c.max_speed_xy)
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
        self.velocity[:] = 0.0
        self.acceleration[:] = 0.0
        self.position[2] = 0.0
