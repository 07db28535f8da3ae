"""The shared attacked mission of ``test_attacks.py`` (``integrity_mission``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from integrity_mission import Missions  # noqa: E402


@pytest.fixture(scope="module")
def missions(tmp_path_factory: pytest.TempPathFactory):
    pool = Missions(tmp_path_factory.mktemp("integrity"))
    yield pool
    pool.close()
