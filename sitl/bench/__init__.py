"""``python -m gammawatch.sitl bench WHAT``: benchmarks that print figures and ratios measured in one run.

Each benchmark is a module of this package offering ``add_arguments`` and ``run``.
"""

from __future__ import annotations

import argparse
import importlib

BENCHMARKS: dict[str, tuple[str, str]] = {
    "companion": ("gammawatch.sitl.bench.companion", "pose received to setpoint sent, one companion in flight"),
    "controller": ("gammawatch.sitl.bench.controller", "one companion step; PIQP against CVXOPT and SciPy"),
    "vehicles": ("gammawatch.sitl.bench.vehicles", "N built-in vehicles at real time: message rates expected against measured"),
    "ground": ("gammawatch.sitl.bench.ground", "ground-station step against field and team size, beside a naive full grid"),
    "scale": ("gammawatch.sitl.bench.scale", "a ground station's tick per shard, 1 to 4 shards, 50 to 1000 drones on 1 km²"),
    "tiles": ("gammawatch.sitl.bench.tiles", "the tile codec against zlib levels, LZ4 and Zstandard; how many tiles change"),
    "detect": ("gammawatch.sitl.bench.detect", "each detector's frame rate at 640×480 and its localisation error at 1.2 m"),
    "dashboard": ("gammawatch.sitl.bench.dashboard", "the operator's page with 50 drones in headless Chromium: frame time, push rate"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="benchmark", required=True, metavar="WHAT")
    for name, (module, help_text) in BENCHMARKS.items():
        importlib.import_module(module).add_arguments(sub.add_parser(name, help=help_text))


def run(args: argparse.Namespace) -> int:
    return int(importlib.import_module(BENCHMARKS[args.benchmark][0]).run(args) or 0)
