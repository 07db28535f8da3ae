"""``python -m gammawatch.sitl bench ground``: ground-station step time against field size and team size.

The ground station's step (advance φ, cover, J, ∫_Q φ) is timed with the field growing
from 16 m² at 2 cm to 1 km² at 0.5 m (100× the cells), then with 3 to 200 drones on the
1 km² field, beside a naive full-grid NumPy step of the same maths (``gammawatch.density``
and ``certificate.performance_from``). R is held at 30 cells (0.6 m at 2 cm, the paper's
footprint; 15 m at 0.5 m), so every footprint covers the same cells and the field alone
changes; and the team (the paper's three drones) flies the same pattern, in cells, in the
same corner of every field (the first ``BOX_CELLS`` cells each way), so that only the
extent of the field grows. Last, the bytes per second one companion receives for its
local tiles, which must not grow with the field either. Drones fly straight at 0.5 R/s
and bounce off the edges of their box, stepped at 20 Hz.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gammawatch.certificate import performance_from
from gammawatch.density import nearest_sq_distance, step_phi
from gammawatch.field import Field
from gammawatch.ground_station.integrator import DensityIntegrator
from gammawatch.ground_station.publisher import tile_messages
from gammawatch.params import SearchParams
from gammawatch.protocol import Quant, Tiling, encode

from .report import print_rows, write_json

DT = 0.05  # s, the integration period (20 Hz)
CELLS_PER_R = 30
SIZES = ((4.0, 0.02), (20.0, 0.05), (100.0, 0.1), (300.0, 0.25), (1000.0, 0.5))  # (side m, res m)
DRONES = (3, 10, 25, 50, 100, 200)
SIZE_DRONES = 3  # the team of the field-size sweep: the paper's
# The box the size sweep's team flies in: 140 cells keeps every local disk (46 cells) within
# the whole tiles of the smallest field (6 × 32 of its 200 cells), so the tiles a companion
# receives are cell for cell the same at every size.
BOX_CELLS = 140
TILE_CELLS = 32
LOCAL_RATE, FULL_MAP_RATE = 20.0, 0.5  # Hz, the deployment defaults


@dataclass(frozen=True, slots=True)
class Case:
    side: float
    res: float
    drones: int
    box: float | None = None  # the team flies in [0, box]², the whole field when None

    @property
    def field(self) -> Field:
        return Field(0.0, self.side, 0.0, self.side, self.res)

    @property
    def search(self) -> SearchParams:
        R = CELLS_PER_R * self.res
        return SearchParams(R=R, b=-(R * R) - 1.0, gamma=-1.0)


class Team:
    """Drones flying straight at 0.5 R/s, bouncing off the edges of their box (seeded)."""

    def __init__(self, case: Case, seed: int) -> None:
        rng = np.random.default_rng(seed)
        box = case.side if case.box is None else case.box
        self.hi = np.array([box, box])
        self.p = rng.uniform(0.0, self.hi, (case.drones, 2))
        heading = rng.uniform(0.0, 2.0 * math.pi, case.drones)
        self.v = 0.5 * case.search.R * np.stack([np.cos(heading), np.sin(heading)], axis=1)

    def fly(self) -> np.ndarray:
        self.p += self.v * DT
        out = (self.p < 0.0) | (self.p > self.hi)
        self.v[out] *= -1.0
        self.p = np.clip(self.p, 0.0, self.hi)
        return self.p


def ours(case: Case, steps: int, warmup: int = 20) -> tuple[float, float]:
    """Median step time (ms) of the integrator, and one companion's local-tile bytes/s."""
    field, search = case.field, case.search
    integ, team = DensityIntegrator(field, search, 0.5, 0.0), Team(case, seed=7)
    tiling = Tiling(field, TILE_CELLS)
    radius = tiling.local_radius(search.R, margin=0.5 * search.R)
    times, tile_bytes = [], []
    for k in range(warmup + steps):
        p = team.fly()
        start = time.perf_counter()
        integ.advance(integ.t + DT)
        integ.cover(p)
        integ.J(), integ.phi_total()
        times.append(time.perf_counter() - start)
        if k >= warmup and k % 10 == 0:
            tiles = tile_messages(integ, tiling, tiling.near(p[0], radius), 1, Quant.U16)
            tile_bytes.append(sum(len(encode(tile)) for tile in tiles))
    # the local tiles at the control rate, and once more each round of the full map
    per_s = float(np.mean(tile_bytes)) * (LOCAL_RATE + FULL_MAP_RATE)
    return 1e3 * float(np.median(times[warmup:])), per_s


