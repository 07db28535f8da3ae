"""``python -m gammawatch.sitl bench scale``: a ground station's tick in 1, 2 and 4 shards, 50 to 1000 drones on 1 km².

A load generator flies N drones (``bench ground``'s team: straight at 0.5 R/s, bouncing off
the edges) over 1 km² at 0.5 m cells (R = 15 m) and hands every shard what Zenoh would: each
drone's state, encoded, at 20 Hz. Each shard's tick is timed on its own, one after the other
in this process, as the shard processes would run it on machines of their own:

* every state it hears validated and ordered: states are keyed by region (docs/design.md §9),
  shard 0 hears every drone (its record, rota and breaches are the team's), each other shard
  the rows of regions near its band (``Region.heard_rows``); Zenoh's routing is not timed;
* φ advanced over its band and covered by the drones that reach into it, J and ∫φ of the band
  (``ground_station.shard``);
* its band's tiles near the drones, and its share of the full-map round robin, encoded.

The record, the dashboard and Zenoh's own cost are left out: they are shard 0's alone, or the
network's. A shard's tick must stay under the 50 ms of the 20 Hz rate; the slowest shard
bounds the tick. Last, the bytes one companion away from Q's edges receives per second (near
an edge there is less to hear): the local tiles of the drone nearest the field's centre at the
control rate, the states of the drones in the regions it hears (``companion.hearing``, averaged
over the drones whose hearing lies inside Q) at 20 Hz and the globals. On a fixed square kilometre, more drones are denser:
twenty times the drones within 2R of each, whose states the paper's rows need. So the smallest
fleet flies once more at the largest's density, on a field that much smaller, and the bytes'
growth is given at that density too: what the fleet's size alone costs a companion.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from time import perf_counter

import numpy as np

from gammawatch.ground_station.integrator import DensityIntegrator
from gammawatch.ground_station.publisher import tile_messages
from gammawatch.ground_station.shard import MAX_SHARDS, Region, Shard
from gammawatch.protocol import (
    Certificate,
    DroneState,
    FieldSpec,
    Fsm,
    Globals,
    Keys,
    Kind,
    Limits,
    Quant,
    SenderOrder,
    Tiling,
    Validator,
    encode,
    search_spec,
)
from gammawatch.protocol.messages import MAX_DRONES

from .ground import DT, FULL_MAP_RATE, LOCAL_RATE, TILE_CELLS, Case, Team
from .report import print_rows, write_json

SIDE, RES = 1000.0, 0.5  # 1 km² at 0.5 m cells
DRONES = (50, 200, 1000)
SHARDS = (1, 2, 4)
TICK_BUDGET_MS = 1e3 * DT  # 20 Hz


def _states(case: Case, keys: Keys, tiling: Tiling, p: np.ndarray, seq: int, t: float) -> list[tuple[str, bytes]]:
    """Every drone's state at ``p``, keyed (by its region) and encoded as its companion puts it."""
    field, spec = case.field.fingerprint(), search_spec(case.search)
    return [
        (tiling.state_key(keys, f"d{i}", (x, y)), encode(DroneState(
            field=field, t=t, id=f"d{i}", seq=seq, pos=(float(x), float(y)), alt=1.2, vel=(0.0, 0.0), E=3000.0,
            fsm=Fsm.AIRBORNE, delta=0, cert=Certificate(h_J_share=0.0), loop_period=DT, search=spec,
        )))
        for i, (x, y) in enumerate(p)
    ]


def _globals_bytes(case: Case, limits: Limits, t: float) -> int:
    """The globals every companion hears, as the station makes them, with the whole team airborne and searching."""
    f, roster = case.field, limits.roster
    return len(encode(Globals(
        field=f.fingerprint(), t=t, epoch=1, n=len(roster.ids), roster=roster.digest, airborne=roster.bits(roster.ids),
        phi_total=0.5 * f.area, area=f.area, J=-1.0, gamma=case.search.gamma, J_ub=-0.5,
        field_spec=FieldSpec(
            x_min=f.x_min, x_max=f.x_max, y_min=f.y_min, y_max=f.y_max, res=f.res, lat=0.0, lon=0.0, alt=0.0, hash=f.fingerprint(),
        ),
        search=search_spec(case.search), tile_cells=TILE_CELLS, paused=False, sum_xi=0.0, sum_a2=1.0,
        searching=roster.bits(roster.ids),
    )))


