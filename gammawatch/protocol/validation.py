"""Validation of every received message: a typed result, or a reason to drop it.

The checks run cheapest first — key, size, schema version, types, field hash, finite
numbers, positions inside Q, age, sender id against the key, a drone the deployment
lists, tile shape and data — and
the first that fails names the ``DropReason``. ``Inbox`` wraps a ``Validator`` for Zenoh
callbacks: it counts drops per reason and never lets an exception out of a callback.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import Enum
from typing import Any

import msgspec
import numpy as np

from ..field import Window
from .codec import CodecError, decode_phi
from .keys import Keys, Kind
from .messages import (
    SCHEMA_VERSION, Command, Custody, Detection, DroneState, Envelope, Globals, Message,
    PhiBlock, Quant, Snapshot, Tile,
)
from .tiling import Tiling

_log = logging.getLogger(__name__)

# A drone a little outside Q is still reported (the geofence holds it within a margin, and
# GPS wanders); one far outside is a bad position or another field.
POSITION_TOLERANCE = 0.5  # m
# Clocks of the ground station and the companions are NTP-synchronised to well within this.
MAX_CLOCK_SKEW = 0.5  # s
_SMALL_MESSAGE = 4096  # bytes: states, detections, custody, commands are a few hundred
_GLOBALS_BYTES = 65536  # room for the airborne id list of a large team
_BLOCK_OVERHEAD = 512  # bytes of a tile's header fields
_ZLIB_WORST = 1.01  # zlib never grows incompressible data by more than this (plus a few bytes)


class DropReason(str, Enum):
    KEY = "key"  # not a key of this mission, or not the kind expected here
    SIZE = "size"  # payload too large, or a block of the wrong shape
    MALFORMED = "malformed"  # not msgpack, or fields of the wrong type
    SCHEMA = "schema"  # another schema version
    FIELD = "field"  # about another field (hash)
    NON_FINITE = "non_finite"  # NaN or infinity
    OUTSIDE = "outside"  # a position outside Q
    STALE = "stale"  # older than the maximum age
    FUTURE = "future"  # from further ahead than clock skew explains
    SENDER = "sender"  # the id in the payload is not the one in the key
    UNKNOWN = "unknown"  # a drone the deployment does not list
    CODEC = "codec"  # tile data that does not decode
    HANDLER = "handler"  # accepted, but the receiving code failed on it (a bug: logged)


@dataclass(frozen=True, slots=True)
class Dropped:
    reason: DropReason
    detail: str = ""


@dataclass(frozen=True, slots=True)
class PhiPatch:
    """A decoded tile or snapshot: φ over ``window`` of the field at time ``t``."""

    message: PhiBlock
    window: Window
    phi: np.ndarray


@dataclass(frozen=True, slots=True)
class _Spec:
    type: type[Message]
    max_bytes: int
    sender: Callable[[Any, tuple[str, ...]], bool]  # does the payload's id match the key's?
    positions: Callable[[Any], Iterable[tuple[float, float]]]
    drones: Callable[[Any], Iterable[str]] = lambda m: ()  # the drone ids it speaks for


def _no_positions(_: Any) -> tuple[()]:
    return ()


def _same_tile(m: Tile, args: tuple[str, ...]) -> bool:
    return (m.tx, m.ty) == (int(args[0]), int(args[1]))


def _block_bytes(cells: int) -> int:
    """The largest honest encoding of a φ block: u16 data zlib could not shrink, and the header."""
    return _BLOCK_OVERHEAD + int(cells * 2 * _ZLIB_WORST) + 64


def _finite(value: Any) -> bool:
    """Every float in a message, nested structs and sequences included, is finite."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, msgspec.Struct):
        return all(_finite(getattr(value, name)) for name in value.__struct_fields__)
    if isinstance(value, (tuple, list)):
        return all(_finite(v) for v in value)
    return True


