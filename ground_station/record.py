"""The mission record: an append-only SQLite database in WAL mode that survives kill -9.

Every accepted drone state, detection, custody message, operator command and its acks, every
integration tick (the positions that covered ground from then on, J, γ, n, ∫_Q φ, J_ub),
every breach of the field (its start and its end) and every event goes in. Zenoh callbacks
only queue rows; the service's loop writes them in one transaction per tick, so a crash
loses at most the rows of one tick. In WAL mode a committed transaction is in the log
before ``commit`` returns, which a killed process cannot take back. Triggers refuse UPDATE
and DELETE: the record is evidence.

A write never raises: a transaction that fails (a value SQLite cannot store, a full disk)
is written again row by row, and ``flush`` returns the rows lost, for the service to report.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gammawatch.protocol import Ack, Command, Custody, Detection, DroneState

from .breaches import Breach

_TABLES: dict[str, tuple[str, ...]] = {
    "drone_state": ("t", "recv", "drone", "seq", "x", "y", "E", "fsm", "payload"),
    "detection": ("t", "recv", "drone", "object", "x", "y", "confidence", "payload"),
    "custody": ("t", "recv", "object", "sender", "holder", "action", "payload"),
    "command": ("t", "recv", "verb", "operator", "payload"),
    # a companion's answer to a command: command_t is the command's t, ok 0/1
    "ack": ("t", "recv", "drone", "verb", "command_t", "operator", "ok", "detail", "payload"),
    # positions: float64 (n, 2) bytes of the drones that cover ground from t on; ids: "a,b,c"
    # searching: "a,b"; in_force, over: 0/1 (ground_station.certificate_watch)
    "tick": ("t", "epoch", "n", "J", "gamma", "J_ub", "phi_total", "ids", "positions", "searching", "in_force", "over"),
    "event": ("t", "epoch", "kind", "text"),
    # a drone outside Q (ground_station.breaches): kind "out" when a breach starts (t, x, y and
    # outside_m of its first state outside), "in" when it ends (t, x, y of the first state of the
    # return that held, outside_m the breach's largest, seconds its duration); count: the drone's
    # breaches so far, this one included
    "breach": ("t", "epoch", "drone", "kind", "x", "y", "outside_m", "seconds", "count"),
}


@dataclass(frozen=True, slots=True)
class LostRow:
    """A row the record could not write."""

    table: str
    error: str  # "OverflowError: Python int too large to convert to SQLite INTEGER"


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
            # a record from before a column was added is carried on: the column is added, empty
            have = {row[1] for row in self._db.execute(f"PRAGMA table_info({table})")}
            for column in columns:
                if column not in have:
                    self._db.execute(f"ALTER TABLE {table} ADD COLUMN {column}")
            for op in ("UPDATE", "DELETE"):
                self._db.execute(
                    f"CREATE TRIGGER IF NOT EXISTS {table}_no_{op.lower()} BEFORE {op} ON {table} "
                    f"BEGIN SELECT RAISE(ABORT, 'the mission record is append-only'); END"
                )
        self._insert = {
            table: f"INSERT INTO {table} VALUES ({', '.join('?' * len(columns))})" for table, columns in _TABLES.items()
        }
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

    def ack(self, m: Ack, payload: bytes, recv: float) -> None:
        self.append("ack", m.t, recv, m.drone, m.verb.value, m.command_t, m.operator, int(m.ok), m.detail, payload)

    def tick(
        self, t: float, epoch: int, ids: Sequence[str], positions: np.ndarray,
        J: float, gamma: float, J_ub: float | None, phi_total: float,
        searching: Sequence[str] = (), in_force: bool = False, over: bool = False,
    ) -> None:
        blob = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 2).tobytes()
        self.append(
            "tick", t, epoch, len(ids), J, gamma, J_ub, phi_total, ",".join(ids), blob,
            ",".join(searching), int(in_force), int(over),
        )

    def event(self, t: float, epoch: int, kind: str, text: str) -> None:
        self.append("event", t, epoch, kind, text)

    def breach(self, b: Breach, epoch: int) -> None:
        """A breach that starts (``b.back`` None: an "out" row) or ends (an "in" row)."""
        if b.back is None:
            self.append("breach", b.t, epoch, b.drone, "out", b.pos[0], b.pos[1], b.outside_m, None, b.count)
        else:
            x, y = b.back_pos or b.pos
            self.append("breach", b.back, epoch, b.drone, "in", x, y, b.largest_m, b.duration, b.count)

    def flush(self) -> list[LostRow]:
        """Write every queued row in one transaction; returns the rows that could not be written.

        One bad row fails its whole transaction (rolled back): the rows are then written one
        by one, each in a transaction of its own, so that only those that fail again are lost.
        """
        with self._lock:
            pending, self._pending = self._pending, {table: [] for table in _TABLES}
        if not any(pending.values()):
            return []
        try:
            with self._db:
                self._db.execute("BEGIN")
                for table, rows in pending.items():
                    if rows:
                        self._db.executemany(self._insert[table], rows)
            return []
        except Exception:  # whatever failed (a value, the disk), each row gets its own chance
            return [lost for table, rows in pending.items() for row in rows if (lost := self._write_one(table, row))]

    def _write_one(self, table: str, row: tuple) -> LostRow | None:
        try:
            self._db.execute(self._insert[table], row)  # autocommit: its own transaction
        except Exception as exc:
            return LostRow(table, f"{type(exc).__name__}: {exc}")
        return None

    def close(self) -> list[LostRow]:
        """Flush and close; returns the rows lost in that last flush."""
        lost = self.flush()
        self._db.close()
        return lost

    # --- reading (replay, tests, the dashboard)

    def rows(self, table: str, where: str = "", params: Sequence[object] = ()) -> list[sqlite3.Row]:
        cursor = self._db.execute(f"SELECT * FROM {table} {where} ORDER BY rowid", params)
        cursor.row_factory = sqlite3.Row
        return cursor.fetchall()

    def last_J_ub(self) -> float | None:
        """J_ub of the last tick recorded with a searching team (None if none was)."""
        row = self._db.execute("SELECT J_ub FROM tick WHERE J_ub IS NOT NULL ORDER BY rowid DESC LIMIT 1").fetchone()
        return None if row is None else float(row[0])

    def last_epoch(self) -> int:
        """The highest epoch the record has seen (0 for a new record)."""
        (epoch,) = self._db.execute("SELECT max(epoch) FROM event").fetchone()
        return int(epoch or 0)
