from pathlib import Path

import pytest

from helpers.processes import GroundProcess, port_of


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

