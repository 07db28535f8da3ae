"""``python -m gammawatch.sitl paper``: the paper's Section 5 reproduced, deterministic, with clear errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gammawatch.field import Field
from gammawatch.params import SearchParams
from gammawatch.sitl.paper import SCENARIOS, PaperConfig, simulate


def paper(*args: str, tmp: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gammawatch.sitl", "paper", "--no-progress", *args],
        check=False, capture_output=True, text=True, timeout=600,
    )


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["fig5", "fig6"])
def test_constraint_based_controller_keeps_the_level(scenario: str, tmp_path: Path) -> None:
    out = tmp_path / "figures.json"
    done = paper("--scenario", scenario, "--controller", "cbf", "--json", str(out))
    assert done.returncode == 0, done.stderr
    figures = json.loads(out.read_text())
    assert figures["scenario"] == scenario and figures["gamma"] == SCENARIOS[scenario][0]
    cbf = figures["controllers"]["cbf"]
    assert cbf["share_ok"] >= 0.999, cbf
    assert cbf["qp_failures"] == 0
    assert "cbf" in done.stdout and "J≥γ" in done.stdout


def test_json_has_every_figure_for_every_controller(tmp_path: Path) -> None:
    out, png = tmp_path / "f.json", tmp_path / "f.png"
    done = paper("--duration", "0.3", "--json", str(out), "--plot", str(png))
    assert done.returncode == 0, done.stderr
    figures = json.loads(out.read_text())
    assert set(figures["controllers"]) == {"cbf", "gradient", "santos"}
    for f in figures["controllers"].values():
        assert {"share_ok", "min_J", "first_violation_s", "mean_speed", "qp_failures"} <= set(f)
        assert 0.0 <= f["share_ok"] <= 1.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_seed_same_figures(tmp_path: Path) -> None:
    runs = []
    for k in range(2):
        out = tmp_path / f"{k}.json"
        assert paper("--seed", "7", "--drones", "4", "--duration", "0.5", "--json", str(out)).returncode == 0
        runs.append(json.loads(out.read_text()))
    assert runs[0] == runs[1]
    other = tmp_path / "other.json"
    paper("--seed", "8", "--drones", "4", "--duration", "0.5", "--json", str(other))
    assert json.loads(other.read_text())["controllers"] != runs[0]["controllers"]


def test_recovery_from_a_dirty_field_is_reported() -> None:
    """φ ≡ 1 at the start puts J(0) near b|Q∖C| = −13.3, below γ; report when it recovers."""
    cfg = PaperConfig(
        field=Field(-2, 2, -2, 2, 0.04), search=SearchParams(gamma=-12.0),
        initial=np.array(SCENARIOS["fig5"][1]), duration=12.0, dt=0.02, phi0=1.0,
    )
    figures = simulate(cfg, "cbf", progress=False).figures(cfg.search.gamma)
    assert figures["first_violation_s"] == 0.0
    assert figures["recovery_s"] is not None and 1.0 < figures["recovery_s"] < 12.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--phi0", "2"], "phi0 must be in"),
        (["--dt", "0"], "dt must be"),
        (["--duration", "-1"], "duration must be"),
        (["--drones", "0"], "drones must be at least 1"),
        (["--gamma", "1"], "gamma must be negative"),
        (["--res", "0.03"], "not a whole number of cells"),
        (["--margin", "-0.1"], "margin must be"),
    ],
)
def test_bad_options_get_a_clear_error(args: list[str], message: str) -> None:
    done = paper(*args)
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr
