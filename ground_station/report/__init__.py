"""``python -m gammawatch.ground_station report RECORD``: plots, a summary page and an MCAP file of a recorded mission.

``… report RECORD [--out DIR] [--mcap] [--config FILE]``.

Reads the ground station's mission record (read-only) and the deployment it flew (by default
the ``demo.toml`` the demo writes next to it), and writes into ``--out`` (default: the record's
folder + ``/report``): the PNG plots of ``plots.PLOTS``, ``index.html`` and, with ``--mcap``,
``mission.mcap`` (``export``). Everything is written to a staging folder first and moved into
``--out`` only once all of it is written: a failed report leaves nothing half-written behind.
docs/report.md says what each file holds and how to open the MCAP.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

from ..replay import replay
from . import export, page, plots
from .source import Mission, ReportError, open_mission

MCAP_NAME = "mission.mcap"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("record", type=Path, help="the mission record (SQLite) the ground station wrote")
    parser.add_argument("--out", type=Path, help="folder to write into (default: the record's folder + /report)")
    parser.add_argument("--mcap", action="store_true", help=f"also write {MCAP_NAME} (Foxglove, Lichtblick)")
    parser.add_argument("--config", type=Path, help="the deployment the mission flew (default: demo.toml next to the record)")


class _Progress:
    """One line on stderr per step, with the seconds it took: a long record takes a while."""

    def __init__(self) -> None:
        self.started = time.monotonic()

    def __call__(self, text: str) -> None:
        print(f"report: {time.monotonic() - self.started:5.1f} s  {text}", file=sys.stderr, flush=True)


def write(m: Mission, out: Path, mcap: bool, say: _Progress) -> list[Path]:
    """Every file of the report into ``out`` (an empty folder)."""
    say(f"{len(m.ticks)} ticks over {m.duration:.0f} s: rebuilding φ from the record")
    phi = replay(m.record, m.cfg.field.grid(), m.cfg.search.params(), m.cfg.ground.initial_phi, float(m.ticks[-1]["t"]))
    say("plotting")
    written = plots.write(out, m, phi)
    (out / "index.html").write_text(page.render(m), encoding="utf-8")
    written.append(out / "index.html")
    if mcap:
        say(f"writing {MCAP_NAME} (φ once a second)")
        n = export.write(out / MCAP_NAME, m)
        say(f"{MCAP_NAME}: {n} messages")
        written.append(out / MCAP_NAME)
    return written


def run(args: argparse.Namespace) -> int:
    say = _Progress()
    out: Path = args.out if args.out is not None else args.record.parent / "report"
    try:
        say(f"reading {args.record}")
        m = open_mission(args.record, args.config)
        try:
            out.mkdir(parents=True, exist_ok=True)
            staging = Path(tempfile.mkdtemp(prefix=".report-", dir=out))
            try:
                written = write(m, staging, args.mcap, say)
                for path in written:
                    os.replace(path, out / path.name)
            finally:
                shutil.rmtree(staging, ignore_errors=True)
        finally:
            m.record.close()
    except (ReportError, sqlite3.DatabaseError, OSError) as exc:  # OSError: --out cannot be written
        print(f"report: {exc}", file=sys.stderr)
        return 2
    say(f"wrote {', '.join(p.name for p in written)} in {out}")
    return 0
