"""The in-process mission (``gammawatch.sitl.inprocess``) as a fixture of the companion's flight tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from gammawatch.sitl.inprocess import flying_world


@pytest.fixture
def world_factory(tmp_path: Path):
    return lambda **kw: flying_world(tmp_path, **kw)
