import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from processes import GroundProcess, port_of  # noqa: E402


@pytest.fixture
def ground():
    started: list[GroundProcess] = []

    def start(config: Path) -> GroundProcess:
        started.append(GroundProcess(config, port_of(config)))
        return started[-1]

    yield start
    for g in started:
        if g.proc.poll() is None:
            g.kill()

