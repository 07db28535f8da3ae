"""How ``make test`` shares the tests between its two workers (``pytest -n 2 --dist loadgroup``).

Each file goes whole to one worker, as ``--dist loadfile`` would: a file's missions share its
fixtures. The missions that load the machine most (``HEAVY``) go to one worker, one after the
other. A file marked ``solo`` runs while the other worker waits between files: the flood keeps
two cores busy by itself, and beside other missions it stalled every process for over a second
(MAVLink telemetry late, companions in ``link_lost`` or holding for want of tiles, Zenoh's
queues growing), which is what the machine did, not what the mission does. Between files,
not between tests: a file's module fixtures (``tests/integrity``'s attacked mission, the
dashboard's demo) fly on between its tests, and one did through a whole flood.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import pytest

HEAVY = frozenset({
    # two missions of five processes each at once starve both: the CI run in which a soak's drone
    # landed 1 s late (E 100 below E_min) also had an overshooting demo's QP fail once
    "tests/demo/test_demo.py",
    "tests/faults/test_drone_faults.py",
    "tests/faults/test_station_faults.py",
    "tests/integrity/test_flood.py",
    "tests/demo/test_soak.py",
})


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "solo: runs while no other test runs (the other worker waits)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    solo: dict[Path, set[bool]] = {}
    for item in items:
        path = item.path.relative_to(config.rootpath).as_posix()
        item.add_marker(pytest.mark.xdist_group("heavy-missions" if path in HEAVY else path))
        solo.setdefault(item.path, set()).add(item.get_closest_marker("solo") is not None)
    mixed = sorted(str(path) for path, kinds in solo.items() if len(kinds) > 1)
    if mixed:  # a solo test waits for the other worker's file to end: it must not wait for its own
        raise pytest.UsageError(f"mark a whole file solo (pytestmark), not some of its tests: {', '.join(mixed)}")


@contextmanager
def _flock(path: Path, mode: int) -> Iterator[None]:
    with path.open("a") as f:
        fcntl.flock(f, mode)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


class _FileHold:
    """This worker's shared lock on ``.files`` from the first test of a file to the end of its
    last: while it is held, the file's module fixtures may be up."""

    def __init__(self) -> None:
        self.path: Path | None = None  # the test file it is held for
        self._file: IO[str] | None = None

    def enter(self, files: Path, test_file: Path) -> None:
        self._file = files.open("a")
        fcntl.flock(self._file, fcntl.LOCK_SH)
        self.path = test_file

    def leave(self) -> None:
        if self._file is not None:
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
        self._file, self.path = None, None


_HOLD = _FileHold()


@pytest.hookimpl(wrapper=True, tryfirst=True)  # outermost: the wait is not the test's own time (pytest-timeout)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")  # the same in every worker of one run
    if run is None:
        return (yield)
    base = Path(tempfile.gettempdir()) / f"gammawatch-tests-{run}"
    # readers-writer locks with a turnstile. A solo file queues at the turnstile, then waits for
    # ``.files`` (the other worker between files) and ``.room`` (between tests). The other
    # worker's next file waits behind it at the turnstile; the rest of its current file goes on
    # past it, since the solo test could not start before that file ends anyway.
    turnstile, files, room = (base.with_suffix(s) for s in (".turnstile", ".files", ".room"))
    try:
        if item.get_closest_marker("solo"):
            with _flock(turnstile, fcntl.LOCK_EX), _flock(files, fcntl.LOCK_EX), _flock(room, fcntl.LOCK_EX):
                return (yield)
        if _HOLD.path != item.path:  # the first test of a file
            _HOLD.leave()
            with _flock(turnstile, fcntl.LOCK_EX):
                pass
            _HOLD.enter(files, item.path)
        with _flock(room, fcntl.LOCK_SH):
            return (yield)
    finally:
        if nextitem is None or nextitem.path != item.path:  # its module fixtures are down
            _HOLD.leave()
