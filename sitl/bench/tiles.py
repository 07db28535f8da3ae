"""``python -m gammawatch.sitl bench tiles``: what the tiles cost, codec by codec, and how many change.

The tiles are the ground station's largest output and its encoding a third of a shard's tick
at 1000 drones (``bench scale``). Two questions, on φ as a mission makes it (``bench ground``'s
team, flown long enough for φ to age):

* **Codecs side by side**, on the exact bytes the tile codec compresses (quantised, delta-coded,
  byte planes: ``gammawatch.protocol.codec``): zlib at levels 1, 3 (the codec's until schema 6),
  6 and 9, LZ4, and Zstandard at levels 1 (today's) and 3. For each, the bytes per tile and
  the time to encode and decode one, the medians of every tile of every tick, each codec in a
  pass of its own.
* **Changed tiles**: the share of the tiles a companion receives each tick (its local tiles at
  20 Hz) whose content changed beyond the quantisation step since the tick before, and the
  share of the full map's tiles that changed between two rounds of its round robin. A tile
  that did not change need not be sent again, but for the staleness rules.

The browser decodes tiles with its ``DecompressionStream`` (the dashboard), which reads deflate
(zlib) and nothing else: the dashboard gets its blocks in zlib (``codec.deflate_phi``).
"""

from __future__ import annotations

import argparse
import math
import zlib
from collections.abc import Callable
from pathlib import Path
from time import perf_counter

import numpy as np
import zstandard

from gammawatch.ground_station.integrator import DensityIntegrator
from gammawatch.protocol import Quant, Tiling
from gammawatch.protocol.codec import filtered_stack, quantised

from .ground import DT, FULL_MAP_RATE, TILE_CELLS, Case, Team
from .report import print_rows, write_json

CASES = (Case(4.0, 0.02, 3), Case(1000.0, 0.5, 200))  # the paper's scale; 1 km² at 0.5 m
WARMUP_S = 300.0  # s flown before measuring: unwatched φ ages to within a u16 step of 1 in about 100 s
TICKS = 20  # measured ticks of local tiles per case
QUANT = Quant.U16  # the deployment default (ground.tile_quant)

Codec = tuple[Callable[[bytes], bytes], Callable[[bytes, int], bytes]]


def _zlib(level: int) -> Codec:
    return (lambda b: zlib.compress(b, level)), (lambda d, n: zlib.decompress(d, bufsize=n))


def _zstd(level: int) -> Codec:
    c, d = zstandard.ZstdCompressor(level=level), zstandard.ZstdDecompressor()
    return c.compress, (lambda data, n: d.decompress(data, max_output_size=n))


def codecs() -> dict[str, Codec]:
    """Every codec measured; LZ4 (the ``bench`` extra) only when the benchmark runs, so that the
    other benchmarks start without it."""
    import lz4.block

    return {
        "zlib-1": _zlib(1), "zlib-3": _zlib(3), "zlib-6": _zlib(6), "zlib-9": _zlib(9),
        "lz4": ((lambda b: lz4.block.compress(b, store_size=False)),
                (lambda d, n: lz4.block.decompress(d, uncompressed_size=n))),
        "zstd-1": _zstd(1), "zstd-3": _zstd(3),
    }
TODAY = "zstd-1"  # gammawatch.protocol.codec; zlib-3 until SCHEMA_VERSION 6


class Mission:
    """φ of ``case`` under its team, the local tiles of every drone each tick."""

    def __init__(self, case: Case, seed: int = 7) -> None:
        self.case, self.team = case, Team(case, seed)
        self.integ = DensityIntegrator(case.field, case.search, 0.5, 0.0)
        self.tiling = Tiling(case.field, TILE_CELLS)
        self.radius = self.tiling.local_radius(case.search.R, margin=0.5 * case.search.R)

    def step(self) -> np.ndarray:
        p = self.team.fly()
        self.integ.advance(self.integ.t + DT)
        self.integ.cover(p)
        return p

    def quantised(self, tiles: list[tuple[int, int]]) -> dict[tuple[int, int], np.ndarray]:
        return {t: quantised(self.integ.phi_block(self.tiling.window(*t)), QUANT) for t in tiles}

    def filtered(self, tiles: list[tuple[int, int]]) -> list[bytes]:
        return [filtered_stack(self.integ.phi_block(self.tiling.window(*t))[None], QUANT)[0].tobytes() for t in tiles]


