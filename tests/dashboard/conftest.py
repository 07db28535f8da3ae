"""A running mission for the dashboard's browser tests, the dashboard beside it and headless Chromium.

The mission is ``python -m gammawatch.sitl demo`` (a ground station, built-in simulated
vehicles and one companion per drone, all separate processes on loopback); the dashboard
runs from a copy of the demo's deployment with a token file and a free port. Chromium is
Debian's, driven by Playwright with ``executable_path``: without either the tests skip and
say why.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import msgspec
import pytest

from gammawatch.config import Deployment, dumps, load
from gammawatch.sitl.ports import free_port

DRONES = 2
TOKEN = "test-token-5f1c"  # a test's own token, on loopback
ARTIFACTS = Path(__file__).parents[2] / "out" / "test-artifacts"


def chromium() -> str | None:
    return shutil.which("chromium")


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc: the demo starts each in a session of its own)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid:
                kids.append(int(stat.parent.name))
    return kids


def _kill(proc: subprocess.Popen) -> None:
    """SIGKILL the demo's children, then the demo: simulated vehicles need no landing."""
    for pid in _children(proc.pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    proc.kill()
    proc.wait(timeout=10)


def _wait_for(what: str, ready, timeout: float, proc: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, f"{what}: the process exited\n{log.read_text()[-3000:]}"
        assert time.monotonic() < deadline, f"{what}: not within {timeout:g} s\n{log.read_text()[-3000:]}"
        time.sleep(0.1)


@dataclass(frozen=True)
class Mission:
    workdir: Path
    cfg: Deployment
    url: str


def _listening(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
    except OSError:
        return False
    return True


# module-scoped, not session-scoped: torn down once test_browser.py is done. Kept for the
# session, Playwright's sync API held an event loop running on the main thread (every later
# asyncio.run failed) and the mission's processes loaded the machine for every later test.
@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Mission]:
    if chromium() is None:
        pytest.skip("no chromium on PATH (Debian's chromium: .ci/run installs it with apt-get when CI=true)")
    pytest.importorskip("playwright.sync_api", reason="Playwright for Python is not installed (the test extra)")
    tmp = tmp_path_factory.mktemp("dashboard")
    work = tmp / "work"
    demo_log = tmp / "demo.log"
    with demo_log.open("wb") as out:
        demo = subprocess.Popen(
            [sys.executable, "-m", "gammawatch.sitl", "demo", "--drones", str(DRONES), "--duration", "300",
             "--workdir", str(work), "--status-every", "5"],
            stdout=out, stderr=subprocess.STDOUT,
        )
    try:
        _wait_for("the demo's deployment", (work / "demo.toml").exists, 20, demo, demo_log)
        time.sleep(0.2)  # written in one call; read it whole
        cfg = load(work / "demo.toml")
        token_file = tmp / "token"
        token_file.write_text(TOKEN + "\n")
        port = free_port()
        cfg = msgspec.structs.replace(cfg, dashboard=msgspec.structs.replace(cfg.dashboard, token_file=str(token_file), port=port))
        config = tmp / "dashboard.toml"
        config.write_text(dumps(cfg))
        dash_log = tmp / "dashboard.log"
        with dash_log.open("wb") as out:
            dash = subprocess.Popen(
                [sys.executable, "-m", "gammawatch.ground_station", "dashboard", "--config", str(config)],
                stdout=out, stderr=subprocess.STDOUT,
            )
        try:
            _wait_for("the dashboard's port", lambda: _listening(port), 20, dash, dash_log)
            yield Mission(work, cfg, f"http://127.0.0.1:{port}/")
        finally:
            dash.send_signal(signal.SIGTERM)
            try:
                dash.wait(timeout=10)
            except subprocess.TimeoutExpired:
                dash.kill()
                dash.wait()
            print(f"dashboard log:\n{dash_log.read_text()[-2000:]}")
    finally:
        _kill(demo)


@pytest.fixture(scope="module")
def browser(mission: Mission) -> Iterator[object]:
    from playwright.sync_api import sync_playwright

    from gammawatch.ground_station.dashboard.screenshot import launch_args

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium(), headless=True, args=launch_args())
        yield b
        b.close()


@pytest.fixture(scope="module")
def page(browser, mission: Mission):
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(mission.url)
    yield page
    assert not errors, errors  # no script error all session long
    page.close()
