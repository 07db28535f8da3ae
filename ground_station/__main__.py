"""``python -m gammawatch.ground_station --config FILE``: run the ground station until SIGINT or SIGTERM.

``python -m gammawatch.ground_station plan --config FILE``: the level a fleet will hold (``plan``).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys

from gammawatch.config import Deployment, load
from gammawatch.errors import ConfigError

from .service import GroundStation


async def serve(cfg: Deployment) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await GroundStation(cfg).run(stop)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["plan"]:
        from . import plan

        planner = argparse.ArgumentParser(prog="python -m gammawatch.ground_station plan", description=plan.__doc__.splitlines()[0])
        plan.add_arguments(planner)
        return plan.run(planner.parse_args(argv[1:]))
    parser = argparse.ArgumentParser(prog="python -m gammawatch.ground_station", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="deployment TOML (default: the built-in demo)")
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = load(args.config) if args.config else Deployment()
    except ConfigError as exc:
        print(f"ground_station: {exc}", file=sys.stderr)
        return 2
    asyncio.run(serve(cfg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
