"""``python -m gammawatch.sitl bench dashboard``: the operator's page with 50 drones, timed in headless Chromium.

A real ground station (a subprocess) integrates φ for N synthetic drones whose states this
process publishes over Zenoh on loopback at 20 Hz (circles around their pads, most airborne,
some charging, certificate values that move); the dashboard (a subprocess) serves the page;
Debian's chromium, driven by Playwright, loads it. After a warm-up the page's own figures
are read: the time of each redraw (``performance.now()`` around it: map, chart, table,
header), the time to paint each push's φ blocks into the map's ImageData, and the pushes it
received per second; and the CPU the dashboard process used meanwhile (its validation of
every state and tile, the frames).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgspec
import numpy as np

from gammawatch.config import Deployment, DroneSection, FieldSection, dumps
from gammawatch.protocol import Certificate, DroneState, Fsm, Keys, Tiling, encode, search_spec
from gammawatch.protocol.session import companion_session

from ..ports import free_port
from .report import print_rows, write_json

STATE_RATE = 20.0  # Hz: a companion's
ORBIT = 1.0  # m around the pad
OMEGA = 0.25  # rad/s: 0.25 m/s, under u_max
CHARGING_EVERY = 10  # every tenth drone sits on its pad


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--drones", type=int, default=50, help="team size (default 50)")
    parser.add_argument("--side", type=float, default=30.0, help="field side in m (default 30, at 0.1 m: 300 × 300 cells)")
    parser.add_argument("--seconds", type=float, default=15.0, help="seconds measured after a 5 s warm-up (default 15)")
    parser.add_argument("--json", type=Path, help="write the figures as JSON here")


def deployment(drones: int, side: float, workdir: Path) -> Deployment:
    """A square field with the pads on a grid, a station and a dashboard on free loopback ports."""
    cols = math.ceil(math.sqrt(drones))
    rows = math.ceil(drones / cols)
    pads = [((k % cols + 0.5) * side / cols, (k // cols + 0.5) * side / rows) for k in range(drones)]
    base = Deployment()
    return msgspec.structs.replace(
        base,
        mission="bench",
        field=FieldSection(x_min=0.0, x_max=side, y_min=0.0, y_max=side, res=0.1),
        drones=tuple(DroneSection(id=f"d{k + 1}", pad=pad, mavlink=f"udpin://127.0.0.1:{20000 + k}") for k, pad in enumerate(pads)),
        zenoh=msgspec.structs.replace(base.zenoh, listen=(f"tcp/127.0.0.1:{free_port()}",)),
        ground=msgspec.structs.replace(
            base.ground, snapshot_path=str(workdir / "phi.snapshot"), record_path=str(workdir / "mission.sqlite"),
        ),
        dashboard=msgspec.structs.replace(base.dashboard, port=free_port()),
    )


def _wait_listening(port: int, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{what} exited ({proc.returncode})")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"{what} never listened on {port}")


def fly(cfg: Deployment, stop: threading.Event) -> None:
    """The team's states at 20 Hz: what N companions would publish."""
    keys, grid = Keys(cfg.mission), cfg.field.grid()
    field, tiling = grid.fingerprint(), Tiling(grid, cfg.ground.tile_cells)
    search = search_spec(cfg.search.params())
    pads = np.array([d.pad for d in cfg.drones])
    with companion_session(cfg.zenoh) as session:
        seq, t0 = 0, time.monotonic()
        while not stop.is_set():
            seq += 1
            now, elapsed = time.time(), time.monotonic() - t0
            for k, d in enumerate(cfg.drones):
                charging = k % CHARGING_EVERY == CHARGING_EVERY - 1
                a = OMEGA * elapsed + k
                pos = pads[k] if charging else pads[k] + ORBIT * np.array([math.cos(a), math.sin(a)])
                vel = (0.0, 0.0) if charging else (-ORBIT * OMEGA * math.sin(a), ORBIT * OMEGA * math.cos(a))
                cert = Certificate(
                    h_J_share=0.05 * math.sin(a), h_avd=4.0 + math.cos(a), h_chg=300.0 * (1 + math.sin(0.1 * a)),
                    slack_lambda=max(0.0, 0.02 * math.sin(2 * a)),
                )
                state = DroneState(
                    field=field, t=now, id=d.id, seq=seq, pos=(float(pos[0]), float(pos[1])), alt=0.0 if charging else 1.2,
                    vel=vel, E=2000.0 + 1500.0 * (0.5 + 0.5 * math.sin(0.05 * elapsed + k)),
                    fsm=Fsm.CHARGING if charging else Fsm.AIRBORNE, delta=0, cert=cert, loop_period=0.05, search=search,
                )
                session.put(tiling.state_key(keys, d.id, state.pos), encode(state))
            time.sleep(max(0.0, seq / STATE_RATE - (time.monotonic() - t0)))


