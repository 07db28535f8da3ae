"""``python -m gammawatch.sitl soak``, short: the CI version of the hour-long soak.

Three drones, not eight: eight companions, their station and their vehicles keep the two cores
of CI busy (each companion's control loop ran late and the team's states went stale in an
eight-drone run here). Five minutes of mission, as issue 13 asks of CI. The run must
end clean with the demo's figures held (``check_mission``), every process sampled, none lost,
restarted or crashed, and no memory growth in its second half beyond what a leak-free process
shows (allocator and Zenoh buffer noise).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from demo.test_demo import BATTERY_SPEED, check_mission

pytestmark = [pytest.mark.slow, pytest.mark.timeout(720)]

DURATION_S = 300.0  # of mission: each of three drones lands, charges and flies again, several times at BATTERY_SPEED
MAX_GROWTH_MB = 30.0  # RSS a process may gain over the run's second half
PROCESSES = {"ground_station", "vehicles", "companion-d1", "companion-d2", "companion-d3"}


def test_a_short_soak_ends_clean_with_bounded_memory_and_the_demos_figures(tmp_path: Path) -> None:
    out = tmp_path / "soak.json"
    done = subprocess.run(
        [
            sys.executable, "-m", "gammawatch.sitl", "soak", "--drones", "3", "--duration", f"{DURATION_S:g}",
            "--battery-speed", f"{BATTERY_SPEED:g}", "--sample-every", "2", "--status-every", "10",
            "--workdir", str(tmp_path / "work"), "--json", str(out),
        ],
        capture_output=True, text=True, timeout=660, check=False,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    figures = json.loads(out.read_text())
    check_mission(figures, tmp_path / "work")
    assert figures["crashes"] == 0 and figures["vanished"] == [], figures["vanished"]
    assert figures["restarts"] == {"station": 0, "companions": {}}, figures["restarts"]
    memory = figures["memory"]
    assert set(memory) == PROCESSES, memory.keys()
    for name, m in memory.items():
        # sampled all along: one pid, a sample every 2 s for the whole run
        assert m["pids"] == 1 and m["samples"] >= 0.8 * DURATION_S / 2, (name, m)
        grown = m["slope_mb_per_h"] * DURATION_S / 2 / 3600.0
        assert grown <= MAX_GROWTH_MB, (name, m)
    assert "memory" in done.stdout and "J =" in done.stdout  # it showed progress
