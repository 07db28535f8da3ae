"""``python -m gammawatch.sitl bench companion``: from a pose's arrival to the setpoint computed from it.

One drone flies the mission in this process (``gammawatch.sitl.inprocess``: real MAVSDK to the built-in
vehicle, real Zenoh to the ground station). For every setpoint the companion sends it notes
how long ago the position it used arrived from the autopilot: the wait for the next tick of
the fixed-rate loop plus the control step (cell integrals, ξ_i, the QP) and the send.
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


async def measure(seconds: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="gammawatch-bench-") as tmp:
        async with flying_world(Path(tmp)) as world:
            c = world.companions["d1"]
            await world.until(lambda: world.fsm() is Fsm.AIRBORNE, 60, "airborne")
            c.latencies.clear()
            start = time.monotonic()
            await asyncio.sleep(seconds)
            ms = np.array(c.latencies) * 1e3
            period = 1.0 / world.cfg.companion.control_rate
            return {
                "setpoints": len(ms), "seconds": time.monotonic() - start,
                "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
                "max_ms": float(ms.max()), "control_period_ms": period * 1e3,
                "position_period_ms": 1e3 / 20.0,
            }


def run(args: argparse.Namespace) -> int:
    figures = asyncio.run(measure(args.seconds))
    print_rows(
        "pose received → setpoint sent (one companion, 20 Hz loop, 20 Hz positions)",
        ["setpoints", "median ms", "p99 ms", "max ms", "loop period ms"],
        [[str(figures["setpoints"]), f"{figures['median_ms']:.1f}", f"{figures['p99_ms']:.1f}",
          f"{figures['max_ms']:.1f}", f"{figures['control_period_ms']:.0f}"]],
    )
    if args.json is not None:
        write_json(args.json, figures)
    return 0
