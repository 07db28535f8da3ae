"""The mission record: an append-only SQLite database in WAL mode that survives kill -9.

Every accepted drone state, detection, custody message and operator command, every
integration tick (the positions that covered ground from then on, J, γ, n, ∫_Q φ, J_ub)
and every event goes in. Zenoh callbacks only queue rows; the service's loop writes them
in one transaction per tick, so a crash loses at most the rows of one tick. In WAL mode a
committed transaction is in the log before ``commit`` returns, which a killed process
cannot take back. Triggers refuse UPDATE and DELETE: the record is evidence.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from gammawatch.protocol import Command, Custody, Detection, DroneState

_TABLES: dict[str, tuple[str, ...]] = {
    "drone_state": ("t", "recv", "drone", "seq", "x", "y", "E", "fsm", "payload"),
    "detection": ("t", "recv", "drone", "object", "x", "y", "confidence", "payload"),
    "custody": ("t", "recv", "object", "sender", "holder", "action", "payload"),
    "command": ("t", "recv", "verb", "operator", "payload"),
    # positions: float64 (n, 2) bytes of the drones that cover ground from t on; ids: "a,b,c"
    "tick": ("t", "epoch", "n", "J", "gamma", "J_ub", "phi_total", "ids", "positions"),
    "event": ("t", "epoch", "kind", "text"),
}


class MissionRecord:
    """Append-only; ``append``/``state``/... may be called from any thread, ``flush`` from one."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        # NORMAL: a commit is durable against a crash of this process (not of the OS), at a
        # fraction of FULL's fsyncs.
        self._db.execute("PRAGMA synchronous=NORMAL")
        for table, columns in _TABLES.items():
            self._db.execute(f"CREATE TABLE IF NOT EXISTS {table} ({', '.join(columns)})")
            for op in ("UPDATE", "DELETE"):
                self._db.execute(
                    f"CREATE TRIGGER IF NOT EXISTS {table}_no_{op.lower()} BEFORE {op} ON {table} "
                    f"BEGIN SELECT RAISE(ABORT, 'the mission record is append-only'); END"
                )
        self._lock = threading.Lock()
        self._pending: dict[str, list[tuple]] = {table: [] for table in _TABLES}

    def append(self, table: str, *row: object) -> None:
        with self._lock:
            self._pending[table].append(row)

    def state(self, m: DroneState, payload: bytes, recv: float) -> None:
        self.append("drone_state", m.t, recv, m.id, m.seq, m.pos[0], m.pos[1], m.E, m.fsm.value, payload)

    def detection(self, m: Detection, payload: bytes, recv: float) -> None:
        self.append("detection", m.t, recv, m.drone, m.object, m.pos[0], m.pos[1], m.confidence, payload)

    def custody(self, m: Custody, payload: bytes, recv: float) -> None:
        self.append("custody", m.t, recv, m.object, m.sender, m.holder, m.action.value, payload)

    def command(self, m: Command, payload: bytes, recv: float) -> None:
        self.append("command", m.t, recv, m.verb.value, m.operator, payload)

    def tick(
        self, t: float, epoch: int, ids: Sequence[str], positions: np.ndarray,
        J: float, gamma: float, J_ub: float | None, phi_total: float,
    ) -> None:
        blob = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 2).tobytes()
        self.append("tick", t, epoch, len(ids), J, gamma, J_ub, phi_total, ",".join(ids), blob)

    def event(self, t: float, epoch: int, kind: str, text: str) -> None:
        self.append("event", t, epoch, kind, text)

    def flush(self) -> None:
        """Write every queued row in one transaction."""
        with self._lock:
            pending, self._pending = self._pending, {table: [] for table in _TABLES}
        if not any(pending.values()):
            return
        with self._db:
            self._db.execute("BEGIN")
            for table, rows in pending.items():
                if rows:
                    marks = ", ".join("?" * len(_TABLES[table]))
                    self._db.executemany(f"INSERT INTO {table} VALUES ({marks})", rows)

    def close(self) -> None:
        self.flush()
        self._db.close()

    # --- reading (replay, tests, the dashboard)

    def rows(self, table: str, where: str = "", params: Sequence[object] = ()) -> list[sqlite3.Row]:
        cursor = self._db.execute(f"SELECT * FROM {table} {where} ORDER BY rowid", params)
        cursor.row_factory = sqlite3.Row
        return cursor.fetchall()

    def last_epoch(self) -> int:
        """The highest epoch the record has seen (0 for a new record)."""
        (epoch,) = self._db.execute("SELECT max(epoch) FROM event").fetchone()
        return int(epoch or 0)
