"""Battery units, the online drain estimate, local φ from tiles, neighbours within 2R."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.energy import DrainEstimator, energy
from companion.local_phi import LocalPhi
from companion.neighbours import Neighbours
from gammawatch.field import Field
from gammawatch.protocol import Certificate, DroneState, Fsm, PhiPatch, Quant, Tile, Tiling


def test_energy_units() -> None:
    assert energy(100.0, 4000.0) == 4000.0 and energy(37.5, 4000.0) == 1500.0
    assert math.isnan(energy(math.nan, 4000.0))


def test_drain_estimate_moves_from_the_prior_to_the_measured_rate() -> None:
    est = DrainEstimator(prior=25.0)
    assert est.value == 25.0
    for k in range(600):  # 60 s at 10 Hz, a true drain of 40/s reported in whole percents
        t = k / 10
        E_true = 4000.0 - 40.0 * t
        est.update(t, 40.0 * math.floor(E_true / 40.0), flying=True)
    assert 34.0 < est.value < 41.0
    est.update(61.0, 1600.0, flying=False)  # landed: the window restarts, the estimate stays
    assert 34.0 < est.value < 41.0
    with pytest.raises(ValueError):
        DrainEstimator(prior=0.0)


def tile_patch(tiling: Tiling, tx: int, ty: int, phi: np.ndarray, t: float, epoch: int = 1) -> PhiPatch:
    w = tiling.window(tx, ty)
    block = Tile(field="x", t=t, epoch=epoch, tx=tx, ty=ty, ix0=w.ix0, iy0=w.iy0, nx=w.shape[1], ny=w.shape[0], quant=Quant.U16, data=b"")
    return PhiPatch(message=block, window=w, phi=phi[w.slices])


def test_local_window_is_the_map_cut_from_tiles() -> None:
    field = Field(-2, 2, -2, 2, 0.02)
    tiling = Tiling(field, 32)
    phi = np.random.default_rng(0).random(field.shape)
    local = LocalPhi(tiling)
    p = np.array([0.3, -0.5])
    needed = set(tiling.near(p, tiling.local_radius(0.6)))
    for tx, ty in needed:
        local.put(tile_patch(tiling, tx, ty, phi, t=10.0))
    w, values = local.window(p, 0.6, now=10.1, max_age=1.0)
    np.testing.assert_array_equal(values, phi[w.slices])
    assert local.window(p, 0.6, now=12.0, max_age=1.0) is None  # stale
    local.keep_only(set(list(needed)[1:]))
    assert local.window(p, 0.6, now=10.1, max_age=1.0) is None  # a tile missing
    # an older tile never replaces a newer one
    local.put(tile_patch(tiling, *sorted(needed)[0], phi, t=11.0))
    local.put(tile_patch(tiling, *sorted(needed)[0], np.zeros(field.shape), t=10.5))


def state(drone: str, pos: tuple[float, float], fsm: Fsm = Fsm.AIRBORNE, alt: float = 1.2, seq: int = 1) -> DroneState:
    return DroneState(
        field="x", t=0.0, id=drone, seq=seq, pos=pos, alt=alt, vel=(0.0, 0.0), E=3000.0, fsm=fsm,
        delta=0, cert=Certificate(h_J_share=0.0), loop_period=0.05,
    )


def test_neighbours_beyond_2R_are_ignored() -> None:
    table = Neighbours("d2", R=0.6, max_age=1.0)
    table.put(state("d1", (0.0, 1.19)), received=0.0)  # within 2R = 1.2
    table.put(state("d3", (0.0, 1.21)), received=0.0)  # just beyond
    table.put(state("d4", (0.5, 0.0), fsm=Fsm.CHARGING, alt=0.0), received=0.0)
    table.put(state("d2", (0.1, 0.0)), received=0.0)  # our own state, echoed back
    near = table.near(np.zeros(2), now=0.5)
    assert near.ids == ("d1", "d4")
    assert list(near.covering) == [True, False] and list(near.flying) == [True, False]
    assert list(near.ties) == [True, False]  # "d1" < "d2": tied cells are d1's
    assert table.near(np.zeros(2), now=2.0).ids == ()  # stale