def cpu_seconds(pid: int) -> float:
    """User and system CPU time a process has used (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def browse(url: str, warmup: float, seconds: float, dashboard_pid: int) -> dict:
    from playwright.async_api import async_playwright

    from gammawatch.ground_station.dashboard.screenshot import HEIGHT, WIDTH, chromium, launch_args

    async with async_playwright() as p:
        browser = await p.chromium.launch(executable_path=chromium(), headless=True, args=launch_args())
        page = await browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
        await page.goto(url)
        await asyncio.sleep(warmup)
        await page.evaluate("() => { for (const k of ['frameMs', 'pushAt', 'paintMs']) window.gwStats[k].length = 0; }")
        cpu = cpu_seconds(dashboard_pid)
        await asyncio.sleep(seconds)
        cpu = cpu_seconds(dashboard_pid) - cpu
        figures = await page.evaluate("""() => ({
            frameMs: window.gwStats.frameMs, pushAt: window.gwStats.pushAt, paintMs: window.gwStats.paintMs,
            rows: document.querySelectorAll('#drones tbody tr').length, drops: document.querySelector('#g-drops').textContent,
        })""")
        await browser.close()
    return figures | {"cpu": cpu / seconds}


def measure(drones: int, side: float, seconds: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="gammawatch-bench-") as tmp:
        work = Path(tmp)
        cfg = deployment(drones, side, work)
        config = work / "bench.toml"
        config.write_text(dumps(cfg))
        stop = threading.Event()
        flying = threading.Thread(target=fly, args=(cfg, stop), daemon=True)
        procs: list[subprocess.Popen] = []
        try:
            with (work / "ground.log").open("wb") as log:
                station = [sys.executable, "-m", "gammawatch.ground_station", "--config", str(config)]
                procs.append(subprocess.Popen(station, stdout=log, stderr=log))
            _wait_listening(int(cfg.zenoh.listen[0].rsplit(":", 1)[1]), procs[0], "the ground station")
            flying.start()
            with (work / "dashboard.log").open("wb") as log:
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "gammawatch.ground_station", "dashboard", "--config", str(config)], stdout=log, stderr=log,
                ))
            _wait_listening(cfg.dashboard.port, procs[1], "the dashboard")
            seen = asyncio.run(browse(f"http://127.0.0.1:{cfg.dashboard.port}/", 5.0, seconds, procs[1].pid))
        finally:
            stop.set()
            for proc in reversed(procs):
                proc.terminate()
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    proc.kill()
            flying.join(5)
    frame, paint, pushes = np.array(seen["frameMs"]), np.array(seen["paintMs"]), np.array(seen["pushAt"])
    grid = cfg.field.grid()
    return {
        "drones": drones, "drones_shown": seen["rows"], "cells": grid.nx * grid.ny, "seconds": seconds,
        "frames": len(frame), "frame_p50_ms": float(np.percentile(frame, 50)), "frame_p95_ms": float(np.percentile(frame, 95)),
        "frame_max_ms": float(frame.max()),
        "paint_p50_ms": float(np.percentile(paint, 50)) if len(paint) else None,
        "paint_p95_ms": float(np.percentile(paint, 95)) if len(paint) else None,
        "pushes_per_s": float((len(pushes) - 1) / (pushes[-1] - pushes[0]) * 1e3) if len(pushes) > 1 else 0.0,
        "push_rate": cfg.dashboard.push_rate, "drops": seen["drops"], "dashboard_cpu": seen["cpu"],
    }


def run(args: argparse.Namespace) -> int:
    from gammawatch.ground_station.dashboard.screenshot import chromium

    if chromium() is None:
        print("bench dashboard: needs chromium on PATH (apt-get install chromium)", file=sys.stderr)
        return 2
    f = measure(args.drones, args.side, args.seconds)
    ms = lambda x: "–" if x is None else f"{x:.2f}"
    print_rows(
        f"the dashboard in headless Chromium: {f['drones']} drones ({f['drones_shown']} shown), {f['cells']} cells, {f['seconds']:g} s",
        ["redraws", "redraw p50 ms", "p95 ms", "max ms", "φ paint p50 ms", "p95 ms", "pushes/s", "push rate", "server CPU", "drops"],
        [[str(f["frames"]), ms(f["frame_p50_ms"]), ms(f["frame_p95_ms"]), f"{f['frame_max_ms']:.1f}",
          ms(f["paint_p50_ms"]), ms(f["paint_p95_ms"]), f"{f['pushes_per_s']:.2f}", f"{f['push_rate']:g} Hz",
          f"{f['dashboard_cpu']:.0%}", f["drops"]]],
    )
    if args.json is not None:
        write_json(args.json, f)
    return 0
