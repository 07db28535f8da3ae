"""A mission record opened for the report: read-only, checked, with the deployment it flew.

The record is evidence: the report never writes to it (``MissionRecord`` itself would create
its tables and add missing columns on opening). Every figure it shows is the demo's own
(``sitl.mission_figures``), read from this record; the few it adds (charges per drone, the
commands and their acks, the events per kind) are counted here.
"""

from __future__ import annotations

import sqlite3
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from gammawatch.config import Deployment, load
from gammawatch.errors import ConfigError
from gammawatch.protocol import Command, DroneState, Fsm
from gammawatch.sitl.mission_figures import figures_from_record

from ..record import LostRow, MissionRecord

DEPLOYMENT_NAME = "demo.toml"  # what sitl.demo writes next to the record it makes
REQUIRED_TABLES = ("tick", "drone_state", "event", "command")  # ack: only in records since schema 4
COVERING = tuple(f.value for f in Fsm if f.covers)


class ReportError(Exception):
    """What the report cannot go on without (the command exits 2 with it)."""


class ReadOnlyRecord(MissionRecord):
    """``MissionRecord``'s readers (``rows``, and so ``replay``) on a connection that cannot write."""

    def __init__(self, path: Path) -> None:  # not MissionRecord's: that one creates tables
        self.path = path
        self._db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)

    def tables(self) -> set[str]:
        return {name for (name,) in self._db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}

    def scalar(self, sql: str) -> Any:
        """The first column of the first row (None without a row)."""
        row = self._db.execute(sql).fetchone()
        return None if row is None else row[0]

    def close(self) -> list[LostRow]:
        self._db.close()
        return []


@dataclass(frozen=True)
class Track:
    """One drone's states as the station received them: receipt time (s since the first tick) and the state's columns."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    E: np.ndarray
    covering: np.ndarray  # bool: airborne, returning or holding (covering ground)


@dataclass(frozen=True)
class CommandRow:
    t: float  # s since the first tick
    verb: str
    operator: str
    drone: str | None
    gamma: float | None
    acks: list[sqlite3.Row]  # the companions' answers to it


@dataclass(frozen=True)
class Mission:
    cfg: Deployment  # the deployment it flew, its record_path this record
    record: ReadOnlyRecord
    ticks: list[sqlite3.Row]
    t0: float  # the first tick's t: every time shown counts from it
    figures: dict[str, Any]  # sitl.mission_figures.figures_from_record
    tracks: dict[str, Track]
    charges: dict[str, int]  # landings on the pad to charge, per drone of the deployment
    commands: list[CommandRow]
    events: dict[str, int]  # per kind

    @property
    def duration(self) -> float:
        return float(self.ticks[-1]["t"] - self.t0)


def deployment(record: Path, config: Path | None) -> Deployment:
    """The deployment ``config``, or the one the demo wrote next to ``record``; its record is ``record``."""
    path = config if config is not None else record.parent / DEPLOYMENT_NAME
    if config is None and not path.is_file():
        raise ReportError(
            f"no deployment file next to the record ({path} is missing): pass --config FILE, the deployment "
            "the mission flew (the report needs its field, E_min and φ₀)"
        )
    try:
        cfg = load(path)
    except ConfigError as exc:
        raise ReportError(str(exc)) from None
    return msgspec.structs.replace(cfg, ground=msgspec.structs.replace(cfg.ground, record_path=str(record)))


def open_mission(path: Path, config: Path | None) -> Mission:
    """The mission of the record at ``path``; ``ReportError`` if it is missing, not a record, empty, or of another field."""
    if not path.is_file():
        raise ReportError(f"no mission record at {path}")
    cfg = deployment(path, config)
    record = ReadOnlyRecord(path)
    try:
        return _read(cfg, record)
    except (sqlite3.DatabaseError, msgspec.MsgspecError) as exc:  # not SQLite, or a payload of no schema we read
        record.close()
        raise ReportError(f"{path} is not a readable mission record: {exc}") from None
    except BaseException:
        record.close()
        raise


def _read(cfg: Deployment, record: ReadOnlyRecord) -> Mission:
    tables = record.tables()
    missing = [t for t in REQUIRED_TABLES if t not in tables]
    if missing:
        raise ReportError(f"{record.path} is not a mission record: no table {', '.join(missing)}")
    ticks = record.rows("tick")
    if not ticks:
        raise ReportError(f"{record.path} holds no tick: the ground station never integrated φ")
    first = record.scalar("SELECT payload FROM drone_state ORDER BY rowid LIMIT 1")
    if first is not None and (theirs := msgspec.msgpack.decode(first, type=DroneState).field) != cfg.field.grid().fingerprint():
        raise ReportError(
            f"the deployment's field is not the one the record's drones flew (field hash {theirs}): "
            "pass --config with the mission's own deployment"
        )
    t0 = float(ticks[0]["t"])
    figures = figures_from_record(cfg, float(ticks[-1]["t"]) - t0)
    landed = Counter(x["drone"] for x in figures["landings"])
    return Mission(
        cfg=cfg, record=record, ticks=ticks, t0=t0, figures=figures, tracks=_tracks(record, t0),
        # every drone of the deployment, those that never charged too (and any other the record holds)
        charges={d.id: landed[d.id] for d in cfg.drones} | dict(landed),
        commands=_commands(record, t0, record.rows("ack") if "ack" in tables else []),
        events=dict(Counter(row["kind"] for row in record.rows("event"))),
    )


def _tracks(record: ReadOnlyRecord, t0: float) -> dict[str, Track]:
    by_drone: dict[str, list[sqlite3.Row]] = {}
    for row in record.rows("drone_state"):
        by_drone.setdefault(row["drone"], []).append(row)
    for rows in by_drone.values():
        rows.sort(key=lambda r: r["recv"])  # the station's receipt order, on its one clock
    return {
        drone: Track(
            t=np.array([r["recv"] for r in rows]) - t0, x=np.array([r["x"] for r in rows]),
            y=np.array([r["y"] for r in rows]), E=np.array([r["E"] for r in rows]),
            covering=np.array([r["fsm"] in COVERING for r in rows]),
        )
        for drone, rows in sorted(by_drone.items())
    }


def _commands(record: ReadOnlyRecord, t0: float, ack_rows: list[sqlite3.Row]) -> list[CommandRow]:
    acks: dict[tuple[float, str], list[sqlite3.Row]] = {}
    for ack in ack_rows:  # an ack names the command it answers by its t and verb
        acks.setdefault((ack["command_t"], ack["verb"]), []).append(ack)
    commands = []
    for row in record.rows("command"):
        c = msgspec.msgpack.decode(row["payload"], type=Command)
        commands.append(CommandRow(
            t=c.t - t0, verb=c.verb.value, operator=c.operator, drone=c.drone, gamma=c.gamma,
            acks=acks.get((c.t, c.verb.value), []),
        ))
    return commands
