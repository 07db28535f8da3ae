"""What ``swarm --autopilot px4`` hands each PX4 instance, without PX4: its environment."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from gammawatch.sitl.px4_swarm import PX4Swarm
from gammawatch.sitl.vehicles import px4
from gammawatch.sitl.vehicles.layout import Layout, Pad


def swarm(tmp_path: Path) -> PX4Swarm:
    return PX4Swarm(Layout(pads=(Pad(-1.0, -1.0), Pad(1.0, -1.0))), Path("/nonexistent/px4"), tmp_path, 1.0, 5000.0)


def test_each_instance_gets_the_sih_quad_its_pad_and_the_missions_parameters(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for key in [k for k in os.environ if k.startswith(px4.PARAM_PREFIX)]:
        monkeypatch.delenv(key)
    s = swarm(tmp_path)
    env0, env1 = s.env(0), s.env(1)
    assert env0["PX4_SYS_AUTOSTART"] == "10040" and env0["PX4_SIM_MODEL"] == "sihsim_quadx"
    assert (env0["PX4_HOME_LAT"], env0["PX4_HOME_LON"]) != (env1["PX4_HOME_LAT"], env1["PX4_HOME_LON"])  # each on its pad
    # SIH steps at the lower of the two IMU rates: both at 1000 Hz, where its fixed per-sample noise
    # integrates to half the velocity error it does at PX4's 200 Hz
    assert env0["PX4_PARAM_IMU_INTEG_RATE"] == "1000" and env0["PX4_PARAM_IMU_GYRO_RATEMAX"] == "1000"
    assert env0["PX4_PARAM_SIM_BAT_DRAIN"] == "5000"  # 1 mAh/s of 5000 mAh: full to empty in 5000 s
    assert env0["PX4_PARAM_SDLOG_MODE"] == "-1"


def test_the_users_own_px4_params_win_and_are_not_passed_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PX4_PARAM_SDLOG_MODE", "2")  # a flight log, for SIH's ground truth
    monkeypatch.setenv("PX4_PARAM_IMU_INTEG_RATE", "400")
    s = swarm(tmp_path)
    assert s.overrides == {"SDLOG_MODE": "2", "IMU_INTEG_RATE": "400"}
    env = s.env(0)
    # PX4 reads them from the inherited environment (Instances adds the launcher's over it)
    assert "PX4_PARAM_SDLOG_MODE" not in env and "PX4_PARAM_IMU_INTEG_RATE" not in env
    assert env["PX4_PARAM_IMU_GYRO_RATEMAX"] == "1000"  # the others stay the mission's