def _heard_bytes(tiling: Tiling, p: np.ndarray, sizes: list[int], hearing: float) -> float:
    """The state bytes of one tick a companion receives, averaged over the drones whose hearing
    lies inside Q: each hears the others in the regions within ``hearing`` of itself
    (``companion.hearing``). Over no such drone (a field narrower than the hearing), none."""
    in_region: dict[tuple[int, int], list[int]] = {}
    for i, q in enumerate(p):
        in_region.setdefault(tiling.region_of(q), []).append(i)
    f = tiling.field
    inside = np.all((p >= (f.x_min + hearing, f.y_min + hearing)) & (p <= (f.x_max - hearing, f.y_max - hearing)), axis=1)
    heard = [
        sum(sizes[j] for r in tiling.near(q, hearing) for j in in_region.get(r, ()) if j != i)
        for i, q in enumerate(p) if inside[i]
    ]
    return float(np.mean(heard)) if heard else 0.0


class ShardLoad:
    """One shard's tick against the load: validate the states, integrate its band, encode its tiles."""

    def __init__(self, case: Case, shard: Shard, tiling: Tiling, limits: Limits, keys: Keys) -> None:
        self.case, self.tiling, self.region = case, tiling, Region.of(shard, tiling)
        self.integ = DensityIntegrator(case.field, case.search, 0.5, 0.0, self.region.rows)
        self.clock = [0.0]
        self.validator = Validator(keys, tiling, limits, clock=lambda: self.clock[0])
        self.order = SenderOrder(rate=1.0 / DT, max_speed=limits.max_speed, restart_after=5.0)
        self.radius = tiling.local_radius(case.search.R, margin=0.5 * case.search.R)
        self.rows = None if shard.elected else set(self.region.heard_rows(self.radius))
        self.tiles = self.region.tiles()
        self.per_tick = math.ceil(len(self.tiles) * FULL_MAP_RATE / LOCAL_RATE)
        self.cursor = 0

    def hears(self, key: str) -> bool:
        """Whether a state's key is one this shard subscribes to: Zenoh's routing, not the shard's tick."""
        parsed = self.validator.keys.parse(key)
        return self.rows is None or (parsed is not None and int(parsed[1][2]) in self.rows)

    def tick(self, t: float, states: list[tuple[str, bytes]]) -> float:
        """One tick at ``t`` on the states it hears; its duration (ms)."""
        start = perf_counter()
        self.clock[0] = t
        positions = []
        for key, payload in states:
            m = self.validator.check(Kind.STATE, key, payload)
            if isinstance(m, DroneState) and self.order.check(m.id, m.seq, m.t, m.pos, t) is None:
                positions.append(m.pos)
        p = np.array(positions, dtype=float).reshape(-1, 2)
        self.integ.advance(t)
        self.integ.cover(self.region.reaching(p, self.case.search.R))
        self.integ.J(), self.integ.phi_total()
        near = sorted(tile for tile in self.tiling.near_any(p, self.radius) if self.region.owns(tile))
        share = [self.tiles[(self.cursor + i) % len(self.tiles)] for i in range(self.per_tick)]
        self.cursor = (self.cursor + self.per_tick) % len(self.tiles)
        for tile in tile_messages(self.integ, self.tiling, near + share, 1, Quant.U16, self.region):
            encode(tile)
        return 1e3 * (perf_counter() - start)


def measure(drones: int, shards: int, steps: int, warmup: int, side: float = SIDE) -> dict:
    case = Case(side, RES, drones)
    tiling, keys = Tiling(case.field, TILE_CELLS), Keys("scale")
    limits = Limits.of(case.search, case.field.area, drones=[f"d{i}" for i in range(drones)], max_speed=2.0 * case.search.R, E_max=4000.0)
    loads = [ShardLoad(case, Shard(k, shards), tiling, limits, keys) for k in range(shards)]
    team = Team(case, seed=7)
    centre = np.array([0.5 * side, 0.5 * side])
    times: list[list[float]] = [[] for _ in loads]
    companion, heard = [], []
    hearing = 2.0 * case.search.R + 0.5 * case.search.R  # companion.hearing: 2R and a margin of travel
    for k in range(warmup + steps):
        t = (k + 1) * DT
        p = team.fly().copy()
        states = _states(case, keys, tiling, p, k + 1, t)
        for load, out in zip(loads, times, strict=True):
            ms = load.tick(t, [(key, payload) for key, payload in states if load.hears(key)])
            if k >= warmup:
                out.append(ms)
        if k >= warmup:
            middle = p[int(np.argmin(np.linalg.norm(p - centre, axis=1)))]
            mine = [m for load in loads for m in tile_messages(
                load.integ, tiling, [tile for tile in tiling.near(middle, loads[0].radius) if load.region.owns(tile)],
                1, Quant.U16, load.region)]
            companion.append(sum(len(encode(m)) for m in mine))
            heard.append(_heard_bytes(tiling, p, [len(payload) for _, payload in states], hearing))
    state_bytes_s = float(np.mean(heard)) / DT
    bytes_s = float(np.mean(companion)) * (LOCAL_RATE + FULL_MAP_RATE) + state_bytes_s + _globals_bytes(case, limits, t) / DT
    per_shard = [{"median_tick_ms": float(np.median(x)), "p99_tick_ms": float(np.percentile(x, 99))} for x in times]
    return {
        "drones": drones, "shards": shards, "side_m": side,
        "median_tick_ms": max(s["median_tick_ms"] for s in per_shard),
        "p99_tick_ms": max(s["p99_tick_ms"] for s in per_shard),
        "per_shard": per_shard,
        "bytes_per_companion_s": bytes_s,
        "state_bytes_per_companion_s": state_bytes_s,
    }


