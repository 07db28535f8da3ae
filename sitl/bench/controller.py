"""``python -m gammawatch.sitl bench controller``: the cost of one companion step, and PIQP against others.

One step is what a companion does per control period once its tiles are in: cut the
window out of its local φ, integrate its r-limited cell, form ∂J/∂p_i and ξ_i, and solve
the full QP (17) with neighbours, energy and geofence rows. It is timed at the paper's
configuration (R/res = 30) and at a large one (R/res = 80). Then the same sequence of QPs
goes to PIQP, CVXOPT (the paper's solver) and SciPy (SLSQP), and their solutions are compared.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gammawatch.cells import cell_integrals
from gammawatch.certificate import fence_distances, h_avd, h_chg
from gammawatch.controller import CbfQp, QpInputs, QpParams, TaskRow, search_row
from gammawatch.density import covered_mask, step_phi
from gammawatch.field import Field
from gammawatch.params import SearchParams

from .report import print_rows, write_json


@dataclass(frozen=True, slots=True)
class Setup:
    name: str
    field: Field
    search: SearchParams
    drones: int


SETUPS = (
    Setup("paper_config", Field(-2, 2, -2, 2, 0.02), SearchParams(R=0.6, b=-1.0, gamma=-4.0), 3),
    # the step's cost depends on R/res, not on the field: a field just big enough for the team
    Setup("large_config", Field(-6, 6, -6, 6, 0.025), SearchParams(R=2.0, b=-5.0, gamma=-100.0), 3),
)


def team_states(setup: Setup, steps: int, seed: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``(positions, φ)`` along a seeded random walk of the team, φ integrated on the way.

    Produced one at a time: a large field's φ for every step would not fit in memory.
    """
    rng = np.random.default_rng(seed)
    f, R = setup.field, setup.search.R
    lo, hi = np.array([f.x_min, f.y_min]) + R, np.array([f.x_max, f.y_max]) - R
    p = rng.uniform(lo, hi, size=(setup.drones, 2))
    p[1] = p[0] + [1.2 * R, 0.3 * R]  # two drones share a border
    phi = np.full(f.shape, 0.5)
    for _ in range(steps):
        yield p.copy(), phi
        p = np.clip(p + rng.normal(scale=0.02 * R, size=p.shape), lo, hi)
        phi = step_phi(phi, covered_mask(f, p, R), 0.05, setup.search.rates)


def companion_step(setup: Setup, qp: CbfQp, p: np.ndarray, phi: np.ndarray, i: int, E: float) -> tuple[TaskRow, QpInputs]:
    """Drone i's step; returns the QP it solved so the solvers can be compared on it."""
    f, search, prm = setup.field, setup.search, qp.params
    w = f.window(p[i], search.R)
    local = np.ascontiguousarray(phi[w.slices])  # a companion assembles this from its tiles
    others = p[np.arange(len(p)) != i]
    cell = cell_integrals(f, w, local, p[i], others, search.R)
    row = search_row(cell, search, len(p), 0.5 * f.area, f.area, search.gamma + 0.2)
    pad = np.array([f.x_min + 0.5, f.y_min + 0.5])
    inputs = QpInputs(
        p=p[i], neighbours=others, h_avd=h_avd(p[i], others, prm.d_avd), pad=pad,
        h_chg=h_chg(p[i], pad, E, prm.E_min, prm.K_chg, prm.k_chg, prm.d_chg),
        fence=fence_distances(p[i], f, prm.fence_margin),
    )
    qp.solve(row, inputs)
    return row, inputs


def time_steps(setup: Setup, steps: int, seed: int) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    qp = CbfQp(QpParams())
    states = team_states(setup, steps, seed)
    times, problems = [], []
    for k, (p, phi) in enumerate(states):
        E = 4000.0 - 2.0 * k  # the battery drains along the run, so energy rows vary
        t0 = time.perf_counter_ns()
        row, inputs = companion_step(setup, qp, p, phi, k % setup.drones, E)
        times.append(time.perf_counter_ns() - t0)
        problems.append(qp.matrices(row, inputs))
    return np.array(times) / 1e6, problems


def with_box(G: np.ndarray, h: np.ndarray, u_max: float | None) -> tuple[np.ndarray, np.ndarray]:
    """``G x ≤ h`` with the input box that PIQP takes as bounds, as rows; None is no box, as in ``CbfQp``."""
    if u_max is None:
        return G, h
    box = np.zeros((4, G.shape[1]))
    box[0, 0], box[1, 0], box[2, 1], box[3, 1] = 1, -1, 1, -1
    return np.vstack([G, box]), np.r_[h, np.full(4, u_max)]


