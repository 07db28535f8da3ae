"""Battery units, the online drain estimate, local φ from tiles, neighbours within 2R."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gammawatch.companion.energy import DrainEstimator, energy
from gammawatch.companion.local_phi import LocalPhi
from gammawatch.companion.neighbours import ASK_EVERY, Neighbours
from gammawatch.field import Field
from gammawatch.params import Rates, SearchParams
from gammawatch.protocol import Certificate, DroneState, DropReason, Fsm, PhiPatch, Quant, SenderOrder, Tile, Tiling, search_spec
from gammawatch.sitl.vehicles.dynamics import Dynamics, DynamicsConfig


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


def test_drain_estimate_is_never_below_a_measured_slope_once_the_window_spans_ten_seconds() -> None:
    """A pack draining twice as fast as the prior: the blend alone says 77/s after 23 s of flight
    (the fault tests' d2), which left its landing 70 short of the reserve it needed."""
    est = DrainEstimator(prior=50.0)
    seen = []
    for k in range(231):  # 23 s at 10 Hz of a true drain of 100/s, in whole percents of 4000
        t = k / 10
        seen.append(est.update(t, 40.0 * math.floor((4000.0 - 100.0 * t) / 40.0), flying=True))
    assert 95.0 < est.value < 105.0
    assert max(seen[:95]) < 80.0  # under 10 s of evidence, the blend with the prior (it damps whole-percent steps)
    stalled = DrainEstimator(prior=50.0)
    for k in range(300):  # a gauge stuck at one value: the blend, never a promise of endless flight
        stalled.update(k / 10, 2000.0, flying=True)
    assert 5.0 <= stalled.value < 50.0


def tile_patch(tiling: Tiling, tx: int, ty: int, phi: np.ndarray, t: float, epoch: int = 1) -> PhiPatch:
    w = tiling.window(tx, ty)
    block = Tile(field="x", t=t, epoch=epoch, tx=tx, ty=ty, ix0=w.ix0, iy0=w.iy0, nx=w.shape[1], ny=w.shape[0], quant=Quant.U16, data=b"")
    return PhiPatch(message=block, window=w, phi=phi[w.slices])


def test_local_window_is_the_map_cut_from_tiles() -> None:
    field = Field(-2, 2, -2, 2, 0.02)
    tiling = Tiling(field, 32)
    phi = np.random.default_rng(0).random(field.shape)
    local = LocalPhi(tiling, Rates())
    p = np.array([0.3, -0.5])
    needed = set(tiling.near(p, tiling.local_radius(0.6)))
    for tx, ty in needed:
        assert local.put(tile_patch(tiling, tx, ty, phi, t=10.0), epoch=1, recv=10.0) is None
    w, values = local.window(p, 0.6, now=10.1, max_age=1.0)
    np.testing.assert_array_equal(values, phi[w.slices])
    assert local.window(p, 0.6, now=12.0, max_age=1.0) is None  # stale
    local.keep_only(set(list(needed)[1:]))
    assert local.window(p, 0.6, now=10.1, max_age=1.0) is None  # a tile missing
    # an older tile never replaces a newer one
    first = sorted(needed)[0]
    assert local.put(tile_patch(tiling, *first, phi, t=11.0), epoch=1, recv=11.0) is None
    older = local.put(tile_patch(tiling, *first, phi, t=10.5), epoch=1, recv=11.05)
    assert older is not None and older.reason is DropReason.ORDER


def test_tiles_of_another_epoch_are_refused() -> None:
    tiling = Tiling(Field(-2, 2, -2, 2, 0.02), 32)
    local = LocalPhi(tiling, Rates())
    refused = local.put(tile_patch(tiling, 0, 0, np.zeros(tiling.field.shape), t=1.0, epoch=10**12), epoch=3, recv=1.0)
    assert refused is not None and refused.reason is DropReason.MISMATCH


@pytest.mark.parametrize("forged", [0.0, 1.0])
def test_a_forged_tile_faster_than_eq_6_is_refused(forged: float) -> None:
    """φ ≡ 0 or φ ≡ 1 over a real map of 0.5 a tick later: eq. 6 moves φ by a few % at most."""
    tiling = Tiling(Field(-2, 2, -2, 2, 0.02), 32)
    local = LocalPhi(tiling, Rates(decay=1.0, growth=0.05))
    real = np.full(tiling.field.shape, 0.5)
    assert local.put(tile_patch(tiling, 0, 0, real, t=100.0), epoch=1, recv=5.0) is None
    # the sender's t claims 10 s passed; the receiver's clock says 50 ms
    fake = local.put(tile_patch(tiling, 0, 0, np.full(real.shape, forged), t=110.0), epoch=1, recv=5.05)
    assert fake is not None and fake.reason is DropReason.IMPLAUSIBLE
    # what eq. 6 does in 50 ms is believed: watched cells decay, unwatched ones grow
    honest = real.copy()
    honest[:, :10] *= np.exp(-1.0 * 0.05)
    honest[:, 10:] = 1 - (1 - honest[:, 10:]) * np.exp(-0.05 * 0.05)
    assert local.put(tile_patch(tiling, 0, 0, honest, t=100.05), epoch=1, recv=5.05) is None


def test_a_backlog_of_honest_tiles_after_a_stall_is_believed() -> None:
    """A receiver that fell 0.4 s behind takes the old tile late and the next one at once: the
    station's 0.45 s of eq. 6 between them is believed (measured on a loaded machine: whole tiles
    refused, the drone held for want of φ); the same change with no sign of a stall is not."""
    tiling = Tiling(Field(-2, 2, -2, 2, 0.02), 32)
    real = np.full(tiling.field.shape, 0.5)
    later = real * np.exp(-1.0 * 0.45)  # watched for 0.45 s
    stalled = LocalPhi(tiling, Rates(decay=1.0, growth=0.05))
    assert stalled.put(tile_patch(tiling, 0, 0, real, t=100.0), epoch=1, recv=5.4, age=0.4) is None
    assert stalled.put(tile_patch(tiling, 0, 0, later, t=100.45), epoch=1, recv=5.45, age=0.0) is None
    prompt = LocalPhi(tiling, Rates(decay=1.0, growth=0.05))
    assert prompt.put(tile_patch(tiling, 0, 0, real, t=100.0), epoch=1, recv=5.4, age=0.0) is None
    refused = prompt.put(tile_patch(tiling, 0, 0, later, t=100.45), epoch=1, recv=5.45, age=0.0)
    assert refused is not None and refused.reason is DropReason.IMPLAUSIBLE


def state(drone: str, pos: tuple[float, float], fsm: Fsm = Fsm.AIRBORNE, alt: float = 1.2, seq: int = 1) -> DroneState:
    return DroneState(
        field="x", t=0.0, id=drone, seq=seq, pos=pos, alt=alt, vel=(0.0, 0.0), E=3000.0, fsm=fsm,
        delta=0, cert=Certificate(h_J_share=0.0), loop_period=0.05, search=search_spec(SearchParams()),
    )


def neighbours(own: str) -> Neighbours:
    return Neighbours(own, R=0.6, max_age=1.0, order=SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0))


