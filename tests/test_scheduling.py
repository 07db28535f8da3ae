"""``tests/conftest.py``'s sharing of the two workers: a solo file runs alone, with no other
file's module fixtures up (a mission that flies between its file's tests)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

CONFTEST = Path(__file__).with_name("conftest.py")

# each writes "<what> <start|end> <time>" lines to the log the test names
MISSION_FILE = '''
import time, pytest
LOG = {log!r}

def note(what):
    with open(LOG, "a") as f:
        f.write(f"{{what}} {{time.time()}}\\n")

@pytest.fixture(scope="module")
def mission():
    note(f"{{__name__}}-mission start")
    yield
    note(f"{{__name__}}-mission end")

@pytest.mark.parametrize("k", range({tests}))
def test_with_the_mission(mission, k):
    note(f"{{__name__}}-{{k}} start")
    time.sleep(0.4)
    note(f"{{__name__}}-{{k}} end")
'''
SOLO_FILE = '''
import time, pytest
LOG = {log!r}
pytestmark = pytest.mark.solo

def test_alone():
    with open(LOG, "a") as f:
        f.write(f"solo start {{time.time()}}\\n")
    time.sleep(0.5)
    with open(LOG, "a") as f:
        f.write(f"solo end {{time.time()}}\\n")
'''


def _intervals(log: Path) -> list[tuple[str, float, float]]:
    """(what, start, end) of each start line and the end line that follows it."""
    started: dict[str, float] = {}
    out = []
    for line in log.read_text().splitlines():
        *what, edge, t = line.split()
        name = " ".join(what)
        if edge == "start":
            started[name] = float(t)
        else:
            out.append((name, started.pop(name), float(t)))
    return out


def _run(tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-n", "2", "--dist", "loadgroup", "-q", "-p", "no:cacheprovider", "-p", "no:randomly"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False,
    )


@pytest.mark.slow
def test_a_solo_file_runs_while_no_other_file_has_its_module_fixtures_up(tmp_path: Path) -> None:
    log = tmp_path / "log.txt"
    (tmp_path / "conftest.py").write_text(CONFTEST.read_text())
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    # one worker takes the heavy group: a short mission file, then the solo file; the other a
    # long mission file, in the middle of which the solo file queues
    heavy_mission, solo_file = tmp_path / "tests/faults/test_drone_faults.py", tmp_path / "tests/integrity/test_flood.py"
    for path in (heavy_mission, solo_file):
        path.parent.mkdir(parents=True)
    heavy_mission.write_text(MISSION_FILE.format(log=str(log), tests=2))
    solo_file.write_text(SOLO_FILE.format(log=str(log)))
    (tmp_path / "tests/test_long_mission.py").write_text(MISSION_FILE.format(log=str(log), tests=6))
    done = _run(tmp_path)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    spans = _intervals(log)
    (solo,) = [(start, end) for what, start, end in spans if what == "solo"]
    others = [span for span in spans if span[0] != "solo"]
    assert sum(what.endswith("-mission") for what, _, _ in others) == 2 and len(others) == 2 + 2 + 6
    for what, start, end in others:  # neither a test nor a file's mission beside the solo test
        assert end <= solo[0] or start >= solo[1], f"{what} was up {start:.2f}–{end:.2f}, the solo test ran {solo[0]:.2f}–{solo[1]:.2f}"


def test_a_file_that_mixes_solo_and_other_tests_is_refused(tmp_path: Path) -> None:
    (tmp_path / "conftest.py").write_text(CONFTEST.read_text())
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    (tmp_path / "test_mixed.py").write_text(
        "import pytest\n\n@pytest.mark.solo\ndef test_one():\n    pass\n\ndef test_two():\n    pass\n"
    )
    done = _run(tmp_path)
    assert done.returncode != 0 and "mark a whole file solo" in done.stdout + done.stderr, done.stdout + done.stderr
