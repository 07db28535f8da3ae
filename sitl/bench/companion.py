"""``python -m gammawatch.sitl bench companion``: from a pose's arrival to the setpoint computed from it.

One drone flies the mission in this process (``gammawatch.sitl.inprocess``: real MAVSDK to the built-in
vehicle, real Zenoh to the ground station). For every setpoint the companion sends it notes
how long ago the position it used arrived from the autopilot: the wait for the step (none when
it runs on each pose, ``companion.step_on_pose``; the next tick on the fixed-rate loop) plus the
control step (cell integrals, ξ_i, the QP) and the send. Both loops are measured in one run.
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
import time
from pathlib import Path

import numpy as np

from gammawatch.protocol import Fsm

from ..inprocess import flying_world
from .report import print_rows, write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=20.0, help="seconds of flight measured (default 20)")
    parser.add_argument("--json", type=Path, help="write the figures as JSON here")


async def measure(seconds: float, step_on_pose: bool) -> dict:
    with tempfile.TemporaryDirectory(prefix="gammawatch-bench-") as tmp:
        async with flying_world(Path(tmp), step_on_pose=step_on_pose) as world:
            c = world.companions["d1"]
            await world.until(lambda: world.fsm() is Fsm.AIRBORNE, 60, "airborne")
            c.latencies.clear()
            start = time.monotonic()
            await asyncio.sleep(seconds)
            ms = np.array(c.latencies) * 1e3
            elapsed = time.monotonic() - start
            return {
                "setpoints": len(ms), "seconds": elapsed, "setpoint_rate_hz": len(ms) / elapsed,
                "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
                "max_ms": float(ms.max()), "control_period_ms": 1e3 / world.cfg.companion.control_rate,
                "position_period_ms": 1e3 / 20.0,
            }


def run(args: argparse.Namespace) -> int:
    """Both loops in one run, one after the other: the step on each pose, and the fixed-rate grid."""
    figures = {mode: asyncio.run(measure(args.seconds, mode == "on_pose")) for mode in ("on_pose", "fixed_rate")}
    figures["median_ratio_fixed_to_on_pose"] = figures["fixed_rate"]["median_ms"] / figures["on_pose"]["median_ms"]
    print_rows(
        "pose received → setpoint sent (one companion, 20 Hz positions: the step on each pose, and the fixed 20 Hz loop)",
        ["step", "setpoints", "per s", "median ms", "p99 ms", "max ms"],
        [[mode, str(f["setpoints"]), f"{f['setpoint_rate_hz']:.1f}", f"{f['median_ms']:.1f}", f"{f['p99_ms']:.1f}", f"{f['max_ms']:.1f}"]
         for mode, f in figures.items() if isinstance(f, dict)],
    )
    print(f"median: the fixed-rate loop {figures['median_ratio_fixed_to_on_pose']:.1f}× the step on each pose")
    if args.json is not None:
        write_json(args.json, figures)
    return 0