def test_neighbours_beyond_2R_are_ignored() -> None:
    table = neighbours("d2")
    table.put(state("d1", (0.0, 1.19)), received=0.0)  # within 2R = 1.2
    table.put(state("d3", (0.0, 1.21)), received=0.0)  # just beyond
    table.put(state("d4", (0.5, 0.0), fsm=Fsm.CHARGING, alt=0.0), received=0.0)
    table.put(state("d2", (0.1, 0.0)), received=0.0)  # our own state, echoed back
    near = table.near(np.zeros(2), now=0.5)
    assert near.ids == ("d1", "d4")
    assert list(near.covering) == [True, False] and list(near.flying) == [True, False]
    assert list(near.ties) == [True, False]  # "d1" < "d2": tied cells are d1's
    later = table.near(np.zeros(2), now=2.0)  # stale: d4 on the ground goes, d1 in the air stays where it may be
    assert later.ids == ("d1",) and list(later.silent) == [True] and list(later.flying) == [True]
    assert list(later.covering) == [False] and list(later.homing) == [True]


def _with(s: DroneState, **change: object) -> DroneState:
    return DroneState(**{**{f: getattr(s, f) for f in DroneState.__struct_fields__}, **change})


def test_a_drone_that_left_the_regions_heard_is_forgotten_and_one_fallen_silent_there_stays() -> None:
    """States are heard by region (companion.hearing): a drone heard fresh in a region no longer
    heard has left our hearing, one heard in the air and silent since may be hovering there."""
    tiling = Tiling(Field(-3, 3, -3, 3, 0.02), 32)  # regions of 0.64 m
    table = Neighbours("d1", R=0.6, max_age=1.0, order=SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0),
                       region_of=tiling.region_of)
    table.hear(set(tiling.near(np.zeros(2), 1.5)))
    table.put(state("d2", (0.5, 0.0)), received=0.0)
    table.put(state("d3", (-0.5, 0.0)), received=0.0)
    assert table.near(np.zeros(2), now=0.1).ids == ("d2", "d3")
    # we moved east: d3's region is no longer heard while d3 is fresh, and it is forgotten
    table.hear(set(tiling.near(np.array([1.6, 0.0]), 1.5)))
    assert table.near(np.array([1.6, 0.0]), now=0.2).ids == ("d2",)
    assert table.to_ask(0.2) == []  # nobody silent
    # d2 falls silent where we hear it: kept where it may be, and asked after once per ASK_EVERY
    later = table.near(np.array([1.6, 0.0]), now=3.0)
    assert later.ids == ("d2",) and list(later.silent) == [True]
    assert table.to_ask(3.0) == ["d2"] and table.to_ask(4.0) == [] and table.to_ask(3.0 + ASK_EVERY) == ["d2"]
    # one the station names silent that we hold nothing of is asked after too; ourselves never
    assert table.to_ask(4.0, named=["d9", "d1", "d2"]) == ["d9"] and table.to_ask(4.5, named=["d9"]) == []
    # the station says d2 was heard since, west, outside our regions: it left, it is forgotten
    assert table.put_history(_with(state("d2", (-0.8, 0.0), seq=40), t=2.9), received=2.9) is None
    assert table.near(np.array([1.6, 0.0]), now=3.1).ids == ()
    # the reply's state heard live after it is no replay; a second copy is
    replied = _with(state("d6", (1.4, 0.1), seq=12), t=3.0)
    assert table.put_history(replied, received=3.0) is None and table.put(replied, received=3.01) is None
    refused = table.put(replied, received=3.02)
    assert refused is not None and refused.reason is DropReason.ORDER
    # a state older than the one held says nothing new, and is no fault
    table.put(_with(state("d4", (1.5, 0.3), seq=7), t=3.0), received=3.0)
    assert table.put_history(_with(state("d4", (1.5, 0.3), seq=5), t=2.0), received=2.0) is None
    # a forged reply's huge seq does not keep the station's later word out
    assert table.put_history(_with(state("d7", (1.2, -0.4), seq=10**9), t=0.9), received=0.9) is None
    assert table.put_history(_with(state("d7", (1.3, -0.4), seq=50), t=3.05), received=3.05) is None
    # a drone silent for a minute in a region newly heard is an obstacle at once
    assert table.put_history(_with(state("d5", (1.9, -0.2), seq=900), t=3.1 - 60.0), received=3.1 - 60.0) is None
    ghost = table.near(np.array([1.6, 0.0]), now=3.1)
    assert ghost.ids == ("d4", "d5", "d6", "d7") and list(ghost.silent) == [False, True, False, False] and all(ghost.flying)
    assert np.allclose(ghost.positions[3], (1.3, -0.4))


