"""The ground station's mission record as a test reads it: read-only, while the station writes."""

from __future__ import annotations

import sqlite3
from pathlib import Path


def record_rows(path: str | Path, sql: str, *args: object) -> list[tuple]:
    """Rows of ``sql`` on the record at ``path`` (SQLite in WAL mode: readable while it writes)."""
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    try:
        return db.execute(sql, args).fetchall()
    finally:
        db.close()
