"""Property-based fuzzing (Hypothesis) of every wire schema and of the autopilot's telemetry.

Wire: every kind of message (``gammawatch.protocol.messages``, tiles and the snapshot included)
is built valid, then generated hostile — fields of the wrong type, huge, negative, NaN or
infinite numbers, unlisted senders, absurd seq and epoch, oversized payloads, truncated or
corrupted msgpack, keys of another kind, drone or mission — and goes through the real
``Validator.check``. It must never raise: it returns the message or a ``Dropped`` with a
``DropReason``. What it accepts is checked again here, independently, against what the
deployment allows (finite, inside Q, listed senders, recent, plausible).

Telemetry: generated MAVSDK samples (position, velocity, battery, landed state, armed, flight
mode; honest, NaN, infinite, absurd, of the wrong type) go through the companion's ``Intake``.
Each hostile one is refused and counted; the vehicle state it leaves is the one the honest
samples alone leave, so that nothing the companion computes from it (the QP, the setpoint, the
state it publishes) can differ.

Hypothesis runs derandomised (the same examples on every run), without its example database,
and a bounded number of examples; each test prints its counts per reason.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import msgspec
import numpy as np
import pytest
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mavsdk.asyncio.plugins.telemetry import Battery, FlightMode, LandedState, Position, VelocityNed

from gammawatch.companion.link import VehicleState
from gammawatch.companion.telemetry import Intake, Refusal, TelemetryLimits
from gammawatch.config import Deployment
from gammawatch.protocol import (
    SCHEMA_VERSION,
    Ack,
    Command,
    Custody,
    Detection,
    DroneState,
    Dropped,
    DropReason,
    Globals,
    Keys,
    Kind,
    Message,
    Partial,
    PhiPatch,
    Snapshot,
    Tile,
    Tiling,
    Validator,
    encode,
)
from gammawatch.protocol.messages import Rota
from gammawatch.protocol.validation import MAX_CLOCK_SKEW
from helpers.states import Clock
from helpers.wire import valid

CFG = Deployment()
FIELD = CFG.field.grid()
KEYS = Keys(CFG.mission)
TILING = Tiling(FIELD, CFG.ground.tile_cells)
LIMITS = CFG.limits()
MAX_AGE = CFG.ground.max_age
EXAMPLES = 300  # per kind: about 2 s of CPU each
FUZZ = settings(
    max_examples=EXAMPLES, derandomize=True, database=None, deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


# --- hostile values, fields and payloads

# data that inflates far past any block: Zstandard's ratio of ~30000 on zeros, its size stated or not
BOMBS = [zstandard.ZstdCompressor(level=1, write_content_size=w).compress(bytes(n)) for n in (10**5, 10**7) for w in (True, False)]

FLOATS = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, -0.0, 5e-324, 1e9, -1e9, -1.0]),
    st.floats(min_value=-5.0, max_value=5.0),  # valid-ish: near the field and the vehicles' ranges
)
INTS = st.sampled_from([-1, 0, 1, 2, 2**31, 2**63 - 1, 2**63, 2**64 - 1, -(2**63), 10**12])
NAMES = st.sampled_from(["d1", "d2", "d3", "d99", "", "mallory", "d1/../d2", "*", "x" * 65, "x" * 5000, "d１", "\x00"])
ODD = st.sampled_from([None, True, False, b"\x00\xff", [], {}, [1.0], [1.0, 2.0, 3.0], {"a": 1}, [[]], "nan", "1e9"])
HOSTILE = st.one_of(FLOATS, INTS, NAMES, ODD)


@st.composite
def mutated(draw: st.DrawFn, base: dict) -> dict:
    """``base`` (a message as builtins) with a few fields, nested ones included, replaced,
    removed or added."""
    out = msgspec.convert(base, dict)  # a deep enough copy: nested dicts are rebuilt below
    for _ in range(draw(st.integers(1, 3))):
        target: Any = out
        at: Any = draw(st.sampled_from(sorted(out)))
        # into a nested struct, or one number of a position or velocity, now and then
        while isinstance(target[at], (dict, list)) and target[at] and draw(st.booleans()):
            inner = target[at] = type(target[at])(target[at])
            target, at = inner, draw(st.sampled_from(sorted(inner) if isinstance(inner, dict) else range(len(inner))))
        action = draw(st.sampled_from(["replace"] * 6 + ["remove", "add"]))
        if action == "replace" or isinstance(target, list):
            target[at] = draw(HOSTILE)
        elif action == "remove":
            del target[at]
        else:
            target[draw(NAMES)] = draw(HOSTILE)
    return out


@st.composite
def payloads(draw: st.DrawFn, kind: Kind, now: float) -> bytes:
    _, message = valid(CFG, kind, now)
    base = msgspec.to_builtins(message, builtin_types=(bytes,))  # tile data stays bytes
    body = base if draw(st.integers(0, 4)) == 0 else draw(mutated(base))
    try:
        raw = msgspec.msgpack.encode(body)
    except (OverflowError, TypeError):  # a value msgpack cannot carry: send the valid one instead
        raw = encode(message)
    damage = draw(st.sampled_from(["none"] * 6 + ["truncate", "flip", "append", "oversize", "bomb", "random"]))
    if damage == "truncate" and raw:
        raw = raw[: draw(st.integers(0, len(raw) - 1))]
    elif damage == "flip" and raw:
        k = draw(st.integers(0, len(raw) - 1))
        raw = raw[:k] + bytes([raw[k] ^ draw(st.integers(1, 255))]) + raw[k + 1 :]
    elif damage == "append":
        raw += draw(st.sampled_from([b"\x00", b"\xc1", b"\x92\x01\x02", bytes(range(256))]))
    elif damage == "oversize":
        raw = msgspec.msgpack.encode(base | {"pad": "x" * draw(st.sampled_from([5000, 70_000, 1_000_000]))})
    elif damage == "bomb" and kind in (Kind.TILE, Kind.SNAPSHOT):
        # data that inflates far past the block
        raw = msgspec.msgpack.encode(base | {"data": draw(st.sampled_from(BOMBS))})
    elif damage == "random":
        raw = np.random.default_rng(draw(st.integers(0, 2**32 - 1))).bytes(draw(st.integers(0, 600)))
    return raw


def keys_for(kind: Kind) -> st.SearchStrategy[str]:
    """The message's own key mostly; else another kind's, drone's or mission's, or garbage."""
    own = valid(CFG, kind, 0.0)[0]
    others = [
        KEYS.state("d2", (0, 0)), KEYS.state("d99", (2, 2)), KEYS.state("d1", (9999, 0)), KEYS.detection("d1"), KEYS.ack("d3"),
        KEYS.custody("other"),
        KEYS.command("pause"), KEYS.command("set_gamma"), KEYS.tile(0, 0), KEYS.tile(999, 999), KEYS.globals,
        KEYS.rota, KEYS.snapshot, Keys("other").state("d1", (2, 2)), "", "pss", f"{KEYS.prefix}phi/tile/²/0",
        f"{KEYS.prefix}phi/tile/{'9' * 5000}/0", f"{KEYS.prefix}phi/tile/١/0", f"{KEYS.prefix}drone/d1/state/x",
        f"{KEYS.prefix}drone/d1/state",
        KEYS.partial(0), KEYS.partial(7), f"{KEYS.prefix}shard/x/partial",
    ]
    return st.sampled_from([own] * len(others) + others)


def _floats(value: Any) -> list[float]:
    if isinstance(value, float):
        return [value]
    if isinstance(value, msgspec.Struct):
        return [x for name in value.__struct_fields__ for x in _floats(getattr(value, name))]
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _floats(v)]
    if isinstance(value, dict):
        return [x for v in value.values() for x in _floats(v)]
    return []


def believable(kind: Kind, key: str, result: Message | PhiPatch, now: float) -> list[str]:
    """What is wrong with a message the validator accepted (nothing, for a sound validator)."""
    m = result.message if isinstance(result, PhiPatch) else result
    wrong = []
    expected = {Kind.STATE: DroneState, Kind.DETECTION: Detection, Kind.CUSTODY: Custody, Kind.COMMAND: Command,
                Kind.ACK: Ack, Kind.GLOBALS: Globals, Kind.ROTA: Rota, Kind.TILE: Tile, Kind.SNAPSHOT: Snapshot,
                Kind.PARTIAL: Partial}[kind]
    parsed = KEYS.parse(key)
    wrong += [f"a {type(m).__name__} on a {kind} key"] if type(m) is not expected else []
    wrong += [f"key {key!r} is not a {kind} key"] if parsed is None or parsed[0] is not kind else []
    wrong += [f"schema {m.v}"] if m.v != SCHEMA_VERSION else []
    wrong += [f"field {m.field!r}"] if m.field != FIELD.fingerprint() else []
    wrong += [f"numbers {_floats(m)}"] if not all(math.isfinite(x) for x in _floats(m)) else []
    wrong += [f"age {now - m.t:.3g} s"] if not -MAX_CLOCK_SKEW <= now - m.t <= MAX_AGE else []
    for pos in [getattr(m, "pos", None)]:
        if pos is not None and not FIELD.contains(np.asarray(pos), margin=-LIMITS.outside_slack):
            wrong.append(f"position {pos}")
    ids = [i for i in (getattr(m, name, None) for name in ("id", "drone", "sender", "holder", "heir")) if i is not None]
    ids += [*getattr(m, "take_off", ()), *getattr(m, "go_home", ())]
    if isinstance(m, Globals):
        roster, airborne, searching = LIMITS.roster, int.from_bytes(m.airborne, "little"), int.from_bytes(m.searching, "little")
        wrong += [f"roster {m.roster}"] if m.roster != roster.digest else []
        wrong += [f"bits {m.airborne!r} {m.searching!r}"] if {len(m.airborne), len(m.searching)} != {roster.size} else []
        wrong += [f"airborne {m.airborne!r} beyond the roster"] if airborne >> len(roster.ids) else []
        wrong += [f"searching {m.searching!r} not airborne"] if searching & ~airborne else []
        wrong += [f"n {m.n} of {m.airborne!r}"] if m.n != airborne.bit_count() else []
    wrong += [f"unlisted {sorted(set(ids) - LIMITS.drones)}"] if not LIMITS.drones.issuperset(ids) else []
    if parsed is not None and kind in (Kind.STATE, Kind.DETECTION, Kind.ACK):
        sender = m.id if kind is Kind.STATE else m.drone  # type: ignore[attr-defined]
        wrong += [f"{sender} on {key}"] if sender != parsed[1][0] else []
    if isinstance(m, DroneState):
        wrong += [f"speed {math.hypot(*m.vel):.3g}"] if math.hypot(*m.vel) > LIMITS.max_speed else []
        wrong += [f"commanded {math.hypot(*m.cmd):.3g}"] if math.hypot(*m.cmd) > LIMITS.max_speed else []
        wrong += [f"h_chg {m.cert.h_chg}"] if m.cert.h_chg is not None and m.cert.h_chg > LIMITS.E_max else []
        wrong += [f"E {m.E}"] if not 0.0 <= m.E <= LIMITS.E_max else []
        wrong += [f"seq {m.seq}"] if not 0 <= m.seq < 2**63 else []
    if isinstance(m, (Globals, Rota, Tile, Snapshot, Partial)):
        wrong += [f"epoch {m.epoch}"] if not 0 <= m.epoch < 2**63 else []
    if isinstance(m, Partial):
        area = FIELD.area
        wrong += [f"shard {m.shard} on {key}"] if parsed is None or str(m.shard) != parsed[1][0] else []
        wrong += [f"shard {m.shard} of {m.shards}"] if not m.shard < m.shards <= 64 else []
        band_ok = 0.0 < m.area <= area * (1 + 1e-9) and 0.0 <= m.phi_total <= m.area * (1 + 1e-9)
        wrong += [f"|Q_k| {m.area}, ∫φ {m.phi_total}"] if not band_ok else []
        wrong += [f"J {m.J}"] if not -LIMITS.J <= m.J <= 0.0 else []
    if isinstance(result, PhiPatch):
        phi = result.phi
        wrong += [f"φ of shape {phi.shape} on {result.window}"] if phi.shape != result.window.shape else []
        wrong += ["φ outside [0, 1]"] if not (np.isfinite(phi).all() and 0.0 <= phi.min() and phi.max() <= 1.0) else []
    return wrong


# --- the wire


@pytest.mark.parametrize("kind", list(Kind))
def test_every_wire_schema_hostile_or_not_is_accepted_sound_or_dropped_with_a_reason(kind: Kind) -> None:
    clock = Clock()
    made = clock.t  # every message is made now, and received at now + skew
    validator = Validator(KEYS, TILING, LIMITS, max_age=MAX_AGE, clock=clock)
    counts: Counter[str] = Counter()

    @FUZZ
    @given(key=keys_for(kind), payload=payloads(kind, made), skew=st.sampled_from([0.0, 0.0, 0.0, 0.3, -2.0, 30.0, -1e6]))
    def one(key: str, payload: bytes, skew: float) -> None:
        clock.t = made + skew  # the receiver's clock: a message from its past or its future
        result = validator.check(kind, key, payload)  # raises on a bug: nothing may escape
        if isinstance(result, Dropped):
            assert isinstance(result.reason, DropReason), result
            counts[result.reason.value] += 1
        else:
            assert not (wrong := believable(kind, key, result, clock())), f"accepted {key!r}: {wrong}"
            counts["accepted"] += 1

    one()
    print(f"\nfuzz {kind.value}: {dict(counts.most_common())}")
    assert counts["accepted"] > 0, "the generator never made a message the validator accepts"
    # the hostile mutations reach the deep checks, not only the decoder
    assert {DropReason.MALFORMED.value, DropReason.KEY.value, DropReason.SIZE.value} <= counts.keys()
    assert sum(counts.values()) - counts["accepted"] >= EXAMPLES // 2


# --- the autopilot's telemetry

ORIGIN = CFG.field.origin
TELEMETRY = TelemetryLimits(max_speed=LIMITS.max_speed, max_alt=LIMITS.max_alt, max_percent=100.0 * LIMITS.E_max / CFG.companion.E_full)
NO_FIX = "no_fix"  # 0°, 0°: ignored and not counted (an honest autopilot without GPS)
# MAVSDK's telemetry types hold floats (they convert None and "1.0" as they are built)
BAD = [math.nan, math.inf, -math.inf]
# degrees of latitude and longitude within ~100 m of the origin
NEAR = st.floats(min_value=-1e-3, max_value=1e-3)


def _position(lat: float, lon: float, amsl: float, rel: float) -> Position:
    return Position(latitude_deg=lat, longitude_deg=lon, absolute_altitude_m=amsl, relative_altitude_m=rel)


@st.composite
def honest_sample(draw: st.DrawFn) -> tuple[str, Any]:
    stream = draw(st.sampled_from(["position", "velocity", "battery", "landed", "armed", "mode"]))
    if stream == "position":
        rel = draw(st.floats(min_value=-1.0, max_value=5.0))
        return stream, _position(ORIGIN.lat + draw(NEAR), ORIGIN.lon + draw(NEAR), ORIGIN.alt + rel, rel)
    if stream == "velocity":
        speed = st.floats(min_value=-1.0, max_value=1.0)
        return stream, VelocityNed(north_m_s=draw(speed), east_m_s=draw(speed), down_m_s=draw(speed))
    if stream == "battery":
        return stream, Battery(id=0, remaining_percent=draw(st.floats(min_value=0.0, max_value=100.0)))
    return stream, draw(st.sampled_from({"landed": list(LandedState), "armed": [True, False], "mode": list(FlightMode)}[stream]))


@st.composite
def hostile_sample(draw: st.DrawFn) -> tuple[str, Any, str]:
    """One defect per sample, so that its reason is known: (stream, sample, the refusal expected)."""
    stream, good = draw(honest_sample())
    bad = draw(st.sampled_from(BAD))
    non_finite = Refusal.NON_FINITE.value
    if stream == "position":
        fields = dict(lat=good.latitude_deg, lon=good.longitude_deg, amsl=good.absolute_altitude_m, rel=good.relative_altitude_m)
        defect = draw(st.sampled_from(["lat", "lon", "amsl", "rel", "no_fix", "pole", "far", "high"]))
        if defect in fields:
            return stream, _position(**(fields | {defect: bad})), non_finite
        if defect == "no_fix":
            return stream, _position(**(fields | {"lat": 0.0, "lon": 0.0})), NO_FIX
        if defect == "pole":
            return stream, _position(**(fields | {"lat": draw(st.sampled_from([90.5, -1e9, 1e300]))})), Refusal.FAR.value
        if defect == "far":  # 0.5° off: some 50 km away
            return stream, _position(**(fields | {"lon": ORIGIN.lon + draw(st.sampled_from([0.5, -0.5, 179.0]))})), Refusal.FAR.value
        rel = draw(st.sampled_from([121.0, -500.0, 1e9]))
        return stream, _position(**(fields | {"rel": rel})), Refusal.ALTITUDE.value
    if stream == "velocity":
        axis = draw(st.sampled_from(["north_m_s", "east_m_s", "down_m_s"]))
        fields = dict(north_m_s=good.north_m_s, east_m_s=good.east_m_s, down_m_s=good.down_m_s)
        if draw(st.booleans()):
            return stream, VelocityNed(**(fields | {axis: bad})), non_finite
        return stream, VelocityNed(**(fields | {axis: draw(st.sampled_from([40.0, -1e6, 1e300]))})), Refusal.SPEED.value
    if stream == "battery":
        if draw(st.booleans()):
            return stream, Battery(id=0, remaining_percent=bad), non_finite
        return stream, Battery(id=0, remaining_percent=draw(st.sampled_from([-1.0, 111.0, 1e9, -1e300]))), Refusal.BATTERY.value
    return stream, draw(st.sampled_from([None, 7, -1, "IN_AIR", 1.5, b"\x01"])), Refusal.ENUM.value


def _same_state(a: VehicleState, b: VehicleState) -> bool:
    return all(
        np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True) if isinstance(getattr(a, f), (np.ndarray, float))
        else getattr(a, f) == getattr(b, f)
        for f in VehicleState.__slots__
    )


def test_hostile_telemetry_is_refused_counted_and_leaves_the_state_of_the_honest_samples() -> None:
    counts: Counter[str] = Counter()

    @FUZZ
    @given(st.lists(st.one_of(honest_sample().map(lambda s: (*s, None)), hostile_sample()), min_size=1, max_size=30))
    def one(samples: list[tuple[str, Any, str | None]]) -> None:
        tick = [0.0]
        clock = lambda: tick[0]
        everything, honest = (Intake(VehicleState(), ORIGIN, clock, TELEMETRY) for _ in range(2))
        expected: Counter[str] = Counter()
        for k, (stream, sample, refusal) in enumerate(samples):
            tick[0] = float(k)
            getattr(everything, stream)(sample)
            if refusal is None:
                getattr(honest, stream)(sample)
            elif refusal != NO_FIX:
                expected[f"telemetry_{refusal}"] += 1
            counts[refusal or "accepted"] += 1
            # what the companion reads (and so its QP, its setpoint and its state): as if the
            # hostile samples had never come
            assert _same_state(everything.state, honest.state), f"after {stream} {sample!r}"
            assert everything.per_reason() == dict(expected), f"after {stream} {sample!r}"
        s = everything.state
        for name in ("p", "vel", "alt", "battery_percent"):  # never a NaN or an absurd value it was sent
            value = np.asarray(getattr(s, name))
            assert np.isfinite(value).all() or (np.isnan(value).all() and name != "vel"), (name, value)
        assert np.hypot(*s.vel) <= TELEMETRY.max_speed and (math.isnan(s.alt) or abs(s.alt) <= TELEMETRY.max_alt)

    one()
    print(f"\nfuzz telemetry: {dict(counts.most_common())}")
    reasons = {r.value for r in Refusal}
    assert reasons <= counts.keys() and counts["accepted"] > 0 and counts[NO_FIX] > 0, counts
