"""The two faulted missions the fault tests read (``helpers.fault_runs``): each flown once per session."""

from __future__ import annotations

import pytest

from helpers.fault_runs import Run, fly_drone_faults, fly_station_faults


@pytest.fixture(scope="session")
def drone_faults(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return fly_drone_faults(tmp_path_factory.mktemp("drone-faults"))


@pytest.fixture(scope="session")
def station_faults(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return fly_station_faults(tmp_path_factory.mktemp("station-faults"))
