import sqlite3

import numpy as np
import pytest

from gammawatch.field import Field
from gammawatch.ground_station import snapshot
from gammawatch.ground_station.record import MissionRecord


def test_snapshot_round_trip_and_replacement(tmp_path):
    path = tmp_path / "phi.snapshot"
    field = Field(0.0, 1.0, 0.0, 2.0, 0.1)
    phi = np.random.default_rng(0).uniform(0, 1, field.shape)
    assert snapshot.read(path, field.fingerprint(), field.shape) is None
    snapshot.write(path, snapshot.PhiSnapshot(t=10.0, epoch=1, field_hash=field.fingerprint(), phi=phi))
    snapshot.write(path, snapshot.PhiSnapshot(t=11.0, epoch=2, field_hash=field.fingerprint(), phi=phi / 2))
    back = snapshot.read(path, field.fingerprint(), field.shape)
    assert (back.t, back.epoch) == (11.0, 2)
    assert back.phi == pytest.approx(phi / 2, rel=1e-7)
    assert [p.name for p in tmp_path.iterdir()] == ["phi.snapshot"]  # no temporary left


def test_a_snapshot_of_another_field_is_refused(tmp_path):
    path = tmp_path / "phi.snapshot"
    field = Field(0.0, 1.0, 0.0, 1.0, 0.1)
    snapshot.write(path, snapshot.PhiSnapshot(t=1.0, epoch=1, field_hash="other", phi=np.zeros(field.shape)))
    with pytest.raises(snapshot.SnapshotError):
        snapshot.read(path, field.fingerprint(), field.shape)
    path.write_bytes(b"truncated")
    with pytest.raises(snapshot.SnapshotError):
        snapshot.read(path, field.fingerprint(), field.shape)


def test_the_record_is_append_only_and_durable(tmp_path):
    record = MissionRecord(tmp_path / "m.sqlite")
    record.event(1.0, 1, "started", "{}")
    record.tick(1.0, 1, ["d1"], np.array([[0.5, 0.25]]), -1.0, -4.0, -2.0, 3.0)
    record.flush()
    assert record.last_epoch() == 1
    other = sqlite3.connect(tmp_path / "m.sqlite")  # another reader sees what was flushed
    assert other.execute("SELECT count(*) FROM tick").fetchone() == (1,)
    with pytest.raises(sqlite3.DatabaseError, match="append-only"):
        other.execute("UPDATE tick SET J = 0")
    with pytest.raises(sqlite3.DatabaseError, match="append-only"):
        other.execute("DELETE FROM event")
    assert other.execute("PRAGMA journal_mode").fetchone() == ("wal",)
    row = record.rows("tick")[0]
    assert np.frombuffer(row["positions"]).tolist() == [0.5, 0.25] and row["ids"] == "d1"
    record.close()


def test_a_failed_transaction_loses_only_its_bad_rows(tmp_path):
    record = MissionRecord(tmp_path / "m.sqlite")
    record.event(1.0, 1, "started", "{}")
    record.append("drone_state", 1.0, 1.0, "d2", 2**64 - 1, 0.0, 0.0, 3000.0, "airborne", b"")  # > INTEGER
    record.event(1.1, 1, "odd", object())  # of no SQL type: sqlite3.ProgrammingError
    record.tick(1.1, 1, ["d1"], np.array([[0.5, 0.25]]), -1.0, -4.0, -2.0, 3.0)
    lost = record.flush()
    assert [(row.table, row.error.split(":")[0]) for row in lost] == [
        ("drone_state", "OverflowError"), ("event", "ProgrammingError"),
    ]
    assert [r["kind"] for r in record.rows("event")] == ["started"] and len(record.rows("tick")) == 1
    # a full disk (SQLITE_FULL): the rows that do not fit are lost, and the record goes on once there is room
    (pages,) = record._db.execute("PRAGMA page_count").fetchone()
    record._db.execute(f"PRAGMA max_page_count = {pages}")
    for k in range(200):
        record.event(2.0, 1, "filler", "x" * 1000 + str(k))
    lost = record.flush()
    written = len(record.rows("event", "WHERE kind = 'filler'"))  # those that fit the last page
    assert len(lost) > 150 and len(lost) + written == 200 and all("full" in row.error for row in lost)
    record._db.execute("PRAGMA max_page_count = 1000000")
    record.event(3.0, 1, "after", "")
    assert record.flush() == [] and record.rows("event")[-1]["kind"] == "after"
    record.close()
