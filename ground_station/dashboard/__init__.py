"""``python -m gammawatch.ground_station dashboard --config FILE``: the operator's web dashboard.

A process beside the ground station (``server``): a Zenoh client like the companions, whose
validated messages make a ``view`` of the mission, served by a Starlette ``app`` on
``dashboard.listen`` (loopback unless told otherwise) with a WebSocket push. Commands need the
token of ``dashboard.token_file`` (``auth``). ``--screenshot PATH --after S`` saves what
headless Chromium shows after S seconds and exits (``screenshot``).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from gammawatch.config import load
from gammawatch.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="deployment TOML (its [dashboard] section)")
    parser.add_argument("--port", type=int, help="HTTP port (default: dashboard.port; 0 for any free one)")
    parser.add_argument("--screenshot", type=Path, help="save a PNG of the page here and exit")
    parser.add_argument("--after", type=float, default=5.0, help="seconds the page runs before the screenshot (default 5)")
    parser.add_argument("--log-level", default="INFO")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = load(args.config)
        port = cfg.dashboard.port if args.port is None else args.port
        if not 0 <= port <= 65535:
            raise ConfigError(f"--port must be in 0..65535, got {port}")
        if not args.after >= 0:
            raise ConfigError(f"--after must be a number of seconds, got {args.after}")
    except (ConfigError, OSError) as exc:
        print(f"dashboard: {exc}", file=sys.stderr)
        return 2
    from .server import main

    return main(cfg, port, args.screenshot, args.after)
