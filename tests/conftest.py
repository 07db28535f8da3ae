"""How ``make test`` shares the tests between its two workers (``pytest -n 2 --dist loadgroup``).

Each file goes whole to one worker, as ``--dist loadfile`` would: a file's missions share its
fixtures. The missions that load the machine most (``HEAVY``) go to one worker, one after the
other. A test marked ``solo`` runs while the other worker waits between tests: the flood keeps
two cores busy by itself, and beside other missions it stalled every process for over a second
(MAVLink telemetry late, companions in ``link_lost`` or holding for want of tiles, Zenoh's
queues growing), which is what the machine did, not what the mission does.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

HEAVY = frozenset({
    "tests/faults/test_drone_faults.py",
    "tests/faults/test_station_faults.py",
    "tests/integrity/test_flood.py",
    "tests/demo/test_soak.py",
})


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "solo: runs while no other test runs (the other worker waits)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        path = item.path.relative_to(config.rootpath).as_posix()
        item.add_marker(pytest.mark.xdist_group("heavy-missions" if path in HEAVY else path))


@contextmanager
def _flock(path: Path, mode: int) -> Iterator[None]:
    with path.open("a") as f:
        fcntl.flock(f, mode)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@pytest.hookimpl(wrapper=True, tryfirst=True)  # outermost: the wait is not the test's own time (pytest-timeout)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")  # the same in every worker of one run
    if run is None:
        return (yield)
    base = Path(tempfile.gettempdir()) / f"gammawatch-tests-{run}"
    # a readers-writer lock with a turnstile: a solo test queues at the turnstile, so the other
    # worker's next test waits behind it instead of taking the shared lock again first
    turnstile, room = base.with_suffix(".turnstile"), base.with_suffix(".room")
    if item.get_closest_marker("solo"):
        with _flock(turnstile, fcntl.LOCK_EX), _flock(room, fcntl.LOCK_EX):
            return (yield)
    with _flock(turnstile, fcntl.LOCK_EX):
        pass
    with _flock(room, fcntl.LOCK_SH):
        return (yield)
