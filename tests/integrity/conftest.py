"""The shared attacked mission of ``test_attacks.py`` (``integrity_mission``)."""

from __future__ import annotations

import pytest

from helpers.integrity_mission import Missions


@pytest.fixture(scope="module")
def missions(tmp_path_factory: pytest.TempPathFactory):
    pool = Missions(tmp_path_factory.mktemp("integrity"))
    yield pool
    pool.close()
