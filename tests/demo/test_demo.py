"""``python -m gammawatch.sitl demo`` headless: every process separate, real Zenoh, real MAVSDK.

Three drones fly long enough for each to land, charge and take off again. What a mission
must never do is checked on the recorded minima (docs/design.md §6), not on the continuous theory.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gammawatch.certificate import performance_from
from gammawatch.companion.link import BATTERY_HZ
from gammawatch.config import Deployment, load
from gammawatch.density import nearest_sq_distance, step_phi
from gammawatch.ground_station.record import MissionRecord

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]

BATTERY_SPEED = 4.0  # K_chg four times the paper's: a flight of ~25 s, a charge of ~12 s
# the measured horizontal speed may exceed u_max by this share: what a velocity loop that
# overshoots adds before the companion has measured it (docs/design.md §6)
SPEED_TOLERANCE = 0.2


def run_demo(tmp_path: Path, *extra: str, duration: float = 80.0) -> tuple[dict, subprocess.CompletedProcess]:
    out = tmp_path / "figures.json"
    done = subprocess.run(
        [
            sys.executable, "-m", "gammawatch.sitl", "demo", "--drones", "3", "--duration", f"{duration:g}",
            "--battery-speed", f"{BATTERY_SPEED:g}", "--workdir", str(tmp_path / "work"),
            "--json", str(out), "--status-every", "10", *extra,
        ],
        capture_output=True, text=True, timeout=400, check=False,  # the output goes into the failure
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return json.loads(out.read_text()), done


def J_from_the_record(workdir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each tick's recorded J and γ, and J recomputed from the recorded coverage alone.

    The full-grid reference integrates φ from the start (one epoch: the demo never restarts
    the station) under the positions each tick recorded, independently of the station's
    integrator; J at a tick is that φ under that tick's footprints (eq. 5).
    """
    cfg = load(workdir / "demo.toml")
    field, search = cfg.field.grid(), cfg.search.params()
    record = MissionRecord(cfg.ground.record_path)
    try:
        (started,) = record.rows("event", "WHERE kind = 'started'")
        ticks = record.rows("tick")
    finally:
        record.close()
    phi, t, recomputed = np.full(field.shape, cfg.ground.initial_phi), started["t"], []
    covered = np.zeros(field.shape, dtype=bool)  # nobody, until the first tick
    for tick in ticks:
        phi = step_phi(phi, covered, tick["t"] - t, search.rates)
        d2 = nearest_sq_distance(field, np.frombuffer(tick["positions"]).reshape(-1, 2))
        recomputed.append(performance_from(d2, phi, search, field.cell_area))
        t, covered = tick["t"], d2 <= search.R**2
    return np.array([r["J"] for r in ticks]), np.array([r["gamma"] for r in ticks]), np.array(recomputed)


def check_mission(figures: dict, workdir: Path, charge_cycles: bool = True) -> None:
    cfg = Deployment()
    K = cfg.controller.K_chg * BATTERY_SPEED
    # E is read in whole percents at 2 Hz and acted on at the control rate: a drone may
    # be one report, one tick and one percent below E_min before it starts to land
    margin = K * (1 / BATTERY_HZ + 1 / cfg.companion.control_rate) + cfg.companion.E_full / 100
    assert figures["drones"] == 3
    assert figures["min_pair_distance_m"] is not None
    assert figures["min_pair_distance_m"] >= figures["d_avd"], figures
    assert figures["min_battery"] >= figures["E_min"] - margin, (figures, margin)
    assert figures["time_outside_field_s"] == 0.0, figures
    assert figures["qp_failures"] == 0
    assert figures["peak_speed_mps"] <= figures["u_max"] * (1 + SPEED_TOLERANCE), figures
    # whenever the certificate says it is in force, J ≥ γ (issue 11: in every demo and test mission)
    assert figures["share_J_ge_gamma_in_force"] is None or figures["share_J_ge_gamma_in_force"] >= 0.999, figures
    for drone in ("d1", "d2", "d3"):
        landed = [x["t"] for x in figures["landings"] if x["drone"] == drone]
        took_off = [x["t"] for x in figures["takeoffs"] if x["drone"] == drone]
        assert took_off, f"{drone} never took off: {figures}"
        if charge_cycles:
            assert landed, f"{drone} never landed to charge: {figures}"
            assert any(t > landed[0] for t in took_off), f"{drone} never took off again after charging: {figures}"
    # the share is that of the station's ticks, every one of them, with J as φ truly was
    J, gamma, reference = J_from_the_record(workdir)
    integration_rate = Deployment().ground.integration_rate
    assert len(J) >= 0.5 * figures["duration_s"] * integration_rate, (len(J), figures["duration_s"])
    assert np.allclose(J, reference, rtol=1e-6, atol=1e-9), np.abs(J - reference).max()
    assert figures["share_J_ge_gamma"] == pytest.approx(np.mean(reference >= gamma), abs=1.0 / len(J))
    assert figures["min_J"] == pytest.approx(reference.min(), rel=1e-6)


def test_three_drones_each_charge_once_and_stay_safe(tmp_path: Path) -> None:
    figures, done = run_demo(tmp_path)
    check_mission(figures, tmp_path / "work")
    assert "shutting down" in done.stdout and "J =" in done.stdout  # it showed progress


