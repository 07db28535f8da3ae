"""``mission.mcap``: the flight for Foxglove or Lichtblick, from the record alone.

Channels (message encoding ``json``, schema encoding ``jsonschema``):

- ``/drone/<id>/state``: every state the station accepted, as ``gammawatch.DroneState``
  (the wire schema, ``gammawatch.protocol.DroneState``, in JSON);
- ``/drone/<id>/pose``: the same state's position as a ``foxglove.PoseInFrame`` at its altitude,
  heading along its velocity: an arrow per drone in the 3-D panel, over φ;
- ``/certificate``: every integration tick (J, γ, J_ub, who covered and searched, in force);
- ``/events``: the station's events (kind, text, epoch), as ``foxglove.Log`` messages (level
  info, ``name`` the kind) so that they list in the Log panel;
- ``/phi``: φ rebuilt from the record's ticks, once a second and at the last tick, as a
  ``foxglove.Grid`` (FLOAT32 cells, frame ``field``: the field's local ENU frame, its corner
  at (x_min, y_min)).

A message's log time is when the record says it happened on the station's clock (a state's
receipt; a tick's or an event's t); a state's publish time is the drone's own t.
"""

from __future__ import annotations

import base64
import heapq
import json
import math
from collections.abc import Iterable, Iterator
from itertools import pairwise
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from mcap.writer import Writer

from gammawatch.density import covered_mask, step_phi
from gammawatch.protocol import DroneState

from ..replay import coverage_timeline
from .source import Mission

PHI_PERIOD = 1.0  # s between φ frames: Foxglove's 3-D panel needs no more
FRAME = "field"
FLOAT32 = 7  # foxglove.NumericType
INFO = 2  # foxglove.LogLevel

# a message: log time (ns), channel, JSON, publish time (ns), sequence
Message = tuple[int, int, bytes, int, int]


def _ns(t: float) -> int:
    return round(t * 1e9)


def _object(**properties: Any) -> dict[str, Any]:
    return {"type": "object", "properties": properties}


NUMBER, INTEGER, STRING, BOOLEAN = ({"type": k} for k in ("number", "integer", "string", "boolean"))
STRINGS = {"type": "array", "items": STRING}
TICK_SCHEMA = _object(
    t=NUMBER, epoch=INTEGER, n=INTEGER, J=NUMBER, gamma=NUMBER, J_ub={"type": ["number", "null"]},
    phi_total=NUMBER, covering=STRINGS, searching=STRINGS, in_force=BOOLEAN, over_subscribed=BOOLEAN,
)
# the foxglove schemas' fields that these messages fill (foxglove.Grid, foxglove.PoseInFrame)
_TIME = _object(sec=INTEGER, nsec=INTEGER)
_POSE = _object(position=_object(x=NUMBER, y=NUMBER, z=NUMBER), orientation=_object(x=NUMBER, y=NUMBER, z=NUMBER, w=NUMBER))
EVENT_SCHEMA = {"title": "foxglove.Log"} | _object(
    timestamp=_TIME, level=INTEGER, message=STRING, name=STRING, file=STRING, line=INTEGER,
    t=NUMBER, epoch=INTEGER, kind=STRING,  # the record's own columns besides
)
POSE_SCHEMA = {"title": "foxglove.PoseInFrame"} | _object(timestamp=_TIME, frame_id=STRING, pose=_POSE)
GRID_SCHEMA = {"title": "foxglove.Grid"} | _object(
    timestamp=_TIME, frame_id=STRING, pose=_POSE,
    column_count=INTEGER, cell_size=_object(x=NUMBER, y=NUMBER), row_stride=INTEGER, cell_stride=INTEGER,
    fields={"type": "array", "items": _object(name=STRING, offset=INTEGER, type=INTEGER)},
    data={"type": "string", "contentEncoding": "base64"},
)


def _inlined(schema: Any, defs: dict[str, Any]) -> Any:
    """``schema`` with every ``$ref`` replaced by its definition: not every viewer follows references."""
    if isinstance(schema, dict):
        if "$ref" in schema:
            return _inlined(defs[schema["$ref"].rsplit("/", 1)[-1]], defs)
        return {k: _inlined(v, defs) for k, v in schema.items() if k != "$defs"}
    if isinstance(schema, list):
        return [_inlined(v, defs) for v in schema]
    return schema


def state_schema() -> dict[str, Any]:
    schema = msgspec.json.schema(DroneState)
    return _inlined(schema, schema["$defs"])


