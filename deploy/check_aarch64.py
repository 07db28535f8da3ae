"""Does every runtime dependency have a wheel the Raspberry Pi (aarch64, CPython 3.11) can install?

Run by hand (it needs the package index): ``python deploy/check_aarch64.py [--dest DIR]``.
For each requirement of ``[project] dependencies`` in pyproject.toml it asks pip for a binary
wheel only, for manylinux aarch64 and CPython 3.11, without dependencies, and prints the version
and wheel tag pip chose. A requirement with no such wheel would make pip on the Pi build from the
sdist (a compiler, minutes to hours) or fail: it is listed as ``NO WHEEL`` and the exit status is 1.
Only the top-level requirements are checked; their own dependencies are checked when pip
resolves the install on the Pi, or by running this with ``--deps``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Bookworm's glibc is 2.36: any manylinux up to 2_36 installs there; pip tries them in this order.
PLATFORMS = ("manylinux_2_28_aarch64", "manylinux2014_aarch64", "manylinux_2_17_aarch64", "linux_aarch64")


def requirements(pyproject: Path) -> list[str]:
    return tomllib.loads(pyproject.read_text())["project"]["dependencies"]


def wheel_of(req: str, dest: Path, deps: bool) -> tuple[str, str, str] | None:
    """(name, version, tag) of the wheel pip downloads for ``req``, or None without one."""
    before = set(dest.glob("*.whl"))
    cmd = [
        sys.executable, "-m", "pip", "download", "--quiet", "--only-binary=:all:",
        *(f"--platform={p}" for p in PLATFORMS),
        "--python-version=3.11", "--implementation=cp", "--abi=cp311", "--dest", str(dest), req,
    ]
    if not deps:
        cmd.insert(4, "--no-deps")
    if subprocess.run(cmd, check=False, capture_output=True, text=True).returncode != 0:
        return None
    new = sorted(set(dest.glob("*.whl")) - before) or sorted(dest.glob("*.whl"))
    # the wheel of req itself: its normalised name starts the file name
    key = req.split(";")[0].split("[")[0]
    for sep in "<>=!~ ":
        key = key.split(sep)[0]
    key = key.replace("-", "_").lower()
    for path in new:
        name, version, *_, pyver, abi, plat = path.stem.split("-")
        if name.lower() == key:
            return name, version, f"{pyver}-{abi}-{plat}"
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dest", type=Path, help="keep the wheels here (default: a temporary directory)")
    parser.add_argument("--deps", action="store_true", help="resolve and fetch the dependencies' dependencies too")
    args = parser.parse_args()
    missing = 0
    with tempfile.TemporaryDirectory() as tmp:
        dest = args.dest or Path(tmp)
        dest.mkdir(parents=True, exist_ok=True)
        print(f"{'requirement':<34} {'version':<12} wheel tag")
        for req in requirements(ROOT / "pyproject.toml"):
            found = wheel_of(req, dest, args.deps)
            if found is None:
                missing += 1
                print(f"{req:<34} {'-':<12} NO WHEEL")
            else:
                print(f"{req:<34} {found[1]:<12} {found[2]}")
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