def test_a_drone_forgotten_as_it_left_our_hearing_is_an_obstacle_again_when_the_station_says_it_fell_silent() -> None:
    """The fault mission under load: d5 was heard fresh, left d6's hearing as d6 flew east, and
    fell silent (its Zenoh link cut) as it flew home. The station named it silent; its reply was
    d5's last state, which d6's ``SenderOrder`` had accepted already, and it was refused as a
    replay: d6 flew to 0.29 m of d5 (d_avd 0.5)."""
    tiling = Tiling(Field(-3, 3, -3, 3, 0.02), 32)
    table = Neighbours("d6", R=0.6, max_age=1.0, order=SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0),
                       region_of=tiling.region_of, pads={"d5": np.array([-0.5, 0.4])})
    table.hear(set(tiling.near(np.zeros(2), 1.5)))
    last = _with(state("d5", (-1.2, 0.0), seq=30), t=0.0)
    assert table.put(last, received=0.0) is None
    table.hear(set(tiling.near(np.array([1.6, 0.0]), 1.5)))  # we moved east while d5 was fresh
    assert table.near(np.array([1.6, 0.0]), now=0.2).ids == ()  # forgotten: it left our hearing
    assert table.to_ask(2.5, named=["d5"]) == ["d5"]  # the station names it silent
    # its reply: the very state we heard last, the sender's order had it already
    assert table.put_history(last, received=0.0) is None
    back = table.near(np.array([0.0, 0.0]), now=2.6)
    assert back.ids == ("d5",) and list(back.silent) == [True]  # silent, on its way home
    # a reply older than what we heard (the station missed our last), or a forgery as old: what we
    # heard is kept, where we heard it, not what the reply says
    for reply in (_with(state("d5", (-1.25, 0.0), seq=29), t=-0.05), _with(state("d5", (1.4, 0.0), seq=30), t=0.0)):
        other = Neighbours("d6", R=0.6, max_age=1.0, order=SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0),
                           region_of=tiling.region_of)
        other.hear(set(tiling.near(np.zeros(2), 1.5)))
        other.put(last, received=0.0)
        other.hear(set(tiling.near(np.array([1.6, 0.0]), 1.5)))
        assert other.near(np.array([1.6, 0.0]), now=0.2).ids == ()
        assert other.put_history(reply, received=reply.t) is None
        kept = other.near(np.array([-0.6, 0.0]), now=2.6)
        assert kept.ids == ("d5",) and kept.silent[0] and np.allclose(kept.positions[0], last.pos)
    # heard live again as we come back west: as any state, and no longer kept aside
    table.hear(set(tiling.near(np.zeros(2), 1.5)))
    assert table.put(_with(state("d5", (-0.9, 0.1), seq=31), t=2.7), received=2.7) is None
    assert not table.near(np.zeros(2), now=2.8).silent[0]


