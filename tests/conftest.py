"""How ``make test`` shares the tests between its two workers (``pytest -n 2 --dist loadgroup``).

Each file goes whole to one worker, as ``--dist loadfile`` would: a file's missions share its
fixtures. The missions that load the machine most (``HEAVY``) go to one worker, one after the
other: the flood keeps two cores busy by itself, and beside the six-drone fault mission it
stalled every process for over a second (MAVLink telemetry late, companions in ``link_lost``,
a pair 5 mm inside d_avd), which is what the machine did, not what the mission does.
"""

from __future__ import annotations

import pytest

HEAVY = frozenset({
    "tests/faults/test_drone_faults.py",
    "tests/faults/test_station_faults.py",
    "tests/integrity/test_flood.py",
    "tests/demo/test_soak.py",
})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        path = item.path.relative_to(config.rootpath).as_posix()
        item.add_marker(pytest.mark.xdist_group("heavy-missions" if path in HEAVY else path))
