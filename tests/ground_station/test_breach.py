"""A drone outside Q is still seen (issue 10): believed up to field.outside_slack, counted as a
breach by the station, avoided by the others, and brought back by its own fence rows."""

from __future__ import annotations

import asyncio
import contextlib
import math
import sqlite3
import time
from collections.abc import AsyncIterator

import msgspec
import numpy as np
import pytest

from gammawatch.cells import cell_integrals
from gammawatch.field import Field
from gammawatch.ground_station.breaches import Breaches, distance_outside
from gammawatch.ground_station.integrator import DensityIntegrator
from gammawatch.ground_station.service import GroundStation
from gammawatch.params import SearchParams
from gammawatch.protocol import DroneState, Fsm, Keys, Kind, encode
from gammawatch.sitl.demo import demo_deployment
from gammawatch.sitl.inprocess import flying_world
from gammawatch.sitl.mission_figures import figures_from_record, status_line
from helpers.states import Clock, drone_state

FIELD = Field(-1.65, 1.65, -1.3, 1.3, 0.02)
_decode = msgspec.msgpack.Decoder(DroneState).decode


# --- the counters


def test_distance_outside_is_the_distance_to_the_rectangle() -> None:
    assert distance_outside(FIELD, (0.0, 0.0)) == 0.0
    assert distance_outside(FIELD, (1.65, -1.3)) == 0.0  # on the corner: inside
    assert distance_outside(FIELD, (1.95, 0.2)) == pytest.approx(0.3)
    assert distance_outside(FIELD, (-1.95, -1.7)) == pytest.approx(0.5)  # past a corner: 0.3, 0.4


def test_a_breach_is_counted_once_with_its_time_and_largest_distance() -> None:
    b = Breaches(FIELD, settle_s=0.5)
    said = []
    # inside, then out to 0.3 m and back along x at 20 Hz, flickering once on the way back
    xs = [1.5] * 5 + [1.7, 1.85, 1.95, 1.9, 1.8, 1.7, 1.6, 1.66, 1.6] + [1.5] * 20
    for k, x in enumerate(xs):
        if (event := b.state("d1", (x, 0.0), 0.05 * k)) is not None:
            said.append(event)
    assert [e.back is None for e in said] == [True, False]  # one start, one end: the flicker is the same breach
    start, end = said
    assert start.t == pytest.approx(0.25) and start.outside_m == pytest.approx(0.05)
    assert end.largest_m == pytest.approx(0.3) and end.back == pytest.approx(0.05 * 13)
    assert end.duration == pytest.approx(0.05 * 13 - 0.25)
    assert b.counts() == {"d1": 1}
    # outside: the six states from x = 1.7 to 1.7, and the one at 1.66, each until the next state
    assert b.seconds()["d1"] == pytest.approx(0.05 * 7)
    assert b.largest() == {"d1": pytest.approx(0.3)}
    # a second excursion is a second breach
    assert b.state("d1", (1.7, 0.0), 10.0) is not None and b.counts() == {"d1": 1 + 1}


# --- φ, the cells and the covering set with a drone outside


def test_the_integrator_covers_and_scores_a_drone_outside() -> None:
    """0.3 m past the east side its footprint still covers the cells of Q within R, and J counts them."""
    search = SearchParams(R=0.6)
    p = np.array([[FIELD.x_max + 0.3, 0.1]])
    integ = DensityIntegrator(FIELD, search, 1.0, 0.0)
    integ.cover(p)
    integ.advance(1.0)
    phi = integ.phi()
    x, y = np.meshgrid(FIELD.xs(), FIELD.ys())
    under = (x - p[0, 0]) ** 2 + (y - p[0, 1]) ** 2 <= search.R**2
    assert under.any() and np.allclose(phi[under], math.exp(-search.rates.decay))
    assert np.allclose(phi[~under], 1.0)
    assert integ.J() > DensityIntegrator(FIELD, search, 1.0, 0.0).J()  # the watched cells lift J
    # a drone past every cell of Q within R covers nothing and breaks nothing
    integ.cover(np.array([[FIELD.x_max + 0.7, 0.0]]))
    assert integ.n_covered == 0


def test_the_cell_of_a_drone_outside_is_the_part_of_its_disk_inside_Q() -> None:
    R, out = 0.6, 0.3  # the disk reaches R − out into Q: a circular segment
    p = np.array([FIELD.x_max + out, 0.0])
    w = FIELD.window(p, R)
    cell = cell_integrals(FIELD, w, np.ones(FIELD.shape)[w.slices], p, np.zeros((0, 2)), R)
    segment = R**2 * math.acos(out / R) - out * math.sqrt(R**2 - out**2)
    assert cell.area == pytest.approx(segment, rel=0.03)
    assert cell.first[0] < 0.0 and abs(cell.first[1]) < 1e-3  # its mass lies west of it, towards Q
    assert len(cell.arc_normals) and np.all(cell.arc_normals[:, 0] <= -out / R + 1e-9)  # the arc inside Q


