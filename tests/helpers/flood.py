"""Generated hostile messages for every key the companions and the ground station subscribe to.

Each payload is one of ``helpers.wire``'s valid messages with one defect (NaN, a stale or future
clock, another field, another schema, a counter beyond int63, bytes that are not msgpack, a
truncated or oversized payload, the wrong sender, an unlisted drone), so that every one of them
must be dropped; ``check`` proves it against a local ``Validator`` before anything is sent.
"""

from __future__ import annotations

import math
from collections import Counter

import msgspec
import numpy as np

from gammawatch.config import Deployment
from gammawatch.protocol import Dropped, Keys, Kind, Tiling, Validator

from .wire import valid

DEFECTS = ("nan", "stale", "future", "field", "schema", "huge", "not_msgpack", "truncated", "oversized", "sender")


def flooded_keys(cfg: Deployment, positions: list[np.ndarray]) -> list[tuple[Kind, str]]:
    """Every key a companion or the station subscribes to: each drone's state (in the region of
    its position among ``positions``, in turn) and an unlisted one's, a detection, a custody, an
    ack, three commands, globals, the rota, and the φ tiles around ``positions`` (those the
    companions follow)."""
    keys, tiling = Keys(cfg.mission), Tiling(cfg.field.grid(), cfg.ground.tile_cells)
    tiles = sorted({t for p in positions for t in tiling.near(p, 0.1)})
    regions = [tiling.region_of(p) for p in positions]
    return [
        *((Kind.STATE, keys.state(d.id, regions[i % len(regions)])) for i, d in enumerate(cfg.drones)),
        (Kind.STATE, keys.state("d99", regions[0])),
        (Kind.DETECTION, keys.detection("d2")), (Kind.CUSTODY, keys.custody("car")), (Kind.ACK, keys.ack("d1")),
        (Kind.COMMAND, keys.command("land")), (Kind.COMMAND, keys.command("pause")), (Kind.COMMAND, keys.command("set_gamma")),
        (Kind.GLOBALS, keys.globals), (Kind.ROTA, keys.rota),
        *((Kind.TILE, keys.tile(tx, ty)) for tx, ty in tiles),
    ]


def _on_key(cfg: Deployment, kind: Kind, key: str) -> dict:
    """The valid message of ``kind`` as builtins, speaking for the drone or tile ``key`` names."""
    message = msgspec.to_builtins(valid(cfg, kind, 0.0)[1], builtin_types=(bytes,))
    parsed = Keys(cfg.mission).parse(key)
    assert parsed is not None, key
    tiling = Tiling(cfg.field.grid(), cfg.ground.tile_cells)
    if kind is Kind.STATE:  # the drone the key names, in the middle of the key's region
        drone, tx, ty = parsed[1]
        w, f = tiling.window(int(tx), int(ty)), tiling.field
        message |= {"id": drone, "pos": [f.x_min + 0.5 * (w.ix0 + w.ix1) * f.res, f.y_min + 0.5 * (w.iy0 + w.iy1) * f.res]}
    elif kind is Kind.TILE:
        tx, ty = (int(a) for a in parsed[1])
        w = tiling.window(tx, ty)
        message |= {"tx": tx, "ty": ty, "ix0": w.ix0, "iy0": w.iy0, "nx": w.shape[1], "ny": w.shape[0]}
    return message


class Flood:
    """The hostile payloads for ``keys``, made afresh each round at the time it is sent (so that
    a defect other than the clock's is what drops it), the defects in turn."""

    def __init__(self, cfg: Deployment, keys: list[tuple[Kind, str]], seed: int) -> None:
        self.keys = keys
        self._bases = [_on_key(cfg, kind, key) for kind, key in keys]
        self._rng = np.random.default_rng(seed)
        # refused on its size before anything is read: made once, not 70 kB encoded every round
        self._oversized = [msgspec.msgpack.encode(base | {"pad": "x" * 70_000}) for base in self._bases]

    def round(self, k: int, now: float) -> list[tuple[Kind, str, bytes]]:
        defect = DEFECTS[k % len(DEFECTS)]
        if defect == "oversized":
            return [(kind, key, raw) for (kind, key), raw in zip(self.keys, self._oversized, strict=True)]
        return [(kind, key, self._hostile(base, now, defect)) for (kind, key), base in zip(self.keys, self._bases, strict=True)]

    def _hostile(self, base: dict, now: float, defect: str) -> bytes:
        m = base | {"t": now}
        counter = "seq" if "seq" in m else "epoch" if "epoch" in m else "v"
        match defect:
            case "nan":
                m["t"] = math.nan
            case "stale":
                m["t"] = now - 30.0
            case "future":
                m["t"] = now + 30.0
            case "field":
                m["field"] = "0123456789abcdef"
            case "schema":
                m["v"] = 1
            case "huge":
                m[counter] = 2**64 - 1
            case "not_msgpack":
                return b"\xc1" + self._rng.bytes(int(self._rng.integers(0, 64)))
            case "truncated":
                raw = msgspec.msgpack.encode(m)
                return raw[: int(self._rng.integers(1, len(raw)))]
            case "sender":
                named = [name for name in ("id", "drone", "sender") if name in m]
                m |= dict.fromkeys(named, "mallory") if named else {"t": now - 30.0}
        return msgspec.msgpack.encode(m)


def check(cfg: Deployment, messages: list[tuple[Kind, str, bytes]], now: float) -> Counter[str]:
    """The drop reason each payload gets from a validator of ``cfg`` at ``now``; none may pass."""
    validator = Validator(Keys(cfg.mission), Tiling(cfg.field.grid(), cfg.ground.tile_cells), cfg.limits(),
                          max_age=cfg.ground.max_age, clock=lambda: now)
    reasons: Counter[str] = Counter()
    for kind, key, payload in messages:
        result = validator.check(kind, key, payload)
        assert isinstance(result, Dropped), f"a flood message passes on {key}: {result}"
        reasons[result.reason.value] += 1
    return reasons


def main() -> None:
    """``python -m helpers.flood CONFIG ENDPOINT PER_KEY RATE X,Y … OUT``: flood from a process of
    its own (the vehicles of the test's process keep their thread), then write what it sent per
    key as JSON to OUT."""
    import json
    import sys
    import time
    from pathlib import Path

    from gammawatch.config import load
    from helpers.integrity_mission import outsider_session

    config, endpoint, per_key, rate, *points, out = sys.argv[1:]
    cfg = load(Path(config))
    keys = flooded_keys(cfg, [np.array([float(c) for c in p.split(",")]) for p in points])
    flood = Flood(cfg, keys, seed=13)
    session = outsider_session(endpoint)
    sent: Counter[str] = Counter()
    start, n = time.monotonic(), 0
    try:
        for k in range(int(per_key)):
            for _, key, payload in flood.round(k, time.time()):
                session.put(key, payload)
                sent[key] += 1
                n += 1
            time.sleep(max(0.0, start + n / float(rate) - time.monotonic()))
    finally:
        session.close()
    Path(out).write_text(json.dumps({"sent": sent, "seconds": time.monotonic() - start, "keys": [[k.value, key] for k, key in keys]}))


if __name__ == "__main__":
    main()