def test_a_vehicle_that_overshoots_stays_inside_apart_and_near_its_speed(tmp_path: Path) -> None:
    """The built-in vehicles with a second-order, underdamped response (PX4-like): the margins
    follow the response each companion identifies, not the one they were first measured on,
    starting from the overshoot the demo declares for its simulated loop (docs/design.md §6)."""
    figures, done = run_demo(tmp_path, "--response", "second")
    assert load(tmp_path / "work" / "demo.toml").companion.response.overshoot == pytest.approx(0.326, abs=1e-3)
    assert "companion.response.overshoot" in done.stdout
    check_mission(figures, tmp_path / "work")
    # its lag reads as at least the true mean lag (0.3 s): the stopping point never lags the vehicle
    assert all(tau >= 0.3 for tau in figures["tau_s"].values()), figures["tau_s"]


def test_a_vehicle_whose_velocity_estimate_drifts_is_flown_against_it(tmp_path: Path) -> None:
    """The built-in vehicles' velocity estimates wander as PX4 SIH's do (0.05 m/s RMS per axis,
    flown as u − b), and the companions fly against the bias they measure (``max_bias_correction``,
    docs/design.md §6): the mission stays inside, apart and near its speed (issue 10)."""
    figures, done = run_demo(tmp_path, "--estimate-bias", "0.05")  # the demo answers it: no --config
    assert load(tmp_path / "work" / "demo.toml").companion.response.max_bias_correction > 0
    assert "max_bias_correction" in done.stdout
    # the states carry the velocity the position moves at (the reported one less the correction)
    check_mission(figures, tmp_path / "work")


def test_the_planners_level_is_the_one_the_mission_holds(tmp_path: Path) -> None:
    """``--gamma auto`` flies the level ``ground_station plan`` measured for this fleet: the
    mission then keeps J ≥ γ, its certificate is in force whenever it says so, and what it
    holds in 95 % of its ticks is within 10 % of what the planner said (issue 11)."""
    # as long as the planner flies its trials (three cycles): the two then see the same stretch of mission
    figures, done = run_demo(tmp_path, "--gamma", "auto", duration=160.0)
    check_mission(figures, tmp_path / "work")
    J, gamma, _ = J_from_the_record(tmp_path / "work")
    planned = float(gamma[0])
    assert f"flying the planner's level γ = {planned:.2f}" in done.stdout
    # as the planner measures it: from the first tick with the planned team (one drone here) up
    record = MissionRecord(load(tmp_path / "work" / "demo.toml").ground.record_path)
    try:
        up = np.array([row["n"] for row in record.rows("tick")]) >= 1
    finally:
        record.close()
    held = float(np.quantile(J[np.argmax(up):], 0.05))
    assert abs(held - planned) <= 0.10 * abs(planned), (held, planned)
    assert figures["share_J_ge_gamma"] >= 0.95, figures
    assert figures["share_in_force"] > 0.2 and figures["share_J_ge_gamma_in_force"] >= 0.999, figures


def sitl_demo(tmp_path: Path, autopilot: str, duration: float, battery_speed: float) -> dict:
    """``demo --autopilot AUTOPILOT`` in a network namespace of its own (SITL binds every interface)."""
    out = tmp_path / "figures.json"
    inner = (
        f"ip link set lo up && {sys.executable} -m sitl demo --autopilot {autopilot} --drones 3 "
        f"--duration {duration:g} --battery-speed {battery_speed:g} --workdir {tmp_path / 'work'} --json {out}"
    )
    done = subprocess.run(["unshare", "-rn", "sh", "-c", inner], capture_output=True, text=True, timeout=400, check=False)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return json.loads(out.read_text())


def arducopter() -> str | None:
    return os.environ.get("ARDUPILOT_SITL") or shutil.which("arducopter")


@pytest.mark.ardupilot
@pytest.mark.skipif(arducopter() is None, reason="ArduPilot SITL not found: set ARDUPILOT_SITL or put arducopter on PATH")
@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare to keep SITL in its own network namespace")
def test_the_same_demo_against_ardupilot_sitl(tmp_path: Path) -> None:
    # the pad charger drains SITL's pack in flight at --battery-speed's rate (SITL's physics
    # alone draw ~0.2 %/s) and charges it on the pad: SITL accepts a take-off only ~40 s after
    # boot, then a flight of ~25 s, the landing and the charge take each drone round by ~100 s
    check_mission(sitl_demo(tmp_path, "ardupilot", 180, BATTERY_SPEED), tmp_path / "work")


def px4_sitl() -> str | None:
    return os.environ.get("PX4_SITL") or shutil.which("px4")


@pytest.mark.px4
@pytest.mark.skipif(px4_sitl() is None, reason="PX4 SITL not found: set PX4_SITL to build/px4_sitl_default/bin/px4 or put px4 on PATH")
@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare to keep SITL in its own network namespace")
def test_the_same_demo_against_px4_sitl(tmp_path: Path) -> None:
    # SIH drains in SIM_BAT_DRAIN and refills at disarm; at the paper's drain a flight lasts
    # ~100 s, so 240 s show one landing and the take-off after it
    check_mission(sitl_demo(tmp_path, "px4", 240, 1.0), tmp_path / "work")
