"""``python -m gammawatch.companion --config FILE --drone ID``: fly one drone until SIGINT/SIGTERM, then land it.

``python -m gammawatch.companion calibrate --folder DIR --out FILE.yaml``: the camera's calibration file.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys

from gammawatch.config import load
from gammawatch.errors import ConfigError

from .companion import Companion
from .surveillance import Surveillance


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["calibrate"]:  # the camera's calibration file (companion.calibrate)
        from .calibrate import main as calibrate

        return calibrate(argv[1:])
    parser = argparse.ArgumentParser(prog="python -m gammawatch.companion", description=__doc__)
    parser.add_argument("--config", required=True, help="the deployment's TOML file")
    parser.add_argument("--drone", required=True, help="this drone's id in the config")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format=f"%(asctime)s {args.drone} %(levelname)s %(name)s: %(message)s")
    try:
        cfg = load(args.config)
        companion = Companion(cfg, args.drone, watcher=Surveillance(cfg, args.drone))
    except (ConfigError, KeyError) as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return 2

    async def serve() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await companion.run(stop)

    try:
        asyncio.run(serve())
    except ConnectionError as exc:
        print(f"companion {args.drone}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
