"""``python -m gammawatch.sitl paper``: the paper's Section 5, simulated in-process and deterministically.

Single-integrator drones ``ṗ_i = u_i`` on ``Q = [−2, 2]²``, φ integrated exactly on the full
grid, every drone in the partition. Controllers: the constraint-based controller (18)
(``cbf``: the CBF-QP with every constraint but search switched off, PIQP), the gradient
controller ``u = κ ∂J/∂p_i`` (Sugimoto et al. 2015) and Santos et al. 2019 on the field's
Voronoi cells, as they define it (docs/paper-simulation.md says why not the paper's r-limited ones).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gammawatch.cells import cell_integrals
from gammawatch.certificate import performance_from, sweep_bound
from gammawatch.config import Deployment
from gammawatch.controller import CbfQp, QpInputs, QpParams, gradient, santos_row, search_row, team_share
from gammawatch.density import nearest_sq_distance, step_phi
from gammawatch.errors import ConfigError
from gammawatch.field import Field
from gammawatch.params import Rates, SearchParams

CONTROLLERS = ("cbf", "gradient", "santos")
SPLITS = ("team", "paper")

# Figure 5 states its initial positions; Figure 6 (n = 5) does not, so the first three are
# Figure 5's and the other two are ours, spread over the remaining quadrants.
SCENARIOS: dict[str, tuple[float, tuple[tuple[float, float], ...]]] = {
    "fig5": (-4.0, ((-1.0, 0.0), (1.0, 0.0), (1.0, 1.0))),
    "fig6": (-2.5, ((-1.0, 0.0), (1.0, 0.0), (1.0, 1.0), (-1.0, -1.0), (0.0, -1.5))),
}

# Certifying γ + margin instead of γ absorbs the sampling of a 10 ms step: the minimal-norm
# law rides h_J = 0 and the in-step decay of J takes it below (docs/design.md §6; the figures
# measured with this code are in docs/paper-simulation.md). The companions' margin, one value.
DEFAULT_MARGIN = Deployment().controller.certify_margin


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
    split: str = "team"  # how cbf shares ξ among drones: "team" or the paper's equal "paper"

    def __post_init__(self) -> None:
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ConfigError(f"--duration must be a positive number of seconds, got {self.duration}")
        if not (0 < self.dt <= self.duration):
            raise ConfigError(f"--dt must be in (0, duration], got {self.dt}")
        if not (0.0 <= self.phi0 <= 1.0):
            raise ConfigError(f"--phi0 must be in [0, 1] (φ is a density of importance), got {self.phi0}")
        if self.split not in SPLITS:
            raise ConfigError(f"--split must be one of {', '.join(SPLITS)}, got {self.split!r}")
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
    steps = round(cfg.duration / cfg.dt)
    p = np.array(cfg.initial, dtype=float)
    phi = np.full(field.shape, cfg.phi0)
    # Santos et al.'s law is also a minimal-norm QP with one hard row: the same solver serves.
    qps = [CbfQp(QpParams.simplified()) for _ in range(n)]
    ids = np.arange(n)
    t = np.arange(steps) * cfg.dt
    J = np.empty(steps)
    speed = np.empty((steps, n))
    failures = 0
    reach = R  # the r-limited cell's window; Santos works on the whole field
    for step in tqdm(range(steps), desc=controller, unit="step", disable=None if progress else True, leave=False, mininterval=0.5):
        d2 = nearest_sq_distance(field, p)
        covered = d2 <= R * R
        J[step] = performance_from(d2, phi, search, A)
        phi_total = float(phi.sum()) * A
        if controller == "santos":
            phi_dot = np.where(covered, -search.rates.decay * phi, search.rates.growth * (1.0 - phi))
        u = np.zeros((n, 2))
        rows = []
        for i in range(n):
            others, ties = np.delete(p, i, axis=0), np.delete(ids, i) < i
            w = field.window(p[i], reach)
            if controller == "santos":
                rows.append(santos_row(field, phi, phi_dot, p[i], others, alpha=cfg.alpha, ties=ties))
                continue
            cell = cell_integrals(field, w, phi[w.slices], p[i], others, R, ties=ties)
            if controller == "gradient":
                u[i] = gradient(cell, search, cfg.kappa)
            else:
                rows.append(search_row(cell, search, n, phi_total, field.area, search.gamma + cfg.margin))
        if controller == "cbf" and cfg.split == "team":
            sum_xi, sum_a2 = sum(r.c for r in rows), sum(float(r.a @ r.a) for r in rows)
            rows = [team_share(r, sum_xi, sum_a2) for r in rows]
        for i, row in enumerate(rows):
            sol = qps[i].solve(row, QpInputs(p=p[i]))
            failures += not sol.ok
            u[i] = sol.u
        speed[step] = np.linalg.norm(u, axis=1)
        p = p + u * cfg.dt
        phi = step_phi(phi, covered, cfg.dt, search.rates)
    return Trace(controller, t, J, speed, failures, phi, p)


def initial_positions(field: Field, scenario: str, drones: int | None, seed: int | None) -> np.ndarray:
    """The paper's positions, or ``drones`` seeded random ones inside Q."""
    paper = np.array(SCENARIOS[scenario][1])
    n = len(paper) if drones is None else drones
    if n < 1:
        raise ConfigError(f"--drones must be at least 1, got {n}")
    if seed is None and n <= len(paper):
        return paper[:n]
    rng = np.random.default_rng(0 if seed is None else seed)
    lo = np.array([field.x_min, field.y_min])
    hi = np.array([field.x_max, field.y_max])
    return rng.uniform(lo, hi, size=(n, 2))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", choices=sorted(SCENARIOS), default="fig5")
    parser.add_argument("--controller", choices=(*CONTROLLERS, "all"), default="all")
    parser.add_argument("--drones", type=int, help="team size (default: the scenario's)")
    parser.add_argument("--gamma", type=float, help="level γ (default: the scenario's, −4 or −2.5)")
    parser.add_argument("--seed", type=int, help="random initial positions inside Q from this seed")
    parser.add_argument("--duration", type=float, default=40.0, help="seconds (default 40)")
    parser.add_argument("--dt", type=float, default=0.01, help="time step in seconds (default 0.01)")
    parser.add_argument("--res", type=float, default=0.02, help="cell side in metres (default 0.02)")
    parser.add_argument("--phi0", type=float, default=0.0, help="initial φ everywhere (default 0)")
    parser.add_argument(
        "--margin", type=float, default=DEFAULT_MARGIN,
        help=f"cbf certifies γ + margin to absorb sampling (default {DEFAULT_MARGIN})",
    )
    parser.add_argument(
        "--split", choices=SPLITS, default="team",
        help="cbf: share ξ over the team in proportion to ‖∂J/∂p_i‖² (default) or equally, as the paper",
    )
    parser.add_argument("--kappa", type=float, default=5.0, help="gradient gain κ (default 5)")
    parser.add_argument("--alpha", type=float, default=1.0, help="Santos et al.'s gain α (default 1)")
    parser.add_argument("--json", type=Path, help="write the figures as JSON here")
    parser.add_argument("--plot", type=Path, help="write J(t) and the final φ maps as a PNG here")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    try:
        field = Field(-2.0, 2.0, -2.0, 2.0, args.res)
        gamma = SCENARIOS[args.scenario][0] if args.gamma is None else args.gamma
        cfg = PaperConfig(
            field=field,
            search=SearchParams(R=0.6, b=-1.0, gamma=gamma, k=0.3, rates=Rates(1.0, 0.05)),
            initial=initial_positions(field, args.scenario, args.drones, args.seed),
            duration=args.duration, dt=args.dt, phi0=args.phi0, margin=args.margin,
            kappa=args.kappa, alpha=args.alpha, split=args.split,
        )
        if args.plot is not None:
            import matplotlib  # noqa: F401  (fail before minutes of simulation, not after)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except ImportError:
        print("error: --plot needs matplotlib: pip install 'gammawatch[plot]'", file=sys.stderr)
        return 2
    chosen = CONTROLLERS if args.controller == "all" else (args.controller,)
    n = len(cfg.initial)
    random_start = args.seed is not None or n > len(SCENARIOS[args.scenario][1])
    print(
        f"{args.scenario}: {n} drones, γ = {gamma:g}, {cfg.duration:g} s at dt = {cfg.dt:g} s, "
        f"res = {field.res:g} m, φ0 = {cfg.phi0:g}, cbf certifies γ + {cfg.margin:g} "
        f"({cfg.split} split), "
        + (f"random start (seed {args.seed or 0})" if random_start else "the paper's start")
    )
    traces = {}
    for name in chosen:
        traces[name] = simulate(cfg, name, progress=not args.no_progress)
    figures = {name: trace.figures(gamma) for name, trace in traces.items()}
    print_table(figures, cfg, show_recovery=cfg.phi0 > 0)
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {
                    "scenario": args.scenario, "gamma": gamma, "drones": n,
                    "duration_s": cfg.duration, "dt": cfg.dt, "res": field.res,
                    "phi0": cfg.phi0, "margin": cfg.margin, "split": cfg.split, "seed": args.seed,
                    "controllers": figures,
                },
                indent=2,
            )
        )
    if args.plot is not None:
        from .paper_plot import plot

        plot(args.plot, traces, cfg, args.scenario)
        print(f"plot: {args.plot}")
    return 0


def print_table(figures: dict[str, dict], cfg: PaperConfig, show_recovery: bool) -> None:
    search, n = cfg.search, len(cfg.initial)
    head = (
        f"{'controller':<10} {'J≥γ':>8} {'min J':>8} {'first J<γ':>10} {'mean |u|':>10} "
        f"{'max |u|':>10} {'QP fail':>8} {'J_ub(v̄)':>9}"
    )
    print(head + (f" {'J≥γ from':>9}" if show_recovery else ""))
    for name, f in figures.items():
        first = "never" if f["first_violation_s"] is None else f"{f['first_violation_s']:.2f} s"
        # the best level any team of this size could hold at this controller's mean speed
        bound = sweep_bound(cfg.field.area, n, search.R, f["mean_speed"], search.b, search.rates.growth)
        line = (
            f"{name:<10} {100 * f['share_ok']:>7.2f}% {f['min_J']:>8.3f} {first:>10} "
            f"{f['mean_speed']:>6.2f} m/s {f['max_speed']:>6.1f} m/s {f['qp_failures']:>8d} "
            f"{'—' if bound == -math.inf else f'{bound:.2f}':>9}"
        )
        if show_recovery:
            recovery = "never" if f["recovery_s"] is None else f"{f['recovery_s']:.2f} s"
            line += f" {recovery:>9}"
        print(line)
