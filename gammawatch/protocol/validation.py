"""Validation of every received message: a typed result, or a reason to drop it.

The checks run cheapest first — key, size, schema version, types (integers bounded to
int63), field hash, finite numbers, positions inside Q, age, sender id against the key, a
drone the deployment lists, values the vehicles and the field can produce (``Limits``), the
search parameters, tile shape and data — and the first that fails names the ``DropReason``.
A ``Validator`` keeps no state but the clock: what depends on earlier messages (a sender's
order, the station a companion follows) is ``ordering``'s. ``Inbox`` wraps a ``Validator``
for Zenoh callbacks: it counts drops per reason (a handler may refuse a message too, by
returning the ``Dropped``) and never lets an exception out of a callback.

What this cannot close without authentication (docs/design.md §10, "What holds without
credentials"): a sender on the network that copies a listed drone's id, a plausible
position and the next seq, or the station's epoch, is believed; so is a shard's partial within
what its band can hold (``ground_station.shard``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import msgspec
import numpy as np

from ..certificate import J_bound, a2_bound, xi_bound
from ..field import Window
from ..params import SearchParams
from .codec import CodecError, decode_phi
from .keys import Keys, Kind
from .messages import (
    SCHEMA_VERSION,
    Ack,
    Command,
    Custody,
    Detection,
    DroneState,
    Envelope,
    Globals,
    Message,
    Partial,
    PhiBlock,
    Quant,
    Refusal,
    Roster,
    Rota,
    SearchSpec,
    Snapshot,
    Tile,
    search_spec,
)
from .tiling import Tiling

_log = logging.getLogger(__name__)

# Clocks of the ground station and the companions are NTP-synchronised to well within this.
MAX_CLOCK_SKEW = 0.5  # s
OFFSET_SHOWN = 1e4  # s: a clock offset reported beyond this is reported as this
MAX_SHARDS = 64  # ground-station shards of one field (ground_station.shard)
_SMALL_MESSAGE = 4096  # bytes: states, detections, custody, commands are a few hundred
_GLOBALS_BYTES = 65536  # the globals' and the rota's fields but their lists of drones (below)
_BLOCK_OVERHEAD = 512  # bytes of a tile's header fields
_CODEC_WORST = 1.01  # Zstandard grows incompressible data by 0.4 % at most (plus its header)


class DropReason(StrEnum):
    KEY = "key"  # not a key of this mission, or not the kind expected here
    SIZE = "size"  # payload too large, or a block of the wrong shape
    MALFORMED = "malformed"  # not msgpack, or fields of the wrong type
    SCHEMA = "schema"  # another schema version
    FIELD = "field"  # about another field (hash)
    NON_FINITE = "non_finite"  # NaN or infinity
    OUTSIDE = "outside"  # a position outside Q
    STALE = "stale"  # older than the maximum age
    FUTURE = "future"  # from further ahead than clock skew explains
    SENDER = "sender"  # the id in the payload is not the one in the key (or a state's position not in or by its key's region)
    UNKNOWN = "unknown"  # a drone the deployment does not list
    IMPLAUSIBLE = "implausible"  # a value no vehicle of the deployment or φ on this field has
    MISMATCH = "mismatch"  # other search parameters, or another ground station's epoch
    ORDER = "order"  # not a plausible next message of its sender (replayed, or a jump in seq)
    CODEC = "codec"  # tile data that does not decode
    HANDLER = "handler"  # accepted, but the receiving code failed on it (a bug: logged)


@dataclass(frozen=True, slots=True)
class Dropped:
    reason: DropReason
    detail: str = ""
    sender: str | None = None  # the id in the key, where the key names one
    age: float | None = None  # receipt time − t of a STALE or FUTURE message: the clock offset seen
    # what of the deployment the message is another's in (its field, drones or search), where a
    # check found it so: in the receiver's words, where the detail may quote the sender
    refusal: Refusal | None = None


@dataclass(frozen=True, slots=True)
class Limits:
    """What the deployment's vehicles and field can produce: anything beyond is implausible.

    ``Limits.of(search, area, ...)`` derives the bounds of ξ, ‖∂J/∂p‖² and J from the field
    (``certificate``); the rest are the deployment's own.
    """

    drones: frozenset[str]  # the ids the deployment lists: no other drone exists
    roster: Roster  # the same, in the order sets of them go on the wire
    search: SearchSpec  # this process's search parameters (γ not compared)
    max_speed: float  # m/s: faster than any vehicle of the deployment flies
    E_max: float  # the largest battery reading (units of E_min) a companion can report
    J: float  # |J| and |γ| on this field
    xi: float  # |ξ_i|
    a2: float  # ‖∂J/∂p_i‖²
    au: float  # |(∂J/∂p_i)ᵀu_i| ≤ ‖a‖ max_speed
    max_alt: float = 120.0  # m above home
    # m: a position this far outside Q is still believed (a breach, counted by the receiver);
    # beyond, it is implausible: another field or a bad fix (field.outside_slack)
    outside_slack: float = 0.5
    max_tau: float = 1.5  # s: the slowest velocity response a companion may identify (companion.response.tau_max)

    @classmethod
    def of(
        cls, search: SearchParams, area: float, *, drones: Iterable[str], max_speed: float, E_max: float,
        outside_slack: float = 0.5, max_tau: float = 1.5,
    ) -> Limits:
        drones = frozenset(drones)
        return cls(
            drones=drones, roster=Roster(drones), search=search_spec(search), max_speed=max_speed, E_max=E_max,
            outside_slack=outside_slack, max_tau=max_tau,
            J=J_bound(area, search), xi=xi_bound(area, search), a2=a2_bound(search),
            au=math.sqrt(a2_bound(search)) * max_speed,
        )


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


def _named_bytes(drones: Iterable[str]) -> int:
    """The most an honest globals or rota message of these drones weighs: its own fields, and
    every drone named in each of its lists (globals: silent, and with a float in skew and in
    outside; the rota's two lists name fewer). A msgpack string is its UTF-8 bytes and at most 2
    bytes of header; a float 9 bytes."""
    return _GLOBALS_BYTES + sum(3 * (len(d.encode()) + 2) + 2 * 9 for d in drones)


def _no_positions(_: Any) -> tuple[()]:
    return ()


def _same_tile(m: Tile, args: tuple[str, ...]) -> bool:
    return (m.tx, m.ty) == (int(args[0]), int(args[1]))


def _block_bytes(cells: int) -> int:
    """The largest honest encoding of a φ block: u16 data the codec could not shrink, and the header."""
    return _BLOCK_OVERHEAD + int(cells * 2 * _CODEC_WORST) + 64


def _finite(value: Any) -> bool:
    """Every float in a message, nested structs and sequences included, is finite.

    Every message a station hears goes through here (20 000 states a second at 1000 drones): the
    fields come out of a struct at once (``astuple``), and floats and the scalars that hold none
    are told apart by their exact type before any recursion (a third of the time of a walk by
    ``isinstance`` and ``getattr``).
    """
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, msgspec.Struct):
        items: Iterable[Any] = msgspec.structs.astuple(value)
    elif isinstance(value, (tuple, list)):
        items = value
    elif isinstance(value, dict):
        items = value.values()
    else:
        return True
    for item in items:
        kind = type(item)
        if kind is float:
            if not math.isfinite(item):
                return False
        elif item is None or kind in _NO_FLOATS:
            continue
        elif not _finite(item):
            return False
    return True


_NO_FLOATS = frozenset((int, str, bool))


class Validator:
    """Checks messages against this mission's keys, field, tiling and limits; no state but the clock."""

    def __init__(
        self,
        keys: Keys,
        tiling: Tiling,
        limits: Limits,
        *,
        max_age: float = 1.0,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.keys, self.tiling, self.field, self.limits = keys, tiling, tiling.field, limits
        self.drones = limits.drones
        self.field_hash = self.field.fingerprint()
        self.max_age = max_age
        self._clock = clock
        named = _named_bytes(limits.drones)
        self._specs: dict[Kind, _Spec] = {
            Kind.STATE: _Spec(
                DroneState, _SMALL_MESSAGE, lambda m, a: m.id == a[0] and tiling.holds((int(a[1]), int(a[2])), m.pos),
                lambda m: (m.pos,), lambda m: (m.id,),
            ),
            Kind.DETECTION: _Spec(
                Detection, _SMALL_MESSAGE, lambda m, a: m.drone == a[0], lambda m: (m.pos,), lambda m: (m.drone,),
            ),
            Kind.CUSTODY: _Spec(
                Custody, _SMALL_MESSAGE, lambda m, a: m.object == a[0], lambda m: (m.pos,),
                lambda m: tuple(d for d in (m.sender, m.holder, m.heir) if d is not None),
            ),
            Kind.COMMAND: _Spec(
                Command, _SMALL_MESSAGE, lambda m, a: m.verb.value == a[0] and (m.drone is not None) == m.verb.one_drone,
                _no_positions, lambda m: () if m.drone is None else (m.drone,),
            ),
            Kind.ACK: _Spec(Ack, _SMALL_MESSAGE, lambda m, a: m.drone == a[0], _no_positions, lambda m: (m.drone,)),
            Kind.GLOBALS: _Spec(Globals, named, lambda m, a: True, _no_positions),
            Kind.ROTA: _Spec(Rota, named, lambda m, a: True, _no_positions, lambda m: (*m.take_off, *m.go_home)),
            Kind.TILE: _Spec(Tile, _block_bytes(tiling.cells**2), _same_tile, _no_positions),
            Kind.SNAPSHOT: _Spec(Snapshot, _block_bytes(self.field.nx * self.field.ny), lambda m, a: True, _no_positions),
            Kind.PARTIAL: _Spec(Partial, _SMALL_MESSAGE, lambda m, a: m.shard == int(a[0]), _no_positions),
        }
        self._decoders = {kind: msgspec.msgpack.Decoder(spec.type) for kind, spec in self._specs.items()}
        self._envelope = msgspec.msgpack.Decoder(Envelope)
        self._plausible: dict[type, Callable[[Any], Dropped | None]] = {
            DroneState: self._plausible_state, Globals: self._plausible_globals, Partial: self._plausible_partial,
        }

    def check(self, kind: Kind, key: str, payload: bytes, *, history: bool = False) -> Message | PhiPatch | Dropped:
        """The message (a ``PhiPatch`` for tiles and snapshots) if it passes, else why not.

        ``history``: a state the station replies with as a drone's latest (``Keys.states_in``),
        which may be of any age: a drone fallen silent is an obstacle until heard again
        (``companion.neighbours``). Every other check stands, the future included."""
        parsed = self.keys.parse(key)
        if parsed is None or parsed[0] is not kind:
            return Dropped(DropReason.KEY, key)
        result = self._check(kind, key, parsed[1], payload, history)
        if isinstance(result, Dropped) and kind in (Kind.STATE, Kind.DETECTION):
            return replace(result, sender=parsed[1][0])
        return result

    def _check(self, kind: Kind, key: str, args: tuple[str, ...], payload: bytes, history: bool) -> Message | PhiPatch | Dropped:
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
            return Dropped(DropReason.FIELD, f"field {message.field!r}, expected {self.field_hash!r}", refusal=Refusal.FIELD)
        if not _finite(message):
            return Dropped(DropReason.NON_FINITE)
        f, slack = self.field, self.limits.outside_slack
        for x, y in spec.positions(message):  # Field.contains(margin=−slack), one point without numpy
            if not (f.x_min - slack <= x <= f.x_max + slack and f.y_min - slack <= y <= f.y_max + slack):
                return Dropped(DropReason.OUTSIDE, f"position {(x, y)}")
        age = self._clock() - message.t
        # as reported (logs, reasons, the globals' skew), within ±OFFSET_SHOWN: t is the sender's
        # number, and a forged one must not write 300 digits wherever the offset is said
        shown = max(-OFFSET_SHOWN, min(OFFSET_SHOWN, age))
        if age > self.max_age and not history:
            return Dropped(DropReason.STALE, f"{shown:.3f} s old", age=shown)
        if age < -MAX_CLOCK_SKEW:
            return Dropped(DropReason.FUTURE, f"{-shown:.3f} s ahead", age=shown)
        if not spec.sender(message, args):
            return Dropped(DropReason.SENDER, f"key {key}")
        if not self.drones.issuperset(spec.drones(message)):
            return Dropped(DropReason.UNKNOWN, ", ".join(spec.drones(message)))
        plausible = self._plausible.get(type(message))
        if plausible is not None and (dropped := plausible(message)) is not None:
            return dropped
        if isinstance(message, PhiBlock):
            return self._patch(message)
        return message

    def _same_search(self, other: SearchSpec) -> Dropped | None:
        differ = self.limits.search.differences(other)
        return Dropped(DropReason.MISMATCH, f"search parameters differ: {'; '.join(differ)}", refusal=Refusal.SEARCH) if differ else None

    def _plausible_state(self, m: DroneState) -> Dropped | None:
        # the search first: the bounds below are this receiver's search's, and a sender of
        # another deployment is to be named as such, not as implausible
        if (other := self._same_search(m.search)) is not None:
            return other
        lim, speed = self.limits, math.hypot(*m.vel)
        why = (
            f"speed {speed:.3g} m/s > {lim.max_speed:g}" if speed > lim.max_speed
            else f"commanded speed {math.hypot(*m.cmd):.3g} m/s > {lim.max_speed:g}" if math.hypot(*m.cmd) > lim.max_speed
            # h_chg ≤ E − E_min + (K/k_chg) d_chg: far below E_max for any drain (it ranks heirs)
            else f"h_chg {m.cert.h_chg:.4g} above E_max" if m.cert.h_chg is not None and m.cert.h_chg > lim.E_max
            else f"altitude {m.alt:.3g} m" if abs(m.alt) > lim.max_alt
            else f"battery {m.E:.4g} outside [0, {lim.E_max:g}]" if not 0.0 <= m.E <= lim.E_max
            else f"ξ = {m.xi:.3g} beyond ±{lim.xi:.3g}" if abs(m.xi) > lim.xi
            else f"‖a‖² = {m.a2:.3g} outside [0, {lim.a2:.3g}]" if not 0.0 <= m.a2 <= lim.a2
            else f"aᵀu = {m.au:.3g} beyond ±{lim.au:.3g}" if abs(m.au) > lim.au
            else f"loop period {m.loop_period:.3g} s" if not 0.0 <= m.loop_period <= 60.0
            else f"tau {m.tau:.3g} s outside [0, {lim.max_tau:g}]" if not 0.0 <= m.tau <= lim.max_tau
            else None
        )
        return Dropped(DropReason.IMPLAUSIBLE, why) if why is not None else None

    def _plausible_globals(self, g: Globals) -> Dropped | None:
        lim, area, roster = self.limits, self.field.area, self.limits.roster
        if g.field_spec.hash != self.field_hash or g.tile_cells != self.tiling.cells:
            return Dropped(DropReason.MISMATCH, f"field {g.field_spec.hash} in tiles of {g.tile_cells} cells", refusal=Refusal.FIELD)
        if g.roster != roster.digest:
            return Dropped(
                DropReason.MISMATCH, f"roster {g.roster!r}, expected {roster.digest!r}: other drones listed", refusal=Refusal.DRONES,
            )
        if (other := self._same_search(g.search)) is not None:  # before the bounds, which are this search's
            return other
        airborne, searching = int.from_bytes(g.airborne, "little"), int.from_bytes(g.searching, "little")
        n = airborne.bit_count()
        why = (
            f"airborne and searching of {len(g.airborne)} and {len(g.searching)} bytes for {len(roster.ids)} drones"
            if len(g.airborne) != roster.size or len(g.searching) != roster.size
            else f"airborne bits {g.airborne.hex()} (n = {g.n}) beyond the {len(roster.ids)} drones listed, or not n"
            if airborne >> len(roster.ids) or g.n != n
            else f"|Q| = {g.area:.6g} on a field of {area:.6g} m²" if abs(g.area - area) > 1e-6 * area
            else f"∫φ = {g.phi_total:.6g} outside [0, |Q|]" if not 0.0 <= g.phi_total <= area
            else f"J = {g.J:.4g} or γ = {g.gamma:.4g} outside [−{lim.J:.4g}, 0)"
            if not (-lim.J <= g.J <= 0.0 and -lim.J <= g.gamma < 0.0)
            else f"searching bits {g.searching.hex()} are not of the covering drones" if searching & ~airborne
            else f"Σξ = {g.sum_xi:.3g} beyond {n} × {lim.xi + lim.au:.3g}"
            if g.sum_xi is not None and abs(g.sum_xi) > n * (lim.xi + lim.au)
            else f"Σ‖a‖² = {g.sum_a2:.3g} outside [0, {n} × {lim.a2:.3g}]"
            if g.sum_a2 is not None and not 0.0 <= g.sum_a2 <= n * lim.a2
            else f"outside {g.outside} is not of listed drones within [0, {lim.outside_slack:g}] m"
            if not lim.drones.issuperset(g.outside) or not all(0.0 <= d <= lim.outside_slack for d in g.outside.values())
            else f"silent {g.silent} is not a set of the deployment's drones"
            if not lim.drones.issuperset(g.silent) or len(set(g.silent)) != len(g.silent)
            else None
        )
        return Dropped(DropReason.IMPLAUSIBLE, why) if why is not None else None

    def _plausible_partial(self, m: Partial) -> Dropped | None:
        """A band of Q holds at most |Q| and its J lies within the field's bound, as the globals'."""
        lim, area = self.limits, self.field.area
        why = (
            f"shard {m.shard} of {m.shards}" if not m.shard < m.shards <= MAX_SHARDS
            else f"|Q_k| = {m.area:.6g} outside (0, {area:.6g}]" if not 0.0 < m.area <= area * (1.0 + 1e-9)
            else f"∫φ = {m.phi_total:.6g} outside [0, |Q_k|]" if not 0.0 <= m.phi_total <= m.area * (1.0 + 1e-9)
            else f"J = {m.J:.4g} outside [−{lim.J:.4g}, 0]" if not -lim.J <= m.J <= 0.0
            else None
        )
        return Dropped(DropReason.IMPLAUSIBLE, why) if why is not None else None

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

    def per_reason(self) -> dict[str, int]:
        """The drops so far, by ``DropReason`` value (reasons never seen left out)."""
        with self._lock:
            return {r.value: c for r, c in self._drops.items() if c}

    def as_dict(self) -> dict[str, int]:
        return {"accepted": self.accepted} | self.per_reason()


class Inbox:
    """Validated Zenoh callbacks: ``session.declare_subscriber(key, inbox.callback(kind, handle))``.

    ``handle`` receives only messages that passed; it may refuse one for a reason only it
    knows (a sender's order, the custody ledger's rules) by returning the ``Dropped``. Every
    drop is counted (logged at debug level) and handed to ``on_drop`` if given (clock skew
    reporting). Nothing raises out of the callback: an exception in ``handle`` is logged and
    counted as ``HANDLER``.
    """

    def __init__(
        self, validator: Validator, counter: DropCounter | None = None,
        on_drop: Callable[[Kind, Dropped], None] | None = None,
    ) -> None:
        self.validator = validator
        self.counter = counter or DropCounter()
        self.on_drop = on_drop

    def receive(self, kind: Kind, key: str, payload: bytes) -> Message | PhiPatch | None:
        return self._count(kind, key, self._check(kind, key, payload))

    def _check(self, kind: Kind, key: str, payload: bytes, history: bool = False) -> Message | PhiPatch | Dropped:
        try:
            return self.validator.check(kind, key, payload, history=history)
        except Exception as exc:  # a check that itself failed is a malformed message, not a crash
            return Dropped(DropReason.MALFORMED, f"{type(exc).__name__}: {exc}")

    def _count(self, kind: Kind, key: str, result: Message | PhiPatch | Dropped) -> Message | PhiPatch | None:
        self.counter.add(result)
        if not isinstance(result, Dropped):
            return result
        _log.debug("dropped %s on %s: %s %s", kind.value, key, result.reason.value, result.detail)
        if self.on_drop is not None:
            self.on_drop(kind, result)
        return None

    def callback(self, kind: Kind, handle: Callable[[Any], Dropped | None], *, history: bool = False) -> Callable[[Any], None]:
        """A Zenoh sample callback (``Sample`` or the ``Sample`` of a ``Reply``); ``history``: of
        replies to a query for the latest states (``Validator.check``)."""

        def on_sample(sample: Any) -> None:
            try:
                key = str(sample.key_expr)
                result = self._check(kind, key, sample.payload.to_bytes(), history)
                if not isinstance(result, Dropped):
                    result = handle(result) or result
                self._count(kind, key, result)
            except Exception:
                self.counter.add(Dropped(DropReason.HANDLER))
                _log.exception("handling a %s message failed", kind.value)

        return on_sample

    def replies(self, kind: Kind, handle: Callable[[Any], Dropped | None], *, history: bool = False) -> Callable[[Any], None]:
        """A Zenoh ``get`` callback: each ``Reply``'s sample as ``callback`` takes it; an error reply is nothing."""
        on_sample = self.callback(kind, handle, history=history)

        def on_reply(reply: Any) -> None:
            if reply.ok is not None:
                on_sample(reply.ok)

        return on_reply