def test_a_silent_neighbour_is_kept_on_its_way_home_nearest_to_us() -> None:
    table = Neighbours("d2", R=0.6, max_age=1.0, order=SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0),
                       coast_s=1.0, pads={"d1": np.array([1.0, 0.0])})
    table.put(_with(state("d1", (0.0, 0.0)), vel=(0.0, 0.05), cmd=(0.0, 0.1), tau=0.3), received=0.0)
    # heard 30 s ago: it flew its last setpoint 1 s and came to rest at (0, 0.1 + 0.05·0.3), and may
    # be anywhere from there to its pad
    rest = np.array([0.0, 0.1 + 0.05 * 0.3])
    near = table.near(np.array([0.5, 0.5]), now=30.0)
    assert near.ids == ("d1",) and near.silent[0]
    home = np.array([1.0, 0.0]) - rest
    along = (np.array([0.5, 0.5]) - rest) @ home / (home @ home)
    np.testing.assert_allclose(near.positions[0], rest + along * home)  # the segment's point nearest (0.5, 0.5)
    np.testing.assert_allclose(table.near(np.array([-1.0, 0.5]), now=30.0).positions[0], rest)
    table.put(state("d1", (0.2, 0.0), seq=2), received=30.5)  # heard again: fresh, where it says
    assert not table.near(np.zeros(2), now=30.6).silent[0]


def test_a_silent_neighbour_is_avoided_where_its_vehicle_comes_to_rest_not_where_its_coast_ends() -> None:
    """A companion killed at 0.27 m/s (the fault mission's d6): its vehicle flies the last setpoint
    for the coast and brakes τ·v further; taken at the coast's end, a pair came 10 cm inside."""
    coast, tau, v = 1.05, 0.3, 0.27
    table = Neighbours("d5", R=0.6, max_age=1.0, order=SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0), coast_s=coast)
    table.put(_with(state("d6", (1.0, 0.4)), vel=(0.0, v), cmd=(0.0, v), tau=tau), received=0.0)
    at = table.near(np.array([0.7, 1.2]), now=5.0)
    assert at.silent[0]
    np.testing.assert_allclose(at.positions[0], [1.0, 0.4 + v * coast + v * tau])
    # and the vehicle itself, flying that setpoint to its timeout and then holding, comes to rest there
    d = Dynamics(DynamicsConfig(time_constant_s=tau, max_accel=50.0), (1.0, 0.4, 1.2), 0.0)
    d.velocity[:] = (0.0, v, 0.0)
    for _ in range(round(coast / 0.001)):
        d.step(0.001, np.array([0.0, v, 0.0]), None)
    for _ in range(3000):
        d.step(0.001, np.zeros(3), None)
    np.testing.assert_allclose(d.position[:2], at.positions[0], atol=2e-3)
    # one a pilot flew (its companion commanded nothing) is taken to fly on at its velocity
    table.put(_with(state("d6", (1.0, 0.4), fsm=Fsm.OVERRIDDEN, seq=2), vel=(0.0, v), tau=tau), received=5.0)
    np.testing.assert_allclose(table.near(np.array([0.7, 1.2]), now=10.0).positions[0], [1.0, 0.4 + v * coast + v * tau])


def test_a_neighbour_entry_expires_by_the_receivers_clock_whatever_its_t() -> None:
    table = neighbours("d1")
    future = DroneState(**{**{f: getattr(state("d2", (0.3, 0.0)), f) for f in DroneState.__struct_fields__}, "t": 1e12})
    assert table.put(future, received=0.0) is None
    assert table.near(np.zeros(2), now=0.5).ids == ("d2",)
    assert list(table.near(np.zeros(2), now=1.5).silent) == [True]  # a second after it arrived, no longer fresh


def test_a_spoofed_state_with_a_huge_seq_neither_moves_nor_hides_the_real_neighbour() -> None:
    table = neighbours("d1")
    assert table.put(state("d2", (1.0, 0.0), seq=1), received=0.0) is None
    forged = table.put(state("d2", (0.4, 0.0), seq=10**12), received=0.03)
    assert forged is not None and forged.reason is DropReason.ORDER
    assert table.put(state("d2", (1.0, 0.01), seq=2), received=0.05) is None
    near = table.near(np.zeros(2), now=0.06)
    np.testing.assert_allclose(near.positions, [[1.0, 0.01]])
