"""The dashboard process on its own: what stops it at start, and a station that comes up after it."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from helpers.processes import GroundProcess, free_port, port_of, write_config


def dashboard(config: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "gammawatch.ground_station", "dashboard", "--config", str(config), *args]


def test_a_token_file_that_is_not_there_stops_the_start(tmp_path: Path) -> None:
    config = write_config(tmp_path, "dash")
    config.write_text(config.read_text() + f'[dashboard]\ntoken_file = "{tmp_path / "no-token"}"\n')
    done = subprocess.run(dashboard(config), capture_output=True, text=True, timeout=30, check=False)
    assert done.returncode == 2
    assert "dashboard.token_file" in done.stderr and "cannot be read" in done.stderr


def test_the_dashboard_waits_for_a_station_started_after_it(tmp_path: Path) -> None:
    config, port = write_config(tmp_path, "dash"), free_port()
    log = tmp_path / "dashboard.log"
    with log.open("wb") as out:
        dash = subprocess.Popen(dashboard(config, "--port", str(port)), stdout=out, stderr=subprocess.STDOUT)
    ground = None
    try:
        deadline = time.monotonic() + 15
        while "not reachable" not in log.read_text():
            assert dash.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        ground = GroundProcess(config, port_of(config))
        while True:
            assert dash.poll() is None and time.monotonic() < deadline + 15, log.read_text()
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.1)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as page:
            assert page.status == 200 and b"gammawatch" in page.read()
    finally:
        dash.terminate()
        dash.wait(10)
        if ground is not None:
            ground.stop()