class Validator:
    """Checks messages against this mission's keys, field and tiling; no state but the clock."""

    def __init__(
        self,
        keys: Keys,
        tiling: Tiling,
        *,
        max_age: float = 1.0,
        drones: Iterable[str] | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        """``drones``: the ids the deployment lists; messages from others are dropped (None: any)."""
        self.keys, self.tiling, self.field = keys, tiling, tiling.field
        self.drones = None if drones is None else frozenset(drones)
        self.field_hash = self.field.fingerprint()
        self.max_age = max_age
        self._clock = clock
        self._specs: dict[Kind, _Spec] = {
            Kind.STATE: _Spec(
                DroneState, _SMALL_MESSAGE, lambda m, a: m.id == a[0], lambda m: (m.pos,), lambda m: (m.id,),
            ),
            Kind.DETECTION: _Spec(
                Detection, _SMALL_MESSAGE, lambda m, a: m.drone == a[0], lambda m: (m.pos,), lambda m: (m.drone,),
            ),
            Kind.CUSTODY: _Spec(
                Custody, _SMALL_MESSAGE, lambda m, a: m.object == a[0], lambda m: (m.pos,),
                lambda m: (m.sender,) if m.holder is None else (m.sender, m.holder),
            ),
            Kind.COMMAND: _Spec(Command, _SMALL_MESSAGE, lambda m, a: m.verb.value == a[0], _no_positions),
            Kind.GLOBALS: _Spec(Globals, _GLOBALS_BYTES, lambda m, a: True, _no_positions),
            Kind.TILE: _Spec(Tile, _block_bytes(tiling.cells**2), _same_tile, _no_positions),
            Kind.SNAPSHOT: _Spec(Snapshot, _block_bytes(self.field.nx * self.field.ny), lambda m, a: True, _no_positions),
        }
        self._decoders = {kind: msgspec.msgpack.Decoder(spec.type) for kind, spec in self._specs.items()}
        self._envelope = msgspec.msgpack.Decoder(Envelope)

    def check(self, kind: Kind, key: str, payload: bytes) -> Message | PhiPatch | Dropped:
        """The message (a ``PhiPatch`` for tiles and snapshots) if it passes, else why not."""
        parsed = self.keys.parse(key)
        if parsed is None or parsed[0] is not kind:
            return Dropped(DropReason.KEY, key)
        spec = self._specs[kind]
        if len(payload) > spec.max_bytes:
            return Dropped(DropReason.SIZE, f"{len(payload)} bytes > {spec.max_bytes}")
        try:
            version = self._envelope.decode(payload).v
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            return Dropped(DropReason.MALFORMED, str(exc))
        if version != SCHEMA_VERSION:
            return Dropped(DropReason.SCHEMA, f"schema {version}, expected {SCHEMA_VERSION}")
        try:
            message = self._decoders[kind].decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            return Dropped(DropReason.MALFORMED, str(exc))
        if message.field != self.field_hash:
            return Dropped(DropReason.FIELD, f"field {message.field!r}, expected {self.field_hash!r}")
        if not _finite(message):
            return Dropped(DropReason.NON_FINITE)
        for pos in spec.positions(message):
            if not self.field.contains(np.asarray(pos), margin=-POSITION_TOLERANCE):
                return Dropped(DropReason.OUTSIDE, f"position {pos}")
        age = self._clock() - message.t
        if age > self.max_age:
            return Dropped(DropReason.STALE, f"{age:.3f} s old")
        if age < -MAX_CLOCK_SKEW:
            return Dropped(DropReason.FUTURE, f"{-age:.3f} s ahead")
        if not spec.sender(message, parsed[1]):
            return Dropped(DropReason.SENDER, f"key {key}")
        if self.drones is not None and not self.drones.issuperset(spec.drones(message)):
            return Dropped(DropReason.UNKNOWN, ", ".join(spec.drones(message)))
        if isinstance(message, PhiBlock):
            return self._patch(message)
        return message

    def _patch(self, block: PhiBlock) -> PhiPatch | Dropped:
        f = self.field
        if isinstance(block, Tile):
            if not self.tiling.contains(block.tx, block.ty):
                return Dropped(DropReason.SIZE, f"tile {(block.tx, block.ty)} outside the tiling")
            window = self.tiling.window(block.tx, block.ty)
        else:
            window = Window(0, f.nx, 0, f.ny)
        if (block.ix0, block.iy0, block.nx, block.ny) != (
            window.ix0, window.iy0, window.shape[1], window.shape[0],
        ):
            return Dropped(DropReason.SIZE, f"block {block.nx}×{block.ny} at ({block.ix0}, {block.iy0})")
        try:
            phi = decode_phi(block.data, window.shape, Quant(block.quant))
        except CodecError as exc:
            return Dropped(DropReason.CODEC, str(exc))
        return PhiPatch(message=block, window=window, phi=phi)


class DropCounter:
    """Counts accepted messages and drops per reason; safe to share between callback threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.accepted = 0
        self._drops = dict.fromkeys(DropReason, 0)

    def add(self, result: Any) -> None:
        with self._lock:
            if isinstance(result, Dropped):
                self._drops[result.reason] += 1
            else:
                self.accepted += 1

    def __getitem__(self, reason: DropReason) -> int:
        return self._drops[reason]

    @property
    def dropped(self) -> int:
        return sum(self._drops.values())

    def as_dict(self) -> dict[str, int]:
        with self._lock:
            return {"accepted": self.accepted} | {r.value: c for r, c in self._drops.items() if c}


class Inbox:
    """Validated Zenoh callbacks: ``session.declare_subscriber(key, inbox.callback(kind, handle))``.

    ``handle`` receives only messages that passed; a drop is counted (and logged at debug
    level). Nothing raises out of the callback: an exception in ``handle`` is logged and
    counted as ``HANDLER``.
    """

    def __init__(self, validator: Validator, counter: DropCounter | None = None) -> None:
        self.validator = validator
        self.counter = counter or DropCounter()

    def receive(self, kind: Kind, key: str, payload: bytes) -> Message | PhiPatch | None:
        try:
            result = self.validator.check(kind, key, payload)
        except Exception as exc:  # a check that itself failed is a malformed message, not a crash
            result = Dropped(DropReason.MALFORMED, f"{type(exc).__name__}: {exc}")
        self.counter.add(result)
        if isinstance(result, Dropped):
            _log.debug("dropped %s on %s: %s %s", kind.value, key, result.reason.value, result.detail)
            return None
        return result

    def callback(self, kind: Kind, handle: Callable[[Any], None]) -> Callable[[Any], None]:
        """A Zenoh sample callback (``Sample`` or the ``Sample`` of a ``Reply``)."""

        def on_sample(sample: Any) -> None:
            try:
                message = self.receive(kind, str(sample.key_expr), sample.payload.to_bytes())
                if message is not None:
                    handle(message)
            except Exception:
                self.counter.add(Dropped(DropReason.HANDLER))
                _log.exception("handling a %s message failed", kind.value)

        return on_sample