# --- the station, in-process


def test_the_station_counts_records_and_shows_a_breach_and_keeps_the_drone(tmp_path) -> None:
    cfg = demo_deployment(2, tmp_path, 1.0)
    clock = Clock()
    gs = GroundStation(cfg, clock=clock)
    keys = Keys(cfg.mission)
    x_max, dt = cfg.field.x_max, 0.05
    # d1 flies east out of Q to 0.3 m past its side and back, d2 stays put; through the validator
    out = [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.25, 0.2, 0.15, 0.1, 0.05]
    path = [x_max - d for d in (0.2, 0.15, 0.1, 0.05)] + [x_max + d for d in out] + [x_max - 0.05 * k for k in range(1, 7)]
    path += [x_max - 0.3] * 15
    first_out, first_back = 4, 4 + len(out)
    seen_outside = []
    for seq, x in enumerate(path, start=1):
        for drone, pos in (("d1", (x, 0.0)), ("d2", (-1.0, 0.0))):
            state = drone_state(cfg, clock, id=drone, seq=seq, pos=pos)
            accepted = gs.inbox.receive(Kind.STATE, gs.tiling.state_key(keys, drone, pos), encode(state))
            assert isinstance(accepted, DroneState) and gs.on_state(accepted) is None
        g = gs.step(clock())
        gs._flush()
        assert cfg.limits().roster.members(g.airborne) == ["d1", "d2"]  # never dropped from the covering set
        if x > x_max:
            seen_outside.append(g.outside["d1"])
            assert np.allclose(gs.positions[0], (x, 0.0))  # it covers ground from where it is
            if x == x_max + 0.3:
                assert status_line(cfg).endswith("| outside Q: d1 0.30 m; breaches d1 1")
        else:
            assert g.outside == {}
        clock.t += dt
    assert max(seen_outside) == pytest.approx(0.3) and len(seen_outside) == len(out)
    assert gs.breaches.counts() == {"d1": 1}
    assert gs.breaches.largest() == {"d1": pytest.approx(0.3)}
    assert gs.breaches.seconds() == {"d1": pytest.approx(dt * len(out))}
    assert gs.inbox.counter.as_dict().get("outside", 0) == 0  # within the slack: believed
    assert status_line(cfg).endswith("| breaches d1 1")  # back in: only the count is left
    # beyond the slack it is refused, and named
    far = drone_state(cfg, clock, id="d1", seq=len(path) + 1, pos=(x_max + cfg.field.outside_slack + 0.1, 0.0))
    assert gs.inbox.receive(Kind.STATE, gs.tiling.state_key(keys, "d1", far.pos), encode(far)) is None
    assert gs.inbox.counter.as_dict()["outside"] == 1
    gs.record_counts()
    gs.record.close()

    db = sqlite3.connect(cfg.ground.record_path)
    db.row_factory = sqlite3.Row
    rows = db.execute("SELECT * FROM breach ORDER BY rowid").fetchall()
    assert [(r["drone"], r["kind"], r["count"]) for r in rows] == [("d1", "out", 1), ("d1", "in", 1)]
    assert rows[0]["outside_m"] == pytest.approx(0.05) and rows[0]["x"] == pytest.approx(x_max + 0.05)
    assert rows[1]["outside_m"] == pytest.approx(0.3) and rows[1]["x"] == pytest.approx(x_max - 0.05)
    assert rows[1]["seconds"] == pytest.approx(dt * (first_back - first_out))  # first state out to first back
    events = {r["kind"]: r["text"] for r in db.execute("SELECT kind, text FROM event")}
    assert "d1" in events["outside"]  # the state beyond the slack, named
    assert '"breaches": {"d1": 1}' in events["counts"]
    db.close()

    figures = figures_from_record(cfg, 10.0)
    assert figures["breaches"] == 1 and figures["breaches_per_drone"] == {"d1": 1}
    assert figures["max_outside_m"] == pytest.approx(0.3)
    assert figures["time_outside_field_s"] == pytest.approx(dt * len(out), abs=1e-3)


# --- a whole mission: a gust carries a drone 0.3 m out of Q


OUT = 0.3  # m past the side
# the gust leaves it this far west (or east) of its neighbour, and 0.6-0.8 m south: within
# hypot(0.5, 0.8) = 0.94 m of it, inside the 2R - 0.1 = 1.1 m the avoidance samples ask for
ASIDE = 0.5
# the neighbour between these two distances from the south side: on its way back in, d1 crosses
# the side at least hypot(ASIDE, 0.3) = 0.58 m from it, beyond d_avd (0.5 m)
NEIGHBOUR_SOUTH = (0.3, 0.5)
GUST_SPEED = 1.5  # m/s: under ground.max_speed, so that every state on the way is believed
MIN_SAMPLES = 5  # of d1 outside, and of its neighbour within range and avoiding it: none would pass vacuously
BACK_WITHIN = 6.0  # s: 0.3 m at the fence rows' 0.15 m/s is 2 s, then the vehicle's lag and the loop's


