"""``python -m sitl paper``: the paper's Section 5, simulated in-process and deterministically.

Single-integrator drones ``ṗ_i = u_i`` on ``Q = [−2, 2]²``, φ integrated exactly on the full
grid, every drone in the partition. Controllers: the constraint-based controller (18)
(``cbf``: the CBF-QP with every constraint but search switched off, PIQP), the gradient
controller ``u = κ ∂J/∂p_i`` (Sugimoto et al. 2015) and Santos et al. 2019 on r-limited cells.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gammawatch.cells import cell_integrals
from gammawatch.certificate import performance_from, sweep_bound
from gammawatch.controller import CbfQp, QpInputs, QpParams, gradient, santos_row, search_row
from gammawatch.density import nearest_sq_distance, step_phi
from gammawatch.errors import ConfigError
from gammawatch.field import Field
from gammawatch.params import Rates, SearchParams

CONTROLLERS = ("cbf", "gradient", "santos")

# Figure 5 states its initial positions; Figure 6 (n = 5) does not, so the first three are
# Figure 5's and the other two are ours, spread over the remaining quadrants.
SCENARIOS: dict[str, tuple[float, tuple[tuple[float, float], ...]]] = {
    "fig5": (-4.0, ((-1.0, 0.0), (1.0, 0.0), (1.0, 1.0))),
    "fig6": (-2.5, ((-1.0, 0.0), (1.0, 0.0), (1.0, 1.0), (-1.0, -1.0), (0.0, -1.5))),
}

# Certifying γ + 0.5 instead of γ absorbs the sampling of a 10 ms step: the minimal-norm
# law rides h_J = 0 and the in-step decay of J takes it below (SPEC §3.5, measured again
# with this code in the README).
DEFAULT_MARGIN = 0.5


@dataclass(frozen=True, slots=True)
class PaperConfig:
    field: Field
    search: SearchParams
    initial: np.ndarray  # (n, 2)
    duration: float = 40.0
    dt: float = 0.01
    phi0: float = 0.0
    margin: float = DEFAULT_MARGIN  # certified level γ + margin (cbf)
    kappa: float = 5.0  # gradient gain
    alpha: float = 1.0  # Santos et al.'s class-K gain

    def __post_init__(self) -> None:
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ConfigError(f"--duration must be a positive number of seconds, got {self.duration}")
        if not (0 < self.dt <= self.duration):
            raise ConfigError(f"--dt must be in (0, duration], got {self.dt}")
        if not (0.0 <= self.phi0 <= 1.0):
            raise ConfigError(f"--phi0 must be in [0, 1] (φ is a density of importance), got {self.phi0}")
        if self.margin < 0:
            raise ConfigError(f"--margin must be ≥ 0, got {self.margin}")
        if len(self.initial) == 0:
            raise ConfigError("at least one drone is needed")
        if not np.all(self.field.contains(self.initial)):
            raise ConfigError("every initial position must lie inside the field")


@dataclass(frozen=True, slots=True)
class Trace:
    """What one run recorded, one entry per step (J and speeds before the step's motion)."""

    controller: str
    t: np.ndarray
    J: np.ndarray
    speed: np.ndarray  # (steps, n)
    qp_failures: int
    phi_end: np.ndarray
    p_end: np.ndarray

    def figures(self, gamma: float) -> dict[str, float | int | None]:
        ok = self.J >= gamma
        below = np.flatnonzero(~ok)
        first_ok = np.flatnonzero(ok)
        return {
            "share_ok": float(ok.mean()),
            "min_J": float(self.J.min()),
            "first_violation_s": float(self.t[below[0]]) if below.size else None,
            "recovery_s": float(self.t[first_ok[0]]) if first_ok.size else None,
            "mean_speed": float(self.speed.mean()),
            "max_speed": float(self.speed.max()),
            "qp_failures": self.qp_failures,
        }


def simulate(cfg: PaperConfig, controller: str, progress: bool = True) -> Trace:
    """Run one controller from the same initial state; deterministic for the same config."""
    if controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller {controller!r}; choose from {', '.join(CONTROLLERS)}")
    field, search = cfg.field, cfg.search
    R, A, n = search.R, field.cell_area, len(cfg.initial)
    steps = int(round(cfg.duration / cfg.dt))
    p = np.array(cfg.initial, dtype=float)
    phi = np.full(field.shape, cfg.phi0)
    # Santos et al.'s law is also a minimal-norm QP with one hard row: the same solver serves.
    qps = [CbfQp(QpParams.simplified()) for _ in range(n)]
    ids = np.arange(n)
    t = np.arange(steps) * cfg.dt
    J = np.empty(steps)
    speed = np.empty((steps, n))
    failures = 0
    reach = R + field.res if controller == "santos" else R  # Santos differentiates c_i in p_i
    for step in tqdm(range(steps), desc=controller, unit="step", disable=not progress, leave=False):
        d2 = nearest_sq_distance(field, p)
        covered = d2 <= R * R
        J[step] = performance_from(d2, phi, search, A)
        phi_total = float(phi.sum()) * A
        if controller == "santos":
            phi_dot = np.where(covered, -search.rates.decay * phi, search.rates.growth * (1.0 - phi))
        u = np.zeros((n, 2))
        for i in range(n):
            others, ties = np.delete(p, i, axis=0), np.delete(ids, i) < i
            w = field.window(p[i], reach)
            if controller == "santos":
                row = santos_row(
                    field, w, phi[w.slices], phi_dot[w.slices], p[i], others, R,
                    alpha=cfg.alpha, ties=ties,
                )
            else:
                cell = cell_integrals(field, w, phi[w.slices], p[i], others, R, ties=ties)
                if controller == "gradient":
                    u[i] = gradient(cell, search, cfg.kappa)
                    continue
                row = search_row(cell, search, n, phi_total, field.area, cfg.margin)
            sol = qps[i].solve(row, QpInputs(p=p[i]))
            failures += not sol.ok
            u[i] = sol.u
        speed[step] = np.linalg.norm(u, axis=1)
        p = p + u * cfg.dt
        phi = step_phi(phi, covered, cfg.dt, search.rates)
    return Trace(controller, t, J, speed, failures, phi, p)
