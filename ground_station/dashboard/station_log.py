"""What the station says only in its mission record, read from it when the dashboard runs beside it.

The station answers some commands in no message: a refused γ (above J_ub without force, or out
of range) is an event row of its record, and so are the warnings it gives about drones (their
clocks, their positions, their search parameters). The dashboard reads the record's
``event`` table read-only (SQLite allows readers beside the writer in WAL mode) from the row
it found at start; without the record (another host), it says so once and shows the rest.
"""

from __future__ import annotations

import logging
import sqlite3
from pathlib import Path

from .view import MissionView

_log = logging.getLogger("ground_station.dashboard")
# the station's event kinds an operator must see; the others (γ set, paused, started, counts,
# the rota's calls) the dashboard already tells from the globals, or are the record's bookkeeping
SHOWN = ("refused", "clock_skew", "outside", "mismatch", "snapshot_unusable", "record_error")


class StationLog:
    def __init__(self, record: str, view: MissionView) -> None:
        self.path, self.view = Path(record), view
        self._last: int | None = None  # the last row read; None until the record is open
        self._told = False

    def poll(self) -> None:
        """Take the rows written since the last call (blocking: run it in a thread)."""
        if not self.path.exists():
            if not self._told:
                _log.info("no mission record at %s: the station's refusals show only as γ unchanged", self.path)
                self._told = True
            return
        try:
            db = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True, timeout=0.5)
        except sqlite3.Error as exc:
            _log.debug("the mission record cannot be read yet: %s", exc)
            return
        try:
            if self._last is None:  # what was written before the dashboard came is history
                (self._last,) = db.execute("SELECT coalesce(max(rowid), 0) FROM event").fetchone()
            marks = ",".join("?" * len(SHOWN))
            rows = db.execute(
                f"SELECT rowid, t, kind, text FROM event WHERE rowid > ? AND kind IN ({marks}) ORDER BY rowid",
                (self._last, *SHOWN),
            ).fetchall()
        except sqlite3.Error as exc:  # the station creating its tables, or a lock held too long
            _log.debug("the mission record cannot be read yet: %s", exc)
            return
        finally:
            db.close()
        for rowid, t, kind, text in rows:
            self.view.event("refused" if kind == "refused" else "station", f"station: {text}", float(t))
            self._last = rowid