def _truth(world, k: int) -> np.ndarray:
    return np.array(world.server.vehicles[k].dynamics.position[:2])


async def _gust(world, k: int, target: np.ndarray) -> np.ndarray:
    """Carry vehicle ``k`` to ``target`` at ``GUST_SPEED``, its companion's commands
    notwithstanding; to within 1 cm of it. Returns where the gust left it: the vehicle flies on
    (back, at its companion's command) the moment the gust stops, by a loaded machine's
    scheduling 1 cm before the next read."""
    last = time.monotonic()
    while (gap := np.linalg.norm(d := target - (at := _truth(world, k)))) > 0.01:
        await asyncio.sleep(0.02)
        now = time.monotonic()
        step = min(1.0, GUST_SPEED * (now - last) / gap)  # however late the loop wakes, never faster
        world.server.push(k, tuple(step * d))
        last = now
    return at


@contextlib.asynccontextmanager
async def _held(world, k: int) -> AsyncIterator[np.ndarray]:
    """A wind that holds vehicle ``k`` where it is (its companion flies on, against it) for as long
    as the block runs; yields where. A neighbour left free searches on and flies off: a loaded CI
    run's gust took 1.97 s and three pushes in a row found it out of range. Held, it is a
    neighbour that does none of the avoiding, which leaves all of it to the drone outside Q."""
    anchor = _truth(world, k)

    async def hold() -> None:
        while True:
            world.server.push(k, tuple(anchor - _truth(world, k)))
            await asyncio.sleep(0.02)

    task = asyncio.create_task(hold())
    try:
        yield anchor
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


@pytest.mark.slow
@pytest.mark.timeout(420)
async def test_a_drone_pushed_out_of_Q_is_still_avoided_counted_and_flies_back(tmp_path) -> None:
    """Issue 10's must-show, on the built-in vehicles in real time.

    The push is a gust (1.5 m/s for about 0.75 s), not a jump: a state that leaps a metre is
    refused by every receiver's ``SenderOrder`` as implausible until the leap could have been
    flown (about 0.3 s here, docs/design.md §10), which is that rule working, not this one.
    Measured on an idle machine: back inside 2.6 s after the gust, the pair 0.82 m apart at
    the closest (d_avd 0.5 m), one breach of 2.8 s and 0.30 m in the record.
    """
    async with flying_world(tmp_path, drones=3) as world:
        cfg, f = world.cfg, world.cfg.field.grid()
        ids = [d.id for d in cfg.drones]
        pushed, neighbour = 0, 1  # d1, out past the south side beside d2
        me, others = ids[pushed], [d for d in ids if d != ids[pushed]]
        cs = world.companions

        def searching() -> bool:
            return all(
                cs[d].state.fsm is Fsm.AIRBORNE and cs[d].last_step is not None
                and cs[d].globals is not None and cs[d].roster.has(cs[d].globals.searching, d)
                for d in ids
            )

        def beside_the_south_side() -> bool:
            return NEIGHBOUR_SOUTH[0] <= _truth(world, neighbour)[1] - f.y_min <= NEIGHBOUR_SOUTH[1]

        await world.until(lambda: searching() and beside_the_south_side(), 120, f"d2 searching {NEIGHBOUR_SOUTH} m from the south side")
        async with _held(world, neighbour) as there:
            aside = -ASIDE if there[0] - ASIDE > f.x_min else ASIDE  # west of it, unless that is out of Q too
            target = np.array([there[0] + aside, f.y_min - OUT])
            samples, closest, flown_back, gust, window = await _excursion(world, pushed, target)
        avoiding = [s[others[0], "avoids"] for s in samples if (others[0], "avoids") in s]
        apart = [s[others[0], "apart"] for s in samples if (others[0], "apart") in s]
        print(
            f"back in {flown_back:.2f} s after the gust ({gust:.2f} s), closest pair {closest:.3f} m; "
            f"{len(samples)} samples outside, {len(apart)} within 2R of {others[0]} ({min(apart, default=math.nan):.2f}–"
            f"{max(apart, default=math.nan):.2f} m)"
        )
        assert flown_back <= BACK_WITHIN
        # a sample every 0.05 s and a loaded loop's latency: 8 in a CI run whose drone flew back in 2 s
        assert len(samples) >= MIN_SAMPLES
        for d in others:  # every neighbour within range kept it while it was out
            assert all(s[d] for s in samples if d in s), (d, [s[d] for s in samples if d in s])
        assert all(s["station"] for s in samples[2:])  # the station's globals name it (a tick or two late)
        assert all(s["solved"] for s in samples)
        assert len(avoiding) >= MIN_SAMPLES and all(avoiding), avoiding
        assert closest >= cfg.controller.d_avd

    # the record: one breach, as far out as it was pushed, as long as it was out; its QP never failed
    db = sqlite3.connect(cfg.ground.record_path)
    db.row_factory = sqlite3.Row
    rows = db.execute("SELECT * FROM breach ORDER BY rowid").fetchall()
    states = [
        _decode(r["payload"])
        for r in db.execute("SELECT payload FROM drone_state WHERE drone = ? ORDER BY rowid", (me,))
    ]
    db.close()
    assert [(r["drone"], r["kind"], r["count"]) for r in rows] == [(me, "out", 1), (me, "in", 1)]
    end = rows[1]
    assert OUT - 0.05 <= end["outside_m"] <= OUT + 0.02  # the states' fix: MAVLink's 1e-7° (1 cm)
    # flown back by its own rows, every state: during a gust the vehicle is shoved at 1.5 m/s, and
    # a loaded run's QP found no velocity for 0.3 s while it was shoved within 0.52 m of a kept-clear point
    back = [s for s in states if distance_outside(f, s.pos) > 0.0 and window[0] <= s.t <= window[1]]
    assert back and all(s.cert.solver_ok for s in back), [s.cert.solver for s in back if not s.cert.solver_ok]
    figures = figures_from_record(cfg, 0.0)
    assert figures["breaches"] == 1 and figures["breaches_per_drone"] == {me: 1}
    assert figures["max_outside_m"] == pytest.approx(end["outside_m"], abs=1e-4)
    print(
        f"breach: {end['seconds']:.2f} s, at most {end['outside_m']:.3f} m out; "
        f"figures: {figures['time_outside_field_s']} s outside"
    )