def measure(case: Case) -> dict:
    m = Mission(case)
    for _ in range(round(WARMUP_S / DT)):
        m.step()
    blocks: list[bytes] = []
    changed, sent = 0, 0
    before: dict[tuple[int, int], np.ndarray] = {}
    for _ in range(TICKS):
        tiles = sorted(m.tiling.near_any(m.step(), m.radius))
        now = m.quantised(tiles)
        sent += sum(t in before for t in tiles)
        changed += sum(t in before and not np.array_equal(now[t], before[t]) for t in tiles)
        before = now
        blocks += m.filtered(tiles)
    # the full map: every tile once a round (1 / FULL_MAP_RATE s), compared with the round before
    every = m.tiling.all()
    first = m.quantised(every)
    for _ in range(round(1.0 / FULL_MAP_RATE / DT)):
        m.step()
    second = m.quantised(every)
    full_changed = sum(not np.array_equal(first[t], second[t]) for t in every)
    measured = {name: _time(codec, blocks) for name, codec in codecs().items()}
    return {
        "field_m2": case.side**2, "res_m": case.res, "drones": case.drones, "tiles_measured": len(blocks),
        "raw_bytes": float(np.mean([len(b) for b in blocks])),
        "local_changed_share": changed / sent if sent else math.nan,
        "full_map_changed_share": full_changed / len(every),
        "codecs": measured,
    }


def _time(codec: Codec, blocks: list[bytes]) -> dict:
    """Median µs to encode and to decode one tile, mean bytes; the round trip checked."""
    compress, decompress = codec
    encode_us, decode_us, sizes = [], [], []
    for block in blocks:
        start = perf_counter()
        data = compress(block)
        mid = perf_counter()
        back = decompress(data, len(block))
        end = perf_counter()
        if back != block:
            raise AssertionError("a codec did not give its input back")
        encode_us.append(1e6 * (mid - start))
        decode_us.append(1e6 * (end - mid))
        sizes.append(len(data))
    return {"bytes": float(np.mean(sizes)), "encode_us": float(np.median(encode_us)), "decode_us": float(np.median(decode_us))}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, help="write the figures to this file")


def run(args: argparse.Namespace) -> int:
    runs = []
    for case in CASES:
        r = measure(case)
        runs.append(r)
        base = r["codecs"][TODAY]
        print_rows(
            f"{r['tiles_measured']} local tiles of {TILE_CELLS}² cells ({QUANT.value}, {r['raw_bytes']:.0f} B before "
            f"compression), {case.side**2:g} m² at {case.res:g} m, {case.drones} drones, after {WARMUP_S:g} s",
            ["codec", "bytes", "encode µs", "decode µs", "bytes ×", "encode ×", "decode ×"],
            [
                [name, f"{c['bytes']:.0f}", f"{c['encode_us']:.1f}", f"{c['decode_us']:.1f}",
                 f"{c['bytes'] / base['bytes']:.2f}", f"{c['encode_us'] / base['encode_us']:.2f}",
                 f"{c['decode_us'] / base['decode_us']:.2f}"]
                for name, c in r["codecs"].items()
            ],
        )
        print(
            f"changed beyond the quantisation step: {r['local_changed_share']:.1%} of the local tiles from one tick "
            f"to the next, {r['full_map_changed_share']:.1%} of the full map's between two rounds "
            f"({1 / FULL_MAP_RATE:g} s)\n"
        )
    print(f"ratios (×) against {TODAY}, today's codec, measured in the same run")
    if args.json:
        write_json(args.json, {"quant": QUANT.value, "today": TODAY, "runs": runs})
    return 0
