"""Each autopilot's last line (its own geofence, failsafes, setpoint timeout) from one LastLine."""

from __future__ import annotations

import pytest

from gammawatch.companion.autopilots import ARDUPILOT, PX4, LastLine

LINE = LastLine(
    radius_m=3.6, ceiling_m=1.7, setpoint_timeout_s=1.0, battery_low=0.28, battery_critical=0.14, capacity_mah=5000.0, altitude_m=1.2,
)


def test_px4_gets_the_circle_the_ceiling_and_battery_shares_within_its_parameters_ranges() -> None:
    p = PX4.last_line(LINE)
    assert p["GF_MAX_HOR_DIST"] == 3.6 and p["GF_MAX_VER_DIST"] == 1.7 and p["GF_ACTION"] == 3  # return
    assert p["COM_OF_LOSS_T"] == 1.0 and p["COM_OBL_RC_ACT"] == 5  # offboard lost: hold
    assert p["MPC_XY_VEL_ALL"] < 0  # else PX4 overwrites MPC_XY_VEL_MAX (u_max) with it
    # Return flies at the mission's altitude, under the ceiling, not at twice its distance from home
    assert p["RTL_RETURN_ALT"] == p["RTL_DESCEND_ALT"] == 1.2 < p["GF_MAX_VER_DIST"]
    # v1.16's ranges (parameters.json): BAT_LOW_THR 0.12..0.5, BAT_CRIT_THR 0.05..0.5, critical below low
    assert 0.12 <= p["BAT_LOW_THR"] <= 0.5 and 0.05 <= p["BAT_CRIT_THR"] < p["BAT_LOW_THR"]


@pytest.mark.parametrize(("radius", "ceiling"), [(3.6, 1.7), (120.0, 40.0)])
def test_ardupilot_gets_its_smallest_fence_around_a_small_field_and_the_field_beyond(radius: float, ceiling: float) -> None:
    p = ARDUPILOT.last_line(LastLine(radius, ceiling, 1.0, 0.28, 0.14, 5000.0))
    assert p["FENCE_RADIUS"] == max(30.0, radius) and p["FENCE_ALT_MAX"] == max(10.0, ceiling)  # its ranges' floors
    assert p["BATT_LOW_MAH"] == pytest.approx(1400.0) and p["BATT_CRT_MAH"] == pytest.approx(700.0)


def test_without_a_capacity_ardupilots_battery_thresholds_are_left_alone() -> None:
    p = ARDUPILOT.last_line(LastLine(3.6, 1.7, 1.0, 0.28, 0.14))
    assert "BATT_LOW_MAH" not in p and p["BATT_FS_LOW_ACT"] == 1  # the action only: land where it is