def naive(case: Case, steps: int) -> float:
    """Median time (ms) of the same step on the full grid."""
    field, search = case.field, case.search
    phi, team = np.full(field.shape, 0.5), Team(case, seed=7)
    times = []
    for _ in range(steps):
        p = team.fly()
        start = time.perf_counter()
        d2 = nearest_sq_distance(field, p)
        covered = d2 <= search.R**2
        performance_from(d2, phi, search, field.cell_area), float(phi.sum()) * field.cell_area
        phi = step_phi(phi, covered, DT, search.rates)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def _naive_steps(case: Case) -> int:
    """Enough naive steps for a median, few where one costs a second."""
    work = case.field.nx * case.field.ny * case.drones
    return max(2, min(10, int(2e8 / work)))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, help="write the figures to this file")
    parser.add_argument("--steps", type=int, default=100, help="timed steps of the integrator per case")


def run(args: argparse.Namespace) -> int:
    sizes = [Case(side, res, SIZE_DRONES, box=BOX_CELLS * res) for side, res in SIZES]
    step_ms, naive_ms, bytes_s = [], [], []
    for case in sizes:
        ms, per_s = ours(case, args.steps)
        step_ms.append(ms)
        bytes_s.append(per_s)
        naive_ms.append(naive(case, _naive_steps(case)))
    print_rows(
        f"ground-station step against field size ({SIZE_DRONES} drones in {BOX_CELLS}² cells, R = {CELLS_PER_R} cells, 20 Hz)",
        ["field", "res", "cells", "R", "step ms", "naive ms", "speedup", "companion B/s"],
        [
            [f"{c.side**2:g} m²", f"{c.res:g} m", f"{c.field.nx * c.field.ny:,}", f"{c.search.R:g} m",
             f"{a:.2f}", f"{b:.1f}", f"{b / a:.0f}×", f"{s:,.0f}"]
            for c, a, b, s in zip(sizes, step_ms, naive_ms, bytes_s, strict=True)
        ],
    )
    big = SIZES[-1]
    teams = [Case(*big, n) for n in DRONES]
    vs_drones = [ours(case, args.steps)[0] for case in teams]
    naive_vs_drones = [naive(case, _naive_steps(case)) for case in teams]
    print_rows(
        f"ground-station step against drones ({big[0] ** 2:g} m² at {big[1]:g} m)",
        ["drones", "step ms", "naive ms", "speedup"],
        [[str(c.drones), f"{a:.2f}", f"{b:.1f}", f"{b / a:.0f}×"]
         for c, a, b in zip(teams, vs_drones, naive_vs_drones, strict=True)],
    )
    at_50 = DRONES.index(50)
    figures = {
        "sizes": [c.side**2 for c in sizes],
        "res": [c.res for c in sizes],
        "cells": [c.field.nx * c.field.ny for c in sizes],
        "size_drones": SIZE_DRONES,
        "step_ms": step_ms,
        "naive_step_ms": naive_ms,
        "field_growth": max(step_ms) / min(step_ms),
        "speedup_vs_naive_1km2_50": naive_vs_drones[at_50] / vs_drones[at_50],
        "drones": list(DRONES),
        "step_ms_vs_drones": vs_drones,
        "naive_step_ms_vs_drones": naive_vs_drones,
        "companion_bytes_per_s": bytes_s,
        "bytes_growth": max(bytes_s) / min(bytes_s),
    }
    print(
        f"\nfield growth {figures['field_growth']:.2f}× (max/min over sizes, target ≤ 1.5), "
        f"speedup at 1 km² / 0.5 m / 50 drones {figures['speedup_vs_naive_1km2_50']:.0f}× (≥ 50), "
        f"companion bytes growth {figures['bytes_growth']:.2f}× (≤ 1.2)"
    )
    if args.json:
        write_json(args.json, figures)
    return 0
