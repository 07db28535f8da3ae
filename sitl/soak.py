"""``python -m gammawatch.sitl soak``: the demo's mission for an hour, watching every process it starts.

It runs ``gammawatch.sitl demo`` (same options; 8 drones and 3600 s by default) and, beside it, samples
the resident memory (RSS, from ``/proc``) of each process of the mission: the ground station, the
vehicles, each companion and the ``mavsdk_server`` each companion starts. It writes the demo's
mission figures (pairs, batteries, time outside Q, drops per reason, restarts) plus, per process,
RSS at the start and the end, its peak and its growth in MB/h, and the processes that died while
the mission ran.

The clock is not accelerated: the companions and the station judge every message's age by the
wall clock, and the built-in vehicles fly in real time beside them (their lock-step clock is for
one process only). ``--battery-speed`` shortens the charging cycle instead, so that an hour holds
many of them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

from gammawatch.config import Deployment, dumps, load
from gammawatch.errors import ConfigError

from . import demo

PAD_MARGIN = 0.4  # m: Layout.along_edge's pads inside the field's edges
WARM_UP_S = 300.0  # s: imports, caches and Zenoh's buffers settle; growth is fitted after it
_PAGE_MB = os.sysconf("SC_PAGE_SIZE") / 2**20
_TICKS = os.sysconf("SC_CLK_TCK")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    demo.add_arguments(parser)
    parser.set_defaults(drones=8, duration=3600.0, status_every=30.0)
    parser.add_argument("--sample-every", type=float, default=5.0, help="seconds between memory samples (default 5)")


def wide_enough(base: Deployment, drones: int) -> Deployment:
    """``base`` with its field widened east and west, if need be, to hold ``drones`` pads along its
    southern and northern edges, ``base.pad_spacing()`` apart (Layout.along_edge): the paper's
    3.3 m floor holds six at the defaults' 0.9 m."""
    f = base.field
    per_edge = math.ceil(drones / 2)
    half = (2 * PAD_MARGIN + base.pad_spacing() * (per_edge - 1)) / 2
    half = math.ceil(half / f.res - 1e-9) * f.res  # a whole number of cells
    centre = (f.x_min + f.x_max) / 2
    if f.x_max - f.x_min >= 2 * half:
        return base
    return msgspec.structs.replace(base, field=msgspec.structs.replace(f, x_min=centre - half, x_max=centre + half))


def _children(pid: int) -> list[int]:
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return []
    found: list[int] = []
    for tid in tasks:
        try:
            found += [int(c) for c in Path(f"/proc/{pid}/task/{tid}/children").read_text().split()]
        except OSError:
            continue
    return found


def usage(pid: int) -> tuple[float, float] | None:
    """(resident memory in MB, CPU seconds so far), None for a process gone or a zombie (exited,
    not yet reaped)."""
    try:
        pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (OSError, IndexError, ValueError):
        return None
    utime, stime = (int(x) for x in stat.rsplit(")", 1)[1].split()[11:13])  # fields 14 and 15
    return (pages * _PAGE_MB, (utime + stime) / _TICKS) if pages else None


def _name(pid: int) -> str | None:
    """The mission's name for a process: ground_station, vehicles, companion-d3 (MAVSDK 4 runs
    in the companion's own process, with no mavsdk_server beside it)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return None
    if "gammawatch.ground_station" in argv:
        return "ground_station"
    if "gammawatch.companion" in argv and "--drone" in argv[:-1]:
        return f"companion-{argv[argv.index('--drone') + 1]}"
    if "gammawatch.sitl" in argv and "swarm" in argv:
        return "vehicles"
    return None


def mission_processes(root: int) -> dict[str, int]:
    """The processes of the mission that ``root`` started, by name."""
    return {name: pid for pid in _children(root) if (name := _name(pid)) is not None}


@dataclass
class Series:
    """One process name's samples (s since the start, RSS in MB, CPU s) and every pid it ran as."""

    t: list[float] = field(default_factory=list)
    mb: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)
    pids: list[int] = field(default_factory=list)

    def figures(self, warm_up: float) -> dict:
        t, mb = np.array(self.t), np.array(self.mb)
        after = t >= min(warm_up, t[-1] / 2)  # a short run fits its second half
        slope = float(np.polyfit(t[after] / 3600.0, mb[after], 1)[0]) if after.sum() >= 3 else None
        span = t[-1] - t[0]
        return {
            "start_mb": round(float(mb[0]), 1), "end_mb": round(float(mb[-1]), 1), "peak_mb": round(float(mb.max()), 1),
            "slope_mb_per_h": None if slope is None else round(slope, 2),  # fitted after the warm-up
            # cores it kept busy between its first and last sample (one pid: CPU s is per process)
            "cpu_cores": round((self.cpu[-1] - self.cpu[0]) / span, 3) if span > 0 and len(self.pids) == 1 else None,
            "samples": len(t), "pids": len(self.pids),
        }


