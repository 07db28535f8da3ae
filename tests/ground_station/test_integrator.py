import numpy as np
import pytest

import gammawatch.ground_station.integrator as integrator
from gammawatch.certificate import performance_from
from gammawatch.density import covered_mask, nearest_sq_distance, step_phi
from gammawatch.field import Field, Window
from gammawatch.ground_station.integrator import DensityIntegrator, footprints
from gammawatch.params import Rates, SearchParams


def _fly(field, search, phi0, steps, n, seed, check_every=1):
    """Drive the integrator and the full-grid reference side by side; yield both each step."""
    rng = np.random.default_rng(seed)
    integ = DensityIntegrator(field, search, phi0, 0.0)
    ref = np.broadcast_to(np.asarray(phi0, dtype=float), field.shape).copy()
    p = rng.uniform([field.x_min, field.y_min], [field.x_max, field.y_max], (n, 2))
    t = 0.0
    for k in range(steps):
        p += rng.normal(0.0, 2.0 * field.res, p.shape)  # some drones wander off Q and back
        integ.cover(p)
        d2 = nearest_sq_distance(field, p)
        if k % check_every == 0:
            yield integ, ref, d2
        dt = rng.uniform(0.01, 0.2)
        ref = step_phi(ref, d2 <= search.R**2, dt, search.rates)
        t += dt
        integ.advance(t)
    yield integ, ref, nearest_sq_distance(field, p)


@pytest.mark.parametrize("res", [0.02, 0.05])
def test_agrees_with_the_full_grid_reference(res, monkeypatch):
    # a fast regrowth and a low rebase threshold so that several rebases happen
    monkeypatch.setattr(integrator, "_REBASE_EXPONENT", 3.0)
    field = Field(-2.0, 2.0, -1.5, 1.5, res)
    search = SearchParams(rates=Rates(decay=1.0, growth=0.3))
    phi0 = np.random.default_rng(0).uniform(0.0, 1.0, field.shape)
    for integ, ref, d2 in _fly(field, search, phi0, steps=300, n=4, seed=1, check_every=7):
        assert np.abs(integ.phi() - ref).max() <= 1e-12
        J = performance_from(d2, ref, search, field.cell_area)
        assert integ.J() == pytest.approx(J, rel=1e-11, abs=1e-11)
        assert integ.phi_total() == pytest.approx(ref.sum() * field.cell_area, rel=1e-12)
    assert integ._t0 > 0.0  # it did rebase


def test_covered_set_is_the_reference_one_cell_for_cell():
    field = Field(0.0, 3.0, 0.0, 2.0, 0.02)
    # overlapping footprints, two drones at one place, one off the edge, one far outside
    p = np.array([[0.01, 0.01], [1.5, 1.0], [1.51, 1.02], [1.5, 1.0], [1.9, 1.3], [3.2, 0.5], [9.0, 9.0]])
    flat, d2 = footprints(field, p, 0.6)
    assert len(np.unique(flat)) == len(flat)
    mask = np.zeros(field.nx * field.ny, dtype=bool)
    mask[flat] = True
    assert np.array_equal(mask.reshape(field.shape), covered_mask(field, p, 0.6))
    assert np.array_equal(d2, nearest_sq_distance(field, p).reshape(-1)[flat])


def test_phi_block_is_a_window_of_phi():
    field = Field(0.0, 2.0, 0.0, 2.0, 0.05)
    *_, (integ, _, _) = _fly(field, SearchParams(), 0.5, steps=20, n=2, seed=4)
    w = Window(3, 17, 30, 40)
    assert np.array_equal(integ.phi_block(w), integ.phi()[w.slices])


def test_a_step_touches_only_footprint_cells():
    """The step cost follows n (R/res)², not the field: 4 drones on a 1 km² grid are quick."""
    field = Field(0.0, 1000.0, 0.0, 1000.0, 0.5)
    integ = DensityIntegrator(field, SearchParams(R=15.0, b=-300.0), 0.0, 0.0)
    p = np.array([[100.0, 100.0], [500.0, 500.0], [900.0, 100.0], [120.0, 110.0]])
    integ.cover(p)
    integ.advance(0.05)
    assert integ.n_covered < 4 * np.pi * 31**2
    assert integ.J() < 0.0


def test_time_runs_forward_and_phi0_is_checked():
    field = Field(0.0, 1.0, 0.0, 1.0, 0.1)
    integ = DensityIntegrator(field, SearchParams(), 0.0, 5.0)
    with pytest.raises(ValueError):
        integ.advance(4.0)
    with pytest.raises(ValueError):
        DensityIntegrator(field, SearchParams(), 1.5, 0.0)


def test_a_copy_is_independent():
    field = Field(0.0, 2.0, 0.0, 2.0, 0.05)
    integ = DensityIntegrator(field, SearchParams(), 0.5, 0.0)
    integ.cover(np.array([[1.0, 1.0]]))
    twin = integ.copy()
    integ.advance(1.0)
    assert twin.t == 0.0 and np.all(twin.phi() == 0.5)
    twin.advance(1.0)
    assert np.array_equal(twin.phi(), integ.phi())
