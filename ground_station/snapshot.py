"""φ snapshots on disk, written atomically so a crash leaves the previous one whole.

A snapshot is φ (float32: 6e-8 relative, half the bytes of float64) with the time it
holds, the epoch and the field hash, in one ``.npz``. It is written to a temporary file,
fsynced, and renamed over the old one: a reader sees the old snapshot or the new one,
never half of one.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class SnapshotError(RuntimeError):
    """A snapshot file that cannot be used (another field, unreadable)."""


@dataclass(frozen=True, slots=True)
class PhiSnapshot:
    t: float  # the (wall-clock) time φ holds
    epoch: int
    field_hash: str
    phi: np.ndarray  # (ny, nx)


def write(path: str | Path, snap: PhiSnapshot) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps({"t": snap.t, "epoch": snap.epoch, "field": snap.field_hash})
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as out:
        np.savez(out, phi=snap.phi.astype(np.float32), meta=np.frombuffer(meta.encode(), dtype=np.uint8))
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, path)
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)  # the rename itself must reach the disk
    finally:
        os.close(directory)


def read(path: str | Path, field_hash: str, shape: tuple[int, int]) -> PhiSnapshot | None:
    """The snapshot at ``path``; None when there is none; ``SnapshotError`` when it is unusable."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        with np.load(path) as npz:
            meta = json.loads(npz["meta"].tobytes().decode())
            phi = npz["phi"].astype(np.float64)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise SnapshotError(f"{path}: unreadable snapshot ({exc})") from None
    if meta["field"] != field_hash or phi.shape != shape:
        raise SnapshotError(f"{path} is a snapshot of another field ({meta['field']}, {phi.shape})")
    return PhiSnapshot(t=float(meta["t"]), epoch=int(meta["epoch"]), field_hash=meta["field"], phi=np.clip(phi, 0.0, 1.0))