class Sampler(threading.Thread):
    """Samples the mission's processes until ``until`` (monotonic): RSS per name, and who vanished."""

    def __init__(self, every: float, until: float, progress_every: float) -> None:
        super().__init__(name="soak-sampler", daemon=True)
        self.every, self.until, self.progress_every = every, until, progress_every
        self.started = time.monotonic()
        self.series: dict[str, Series] = {}
        self.vanished: list[dict] = []  # processes that exited while the mission ran
        self._lock = threading.Lock()

    def run(self) -> None:
        last: dict[str, int] = {}
        next_progress = self.started + self.progress_every
        while (now := time.monotonic()) < self.until:
            elapsed = now - self.started
            seen = {name: (pid, u) for name, pid in mission_processes(os.getpid()).items() if (u := usage(pid)) is not None}
            alive = {name: pid for name, (pid, _) in seen.items()}
            with self._lock:
                for name, pid in last.items():
                    if alive.get(name) != pid:
                        self.vanished.append({"process": name, "pid": pid, "t": round(elapsed, 1)})
                for name, (pid, (mb, cpu)) in seen.items():
                    s = self.series.setdefault(name, Series())
                    s.t.append(elapsed)
                    s.mb.append(mb)
                    s.cpu.append(cpu)
                    if not s.pids or s.pids[-1] != pid:
                        s.pids.append(pid)
            last = alive
            if now >= next_progress and alive:
                print(f"  {elapsed:6.0f} s  memory {self.line()}", flush=True)
                next_progress += self.progress_every
            time.sleep(max(0.0, min(self.every, self.until - time.monotonic())))

    def line(self) -> str:
        with self._lock:
            now = {name: s.mb[-1] for name, s in self.series.items() if s.mb}
            grown = {name: s.mb[-1] - s.mb[0] for name, s in self.series.items() if s.mb}
        if not now:
            return "no process yet"
        top = max(grown, key=lambda n: grown[n])
        return f"{sum(now.values()):.0f} MB in {len(now)} processes; most grown {top} {now[top]:.0f} MB ({grown[top]:+.1f} MB)"

    def figures(self, warm_up: float) -> dict:
        with self._lock:
            return {
                "memory": {name: s.figures(warm_up) for name, s in sorted(self.series.items()) if s.t},
                "vanished": list(self.vanished),
            }


def run(args: argparse.Namespace) -> int:
    if args.duration is None or not (args.duration > 0 and math.isfinite(args.duration)):
        print(f"error: --duration must be a positive number of seconds, got {args.duration}", flush=True)
        return 2
    if not args.sample_every > 0:
        print(f"error: --sample-every must be positive, got {args.sample_every}", flush=True)
        return 2
    out, args.workdir = args.json, args.workdir or Path(tempfile.mkdtemp(prefix="gammawatch-soak-"))
    args.json = args.workdir / "mission.json"  # the demo's figures, merged below
    args.workdir.mkdir(parents=True, exist_ok=True)
    try:
        base = load(args.config) if args.config is not None else Deployment()
    except ConfigError as exc:
        print(f"error: {exc}", flush=True)
        return 2
    widened = wide_enough(base, args.drones)
    if widened is not base:
        f = widened.field
        print(f"  the field widened to {f.x_max - f.x_min:.2f} m × {f.y_max - f.y_min:.2f} m for {args.drones} pads "
              f"{base.pad_spacing():g} m apart", flush=True)
        args.config = args.workdir / "soak-base.toml"
        args.config.write_text(dumps(widened))
    sampler = Sampler(args.sample_every, time.monotonic() + args.duration, progress_every=max(60.0, args.status_every))
    print(f"gammawatch soak: {args.drones} drones for {args.duration:g} s in real time; memory sampled every "
          f"{args.sample_every:g} s", flush=True)
    sampler.start()
    code = demo.run(args)
    sampler.join(timeout=args.sample_every + 5.0)
    if not args.json.exists():  # the demo refused its arguments or stopped before any figure
        return code or 1
    figures = json.loads(args.json.read_text())
    watched = sampler.figures(WARM_UP_S)
    figures |= watched | {"crashes": len(watched["vanished"]) + (code != 0), "exit_code": code}
    print("soak:", flush=True)
    for name, m in watched["memory"].items():
        print(f"  {name:16s} RSS {m['start_mb']:7.1f} → {m['end_mb']:7.1f} MB (peak {m['peak_mb']:.1f}), "
              f"growth {m['slope_mb_per_h']} MB/h, {m['cpu_cores']} cores", flush=True)
    print(f"  crashes {figures['crashes']} (vanished while flying: {watched['vanished'] or 'none'}; demo exit {code})", flush=True)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(figures, indent=2) + "\n")
        print(f"  figures written to {out}", flush=True)
    return code or (1 if watched["vanished"] else 0)
