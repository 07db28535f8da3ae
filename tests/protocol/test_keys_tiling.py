import math

import numpy as np
import pytest

from gammawatch.errors import ConfigError
from gammawatch.field import Field
from gammawatch.protocol import Keys, Kind, Tiling


def test_keys_build_and_parse():
    keys = Keys("lab")
    assert keys.state("d1", (2, 5)) == "pss/lab/drone/d1/state/2/5"
    assert keys.parse(keys.state("d1", (2, 5))) == (Kind.STATE, ("d1", "2", "5"))
    assert keys.parse("pss/lab/drone/d1/state") is None  # a state's key names its region
    assert keys.parse("pss/lab/drone/d1/state/-1/0") is None
    assert keys.parse(keys.tile(3, 12)) == (Kind.TILE, ("3", "12"))
    assert keys.parse(keys.globals) == (Kind.GLOBALS, ())
    assert keys.parse(keys.snapshot) == (Kind.SNAPSHOT, ())
    assert keys.parse(keys.custody("car")) == (Kind.CUSTODY, ("car",))
    assert keys.parse(keys.command("pause")) == (Kind.COMMAND, ("pause",))
    assert keys.parse("pss/other/globals") is None
    assert keys.parse("pss/lab/phi/tile/-1/2") is None
    with pytest.raises(ConfigError):
        keys.state("d1/*", (0, 0))
    with pytest.raises(ConfigError):
        Keys("a b")


def test_tiles_cover_the_window_a_companion_reads():
    field = Field(-2.0, 2.0, -1.0, 1.6, 0.02)  # 200 × 130 cells: a ragged last tile row
    tiling = Tiling(field, 32)
    assert tiling.shape == (5, 7)
    R = 0.6
    rng = np.random.default_rng(3)
    for p in rng.uniform([-2.3, -1.3], [2.3, 1.9], (40, 2)):
        held = np.zeros(field.shape, dtype=bool)
        for tx, ty in tiling.near(p, tiling.local_radius(R)):
            held[tiling.window(tx, ty).slices] = True
        # every cell centre within R, and every cell the arc samples look up (the nearest), is held
        xs, ys = field.xs(), field.ys()
        d = np.sqrt((ys[:, None] - p[1]) ** 2 + (xs[None, :] - p[0]) ** 2)
        needed = d <= R + math.sqrt(2) * field.res
        assert held[needed].all()


def test_local_tiles_do_not_grow_with_the_field():
    counts = []
    for side, res in ((4.0, 0.02), (1000.0, 0.02)):
        tiling = Tiling(Field(0.0, side, 0.0, side, res), 32)
        counts.append(len(tiling.keys_near(Keys("m"), np.array([1.3, 1.7]), tiling.local_radius(0.6))))
    assert counts[0] == counts[1] <= 9


def test_tiling_rejects_silly_sizes():
    with pytest.raises(ConfigError):
        Tiling(Field(0, 1, 0, 1, 0.1), 0)


def meeting(tiling: Tiling, p: np.ndarray, radius: float) -> set[tuple[int, int]]:
    """The tiles whose rectangle holds a point within ``radius`` of ``p``: each rectangle's
    nearest point to ``p``, clamped, tile by tile."""
    f, side = tiling.field, tiling.cells * tiling.field.res
    tiles = np.array(tiling.all())
    lo = np.array([f.x_min, f.y_min]) + tiles * side
    nearest = np.clip(p, lo, lo + side)
    return {(int(tx), int(ty)) for tx, ty in tiles[np.hypot(*(p - nearest).T) <= radius]}


def test_the_tiles_near_drones_are_those_whose_rectangle_meets_a_disk() -> None:
    """``Tiling.near_any`` in one pass for all drones, and ``near`` for one, against every tile
    tested on its own: drones inside, on tile edges, near and beyond the field's edges, radii
    below and above a tile."""
    rng = np.random.default_rng(3)
    for field, cells in ((Field(-1.65, 1.65, -1.3, 1.3, 0.02), 32), (Field(0.0, 1000.0, 0.0, 1000.0, 0.5), 32)):
        tiling = Tiling(field, cells)
        side = cells * field.res
        edges = np.array([[field.x_min + 3 * side, field.y_min + side], [field.x_min, field.y_max], [field.x_max + 0.4, field.y_min - 0.3]])
        for radius in (0.3 * side, 0.7, side, 2.5 * side):
            lo, hi = [field.x_min - 0.5, field.y_min - 0.5], [field.x_max + 0.5, field.y_max + 0.5]
            p = np.concatenate([rng.uniform(lo, hi, (30, 2)), edges])
            # a disk that touches a rectangle exactly may round either way: a nanometre either side decides
            inner = [meeting(tiling, q, radius - 1e-9) for q in p]
            outer = [meeting(tiling, q, radius + 1e-9) for q in p]
            assert set().union(*inner) <= tiling.near_any(p, radius) <= set().union(*outer)
            for q, sure, maybe in zip(p, inner, outer, strict=True):
                near = tiling.near(q, radius)
                assert sure <= set(near) <= maybe and near == sorted(near, key=lambda t: (t[1], t[0]))
    assert tiling.near_any(np.zeros((0, 2)), 1.0) == set()


def test_a_position_is_in_the_region_of_its_tile_and_one_outside_Q_in_an_edge_tile():
    field = Field(-2.0, 2.0, -1.0, 1.6, 0.02)
    tiling = Tiling(field, 32)  # tiles of 0.64 m: 7 × 5
    assert tiling.region_of((-2.0, -1.0)) == (0, 0)
    assert tiling.region_of((-2.0 + 0.64, -1.0 + 0.6399)) == (1, 0)
    assert tiling.region_of((1.99, 1.59)) == (6, 4)
    assert tiling.region_of((2.3, -1.4)) == (6, 0)  # outside Q (within the slack): the edge's tile
    rng = np.random.default_rng(5)
    for p in rng.uniform([-2.0, -1.0], [2.0, 1.6], (200, 2)):
        tx, ty = tiling.region_of(p)
        w = tiling.window(tx, ty)  # the region's cells hold the position
        assert w.ix0 * 0.02 - 1e-9 <= p[0] + 2.0 <= w.ix1 * 0.02 + 1e-9 and w.iy0 * 0.02 - 1e-9 <= p[1] + 1.0 <= w.iy1 * 0.02 + 1e-9


def test_the_regions_a_drone_hears_hold_every_drone_within_its_range():
    """A drone hears the regions meeting its disk (companion.hearing): any other drone within
    that radius is in one of them, wherever both are."""
    field = Field(-50.0, 50.0, -40.0, 40.0, 0.5)
    tiling, radius = Tiling(field, 8), 9.3  # regions of 4 m
    rng = np.random.default_rng(9)
    a = rng.uniform([-52.0, -42.0], [52.0, 42.0], (300, 2))
    b = a + rng.normal(0.0, 6.0, a.shape)
    for p, q in zip(a, b, strict=True):
        if np.hypot(*(p - q)) <= radius and field.contains(q, margin=-0.5):
            assert tiling.region_of(q) in set(tiling.near(p, radius))
