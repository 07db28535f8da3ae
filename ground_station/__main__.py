"""``python -m gammawatch.ground_station --config FILE [--shard K/N]``: run the ground station until SIGINT or SIGTERM.

``--shard K/N`` runs shard K (from 0) of N: it integrates φ over its band of the field only; shard 0
sums the shards' parts into the globals and speaks for the station (``shard``).

Its other commands, each a module of this package with ``add_arguments`` and ``run``:

- ``plan --config FILE``: the level a fleet will hold (``plan``);
- ``dashboard --config FILE``: the operator's web page (``dashboard``);
- ``command --config FILE VERB [DRONE]``: send an operator's command from a script (``command``);
- ``report RECORD``: plots, a summary page and an MCAP file of a recorded mission (``report``);
- ``keys --config FILE --out DIR``: a CA, each role's certificate and deployment (``keys``).
"""

from __future__ import annotations

import argparse
import asyncio
import importlib
import logging
import signal
import sys

from gammawatch.config import Deployment, load
from gammawatch.errors import ConfigError
from gammawatch.protocol import Tiling

from .service import GroundStation
from .shard import Region, Shard

COMMANDS = ("plan", "dashboard", "command", "report", "keys")  # loaded only when asked for


async def serve(cfg: Deployment, shard: Shard = Shard()) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await GroundStation(cfg, shard=shard).run(stop)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] and argv[0] in COMMANDS:
        command = importlib.import_module(f".{argv[0]}", __package__)
        sub = argparse.ArgumentParser(
            prog=f"python -m gammawatch.ground_station {argv[0]}", description=(command.__doc__ or "").splitlines()[0],
        )
        command.add_arguments(sub)
        return command.run(sub.parse_args(argv[1:]))
    parser = argparse.ArgumentParser(prog="python -m gammawatch.ground_station", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="deployment TOML (default: the built-in demo)")
    parser.add_argument("--shard", default="0/1", help="K/N: run shard K (from 0) of N, one band of the field (default 0/1: all of it)")
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = load(args.config) if args.config else Deployment()
        shard = Shard.parse(args.shard)
        Region.of(shard, Tiling(cfg.field.grid(), cfg.ground.tile_cells))  # as many bands as tile rows at most
    except ConfigError as exc:
        print(f"ground_station: {exc}", file=sys.stderr)
        return 2
    asyncio.run(serve(cfg, shard))
    return 0


if __name__ == "__main__":
    sys.exit(main())