def solve_cvxopt(G: np.ndarray, h: np.ndarray) -> np.ndarray:
    import cvxopt

    cvxopt.solvers.options.update(show_progress=False, abstol=1e-10, reltol=1e-10, feastol=1e-10)
    n = G.shape[1]
    rows = np.abs(G).sum(axis=1) > 0  # CVXOPT's KKT solver fails on rows 0·x ≤ 1
    out = cvxopt.solvers.qp(
        cvxopt.matrix(2.0 * np.eye(n)), cvxopt.matrix(np.zeros(n)),
        cvxopt.matrix(G[rows]), cvxopt.matrix(h[rows]),
    )
    return np.array(out["x"]).ravel()


def solve_scipy(G: np.ndarray, h: np.ndarray) -> np.ndarray:
    from scipy.optimize import minimize

    n = G.shape[1]
    out = minimize(
        lambda x: x @ x, np.zeros(n), jac=lambda x: 2 * x, method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda x: h - G @ x, "jac": lambda x: -G}],
        options={"ftol": 1e-12, "maxiter": 200},
    )
    return out.x


def compare_solvers(problems: list[tuple[np.ndarray, np.ndarray]], prm: QpParams) -> dict:
    """Solve the same QPs three ways, each solver in its own pass (interleaved, each one's caches
    are the others' victims: PIQP measured 120 µs beside them, about 32 µs alone); PIQP as the
    companion runs it (set up once, updated)."""
    qp = CbfQp(prm)
    results: dict[str, list] = {"piqp": [], "cvxopt": [], "scipy": []}
    times: dict[str, list] = {k: [] for k in results}
    for G, h in problems:
        t0 = time.perf_counter_ns()
        sol = qp.solve_matrices(G, h)
        times["piqp"].append(time.perf_counter_ns() - t0)
        results["piqp"].append(np.r_[sol.u, sol.slack_lambda, sol.slack_mu, sol.slack_nu])
    for name, solve in (("cvxopt", solve_cvxopt), ("scipy", solve_scipy)):
        for G, h in problems:
            Gb, hb = with_box(G, h, prm.u_max)
            t0 = time.perf_counter_ns()
            results[name].append(solve(Gb, hb))
            times[name].append(time.perf_counter_ns() - t0)
    piqp = np.array(results["piqp"])
    diffs = {
        name: float(np.abs(np.array(results[name])[:, :2] - piqp[:, :2]).max()) for name in ("cvxopt", "scipy")
    }
    return {
        "solvers": {name: {"median_us": float(np.median(t)) / 1e3} for name, t in times.items()},
        "max_solution_diff": max(diffs.values()),
        "max_solution_diff_by_solver": diffs,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--steps", type=int, default=2000, help="companion steps per configuration")
    parser.add_argument("--qps", type=int, default=300, help="QPs given to every solver")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="write the figures as JSON here")


def run(args: argparse.Namespace) -> int:
    out: dict = {}
    problems: list = []
    for setup in SETUPS:
        ms, sequence = time_steps(setup, args.steps, args.seed)
        problems = problems or sequence
        out[setup.name] = {
            "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "R_over_res": setup.search.R / setup.field.res, "steps": len(ms),
        }
    out |= compare_solvers(problems[: args.qps], QpParams())
    piqp_us = out["solvers"]["piqp"]["median_us"]
    out["speedup_piqp_vs_cvxopt"] = out["solvers"]["cvxopt"]["median_us"] / piqp_us
    out["speedup_piqp_vs_scipy"] = out["solvers"]["scipy"]["median_us"] / piqp_us
    print_rows(
        "companion step (window, cell integrals, ξ_i, QP 17)",
        ["config", "R/res", "median ms", "p99 ms"],
        [
            [k, f"{out[k]['R_over_res']:.0f}", f"{out[k]['median_ms']:.3f}", f"{out[k]['p99_ms']:.3f}"]
            for k in ("paper_config", "large_config")
        ],
    )
    print_rows(
        f"the same {min(args.qps, len(problems))} QPs, three solvers",
        ["solver", "median µs", "PIQP faster by", "max |u − u_piqp|"],
        [
            [name, f"{v['median_us']:.1f}", "—" if name == "piqp" else f"{v['median_us'] / piqp_us:.1f}×",
             "—" if name == "piqp" else f"{out['max_solution_diff_by_solver'][name]:.2e}"]
            for name, v in out["solvers"].items()
        ],
    )
    if args.json is not None:
        write_json(args.json, out)
    return 0