def density_side(drones: int, like: int) -> float:
    """The side (m) of a field on which ``drones`` fly as densely as ``like`` on ``SIDE`` × ``SIDE``,
    rounded up to whole tiles: a field must be a whole number of them."""
    tile = TILE_CELLS * RES
    return tile * math.ceil(SIDE * math.sqrt(drones / like) / tile)


def _count(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: a whole number in ``[low, high]``, refused with the bounds otherwise."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is not in [{low}, {high}]")
        return value
    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, help="write the figures to this file")
    parser.add_argument("--steps", type=int, default=40, help="timed ticks per run (default 40)")
    parser.add_argument("--drones", type=_count(1, MAX_DRONES), nargs="+", default=list(DRONES), help="team sizes (default 50 200 1000)")
    parser.add_argument(
        "--shards", type=_count(1, MAX_SHARDS), nargs="+", default=list(SHARDS),
        help="shard counts (default 1 2 4; the bytes' growth is the first's)",
    )


def run(args: argparse.Namespace) -> int:
    runs = []
    for n in args.drones:
        for s in args.shards:
            runs.append(measure(n, s, args.steps, warmup=5))
            r = runs[-1]
            print(f"  {n} drones, {s} shard(s): slowest shard {r['median_tick_ms']:.1f} ms median, {r['p99_tick_ms']:.1f} p99", flush=True)
    print_rows(
        f"ground-station tick per shard ({SIDE**2 / 1e6:g} km² at {RES:g} m, R = {Case(SIDE, RES, 1).search.R:g} m, "
        f"budget {TICK_BUDGET_MS:.0f} ms at 20 Hz; each shard timed alone)",
        ["drones", "shards", "median ms", "p99 ms", "each shard's p99 ms", "holds 20 Hz", "companion kB/s", "of it states"],
        [
            [str(r["drones"]), str(r["shards"]), f"{r['median_tick_ms']:.1f}", f"{r['p99_tick_ms']:.1f}",
             " ".join(f"{s['p99_tick_ms']:.0f}" for s in r["per_shard"]), "yes" if r["p99_tick_ms"] <= TICK_BUDGET_MS else "no",
             f"{r['bytes_per_companion_s'] / 1e3:,.0f}", f"{r['state_bytes_per_companion_s'] / 1e3:,.0f}"]
            for r in runs
        ],
    )
    figures: dict = {"runs": runs}
    sizes = sorted({r["drones"] for r in runs})
    if len(sizes) > 1:
        by = {r["drones"]: r["bytes_per_companion_s"] for r in runs if r["shards"] == args.shards[0]}
        figures["bytes_growth_50_to_1000" if sizes[0] == 50 and sizes[-1] == 1000 else "bytes_growth"] = by[sizes[-1]] / by[sizes[0]]
        print(f"\nbytes per companion grow {by[sizes[-1]] / by[sizes[0]]:.1f}× from {sizes[0]} to {sizes[-1]} drones (target ≤ 1.2×)")
        side = density_side(sizes[0], sizes[-1])
        dense = measure(sizes[0], args.shards[0], args.steps, warmup=5, side=side)
        growth = by[sizes[-1]] / dense["bytes_per_companion_s"]
        figures |= {"at_constant_density": dense, "bytes_growth_at_constant_density": growth}
        print(
            f"at the density of {sizes[-1]} drones on {SIDE**2 / 1e6:g} km² ({sizes[0]} drones on {side:g} m × {side:g} m): "
            f"{dense['bytes_per_companion_s'] / 1e3:,.0f} kB/s a companion, of it states "
            f"{dense['state_bytes_per_companion_s'] / 1e3:,.0f}; the {sizes[-1]} drones' bytes are {growth:.2f}× that"
        )
    if args.json:
        write_json(args.json, figures)
    return 0
