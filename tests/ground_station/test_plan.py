"""``python -m gammawatch.ground_station plan``: the level a fleet holds, measured by flying it."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from gammawatch.config import dumps
from gammawatch.ground_station.plan import HELD, measure, plan
from gammawatch.sitl.demo import demo_deployment

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory):
    return demo_deployment(3, tmp_path_factory.mktemp("plan"), 4.0)


def test_the_level_found_is_one_the_flown_mission_keeps(deployment) -> None:
    level = measure(deployment, objects=1, duration=120.0)
    kept = [g for g, share in level.trials if share >= HELD]
    missed = [g for g, share in level.trials if share < HELD]
    assert level.gamma == max(kept)  # the highest trial kept ...
    assert level.share >= HELD
    assert all(g > level.gamma for g in missed)  # ... and every trial above it was missed
    assert level.trials[0][0] >= level.gamma  # it started from the (optimistic) sweep bound
    # what that mission kept up, measured: no more drones covering than the fleet, fewer searching
    assert 0.0 < level.searching <= level.airborne <= len(deployment.drones)


def test_the_plan_reports_the_duty_cycle_and_a_fleet_for_a_level(deployment) -> None:
    p = plan(deployment, objects=1, gamma=-9.0)
    assert p.duty == pytest.approx(p.t_flight / (p.t_flight + p.t_charge + p.t_turnaround))
    assert p.airborne == pytest.approx(3 * p.duty)
    assert p.fleet_for is not None and p.fleet_for <= 3  # three drones hold −9: the level found is above it
    assert "level held (flown)" in p.table()


def test_the_command_prints_a_table_writes_json_and_refuses_bad_input(deployment, tmp_path: Path) -> None:
    config = tmp_path / "d.toml"
    config.write_text(dumps(deployment))
    out = tmp_path / "plan.json"
    command = [sys.executable, "-m", "gammawatch.ground_station", "plan", "--config", str(config)]
    done = subprocess.run([*command, "--json", str(out)], capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    assert "duty cycle" in done.stdout and "J ≥ γ in" in done.stdout  # the table, after the trials' progress
    saved = json.loads(out.read_text())
    assert saved["drones"] == 3 and saved["level"]["share"] >= HELD
    for bad, why in ((["--objects", "-1"], "--objects"), (["--gamma", "0.5"], "--gamma"), (["--objects", "4"], "sim.objects")):
        refused = subprocess.run([*command, *bad], capture_output=True, text=True, timeout=60, check=False)
        assert refused.returncode == 2 and why in refused.stderr, refused.stderr


def test_a_fleet_is_laid_at_the_deployments_own_pad_spacing(tmp_path: Path) -> None:
    """A site with a wider d_avd lays its pads that much further apart, for the demo and the
    plan alike: laid at the defaults' 0.9 m, three pads in a row 1.25 m apart would be refused."""
    from gammawatch.config import loads
    from gammawatch.ground_station.plan import with_fleet

    wide = loads("[controller]\nd_avd = 1.0\n[[drones]]\nid = 'd1'\npad = [-1.0, 0.0]\nmavlink = 'udpin://127.0.0.1:14540'\n")
    assert wide.pad_spacing() == pytest.approx(1.4)
    for cfg in (demo_deployment(3, tmp_path, 4.0, wide), with_fleet(wide, 3)):
        pads = [d.pad for d in cfg.drones]
        assert len(pads) == 3 and min(math.dist(a, b) for a, b in itertools.combinations(pads, 2)) >= 1.4 - 1e-9, pads