def frame_times(m: Mission, period: float = PHI_PERIOD) -> list[float]:
    """Every ``period`` seconds from the first tick, and the last tick."""
    end = float(m.ticks[-1]["t"])
    times = [m.t0 + k * period for k in range(int((end - m.t0) // period) + 1)]
    return times + ([end] if times[-1] < end else [])


def phi_frames(m: Mission, times: list[float]) -> Iterator[tuple[float, np.ndarray]]:
    """φ at each of ``times`` (ascending), integrated incrementally over the record's coverage
    timeline (``replay.coverage_timeline``; ``replay.replay`` integrates it to one time only)."""
    f, search = m.cfg.field.grid(), m.cfg.search.params()
    phi = np.full(f.shape, float(m.cfg.ground.initial_phi))
    due = iter(times)
    s = next(due, None)
    for (t, positions), (t_next, _) in pairwise([*coverage_timeline(m.record), (math.inf, np.zeros((0, 2)))]):
        covered, at = covered_mask(f, positions, search.R), t  # φ is at time ``at``
        while s is not None and s <= t_next:
            phi, at = step_phi(phi, covered, s - at, search.rates), s
            yield s, phi
            s = next(due, None)
        if s is None:
            return
        phi = step_phi(phi, covered, t_next - at, search.rates)


def _timestamp(t: float) -> dict[str, int]:
    sec, nsec = divmod(_ns(t), 10**9)
    return {"sec": sec, "nsec": nsec}


def _in_frame(t: float, x: float, y: float, z: float, yaw: float = 0.0) -> dict[str, Any]:
    """A foxglove message's timestamp, frame and pose: at (x, y, z), turned ``yaw`` about z."""
    orientation = {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}
    return {"timestamp": _timestamp(t), "frame_id": FRAME, "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": orientation}}


def pose_message(state: DroneState) -> dict[str, Any]:
    return _in_frame(state.t, *state.pos, state.alt, math.atan2(state.vel[1], state.vel[0]))


def grid_message(m: Mission, t: float, phi: np.ndarray) -> dict[str, Any]:
    f = m.cfg.field.grid()
    return _in_frame(t, f.x_min, f.y_min, 0.0) | {
        "column_count": f.nx, "cell_size": {"x": f.res, "y": f.res}, "row_stride": 4 * f.nx, "cell_stride": 4,
        "fields": [{"name": "phi", "offset": 0, "type": FLOAT32}],
        # φ[iy, ix] rows run from y_min up: the grid's own row-major order from its corner
        "data": base64.b64encode(np.ascontiguousarray(phi, dtype="<f4").tobytes()).decode(),
    }


def _states(m: Mission, channels: dict[str, tuple[int, int]]) -> Iterator[Message]:
    """Each state on its drone's state channel and its pose channel (``channels[drone]``)."""
    decode = msgspec.msgpack.Decoder(DroneState).decode
    for row in sorted(m.record.rows("drone_state"), key=lambda r: r["recv"]):
        state, (on_state, on_pose) = decode(row["payload"]), channels[row["drone"]]
        log_time, publish_time = _ns(row["recv"]), _ns(state.t)
        yield log_time, on_state, msgspec.json.encode(state), publish_time, state.seq
        yield log_time, on_pose, json.dumps(pose_message(state)).encode(), publish_time, state.seq


def _ticks(m: Mission, channel: int) -> Iterator[Message]:
    for k, row in enumerate(sorted(m.ticks, key=lambda r: r["t"])):
        tick = {
            "t": row["t"], "epoch": row["epoch"], "n": row["n"], "J": row["J"], "gamma": row["gamma"], "J_ub": row["J_ub"],
            "phi_total": row["phi_total"], "covering": row["ids"].split(",") if row["ids"] else [],
            "searching": row["searching"].split(",") if row["searching"] else [],
            "in_force": bool(row["in_force"]), "over_subscribed": bool(row["over"]),
        }
        yield _ns(row["t"]), channel, json.dumps(tick).encode(), _ns(row["t"]), k


def _events(m: Mission, channel: int) -> Iterator[Message]:
    for k, row in enumerate(sorted(m.record.rows("event"), key=lambda r: r["t"])):
        event = {
            "timestamp": _timestamp(row["t"]), "level": INFO, "message": row["text"], "name": row["kind"], "file": "", "line": 0,
            "t": row["t"], "epoch": row["epoch"], "kind": row["kind"],
        }
        yield _ns(row["t"]), channel, json.dumps(event).encode(), _ns(row["t"]), k


def _phi(m: Mission, channel: int, frames: Iterable[tuple[float, np.ndarray]]) -> Iterator[Message]:
    for k, (t, phi) in enumerate(frames):
        yield _ns(t), channel, json.dumps(grid_message(m, t, phi)).encode(), _ns(t), k


def write(path: Path, m: Mission) -> int:
    """``m`` as MCAP at ``path``; returns the messages written."""
    with path.open("wb") as stream:
        w = Writer(stream)
        w.start(profile="", library="gammawatch report")

        def schema(name: str, body: dict[str, Any]) -> int:
            return w.register_schema(name=name, encoding="jsonschema", data=json.dumps(body).encode())

        def channel(topic: str, schema_id: int) -> int:
            return w.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)

        state, pose = schema("gammawatch.DroneState", state_schema()), schema("foxglove.PoseInFrame", POSE_SCHEMA)
        drones = {d: (channel(f"/drone/{d}/state", state), channel(f"/drone/{d}/pose", pose)) for d in m.tracks}
        sources = [
            _states(m, drones),
            _ticks(m, channel("/certificate", schema("gammawatch.Tick", TICK_SCHEMA))),
            _events(m, channel("/events", schema("foxglove.Log", EVENT_SCHEMA))),
            _phi(m, channel("/phi", schema("foxglove.Grid", GRID_SCHEMA)), phi_frames(m, frame_times(m))),
        ]
        written = 0
        # each source is in time order: merged, the file is too, which players read fastest
        for log_time, ch, data, publish_time, seq in heapq.merge(*sources, key=lambda message: message[0]):
            w.add_message(channel_id=ch, log_time=log_time, data=data, publish_time=publish_time, sequence=seq)
            written += 1
        w.finish()
    return written
