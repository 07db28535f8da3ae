"""``python -m gammawatch.sitl COMMAND``: run gammawatch without hardware.

Each command lives in its own module, which offers ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their command runs.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "paper": ("gammawatch.sitl.paper", "simulate the paper's Section 5 in-process (Figures 5-7)"),
    "vehicles": ("gammawatch.sitl.vehicles.cli", "built-in simulated ArduCopters on loopback TCP, laid out like SITL"),
    "swarm": ("gammawatch.sitl.swarm", "a team of simulated copters: ArduPilot SITL instances or the built-in ones"),
    "demo": ("gammawatch.sitl.demo", "the whole system: ground station, vehicles and companions as processes"),
    "soak": ("gammawatch.sitl.soak", "the demo's mission for an hour: memory per process, drops, restarts and crashes"),
    "bench": ("gammawatch.sitl.bench", "benchmarks: print figures measured side by side"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="python -m gammawatch.sitl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = argv[0] if argv and argv[0] in COMMANDS else None
    for name, (module, help_text) in COMMANDS.items():
        command = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            importlib.import_module(module).add_arguments(command)
    args = parser.parse_args(argv)
    return int(importlib.import_module(COMMANDS[args.command][0]).run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