async def _excursion(
    world, pushed: int, target: np.ndarray,
) -> tuple[list[dict], float, float, float, tuple[float, float]]:
    """One gust of vehicle ``pushed`` to ``target`` outside Q, and what is sampled until it is back
    inside: the samples taken while it is out, the closest pair, the seconds it took back after
    the gust, the gust's own seconds, and (wall time, the states' clock) when the gust ended and
    it was back."""
    cfg, f = world.cfg, world.cfg.field.grid()
    ids = [d.id for d in cfg.drones]
    me, others = ids[pushed], [d for d in ids if d != ids[pushed]]
    cs = world.companions

    pushed_at = time.monotonic()
    left_at = await _gust(world, pushed, target)
    out_at, out_wall = time.monotonic(), time.time()
    assert distance_outside(f, tuple(left_at)) == pytest.approx(OUT, abs=0.01)
    closest, back, samples = math.inf, None, []
    while back is None or time.monotonic() - back < 1.0:
        now = time.monotonic()
        assert now - out_at < BACK_WITHIN + 1.0, f"{me} still {distance_outside(f, tuple(_truth(world, pushed))):.2f} m out"
        truth = {d: _truth(world, k) for k, d in enumerate(ids)}
        closest = min(closest, *(np.linalg.norm(truth[a] - truth[b]) for a in ids for b in ids if a < b))
        if back is None and f.contains(truth[me]):
            back, back_wall = now, time.time()
        elif back is None:
            # while it is outside: in every neighbour's table, within 2R in its avoidance rows,
            # in the station's globals, and its own QP solves
            sample: dict = {"out": distance_outside(f, tuple(truth[me]))}
            for d in others:
                if np.linalg.norm(truth[d] - truth[me]) <= 2 * cfg.search.R:
                    # within the paper's range it hears the region d1 is in (docs/design.md §9)
                    sample[d] = me in cs[d].neighbours.near(truth[me], now).ids
                if np.linalg.norm(truth[d] - truth[me]) < 2 * cfg.search.R - 0.1:
                    # within 2R both ways: in each other's avoidance rows, and the rows hold
                    theirs, mine = cs[d].last_step, cs[me].last_step
                    sample[d, "avoids"] = (
                        me in cs[d].neighbours.near(truth[d], now).ids
                        and d in cs[me].neighbours.near(truth[me], now).ids
                        and all(
                            step is not None and step.certificate.h_avd is not None and step.certificate.h_avd > 0
                            for step in (theirs, mine)
                        )
                    )
                    sample[d, "apart"] = float(np.linalg.norm(truth[d] - truth[me]))
            g = cs[others[0]].globals
            sample["station"] = g is not None and me in g.outside
            step = cs[me].last_step
            sample["solved"] = step is not None and step.certificate.solver_ok
            samples.append(sample)
        await asyncio.sleep(0.05)
    return samples, closest, back - out_at, out_at - pushed_at, (out_wall, back_wall)
