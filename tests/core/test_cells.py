"""Cell integrals against closed forms: full disks, disks cut by the field edge and by neighbours."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gammawatch.cells import cell_integrals
from gammawatch.density import covered_mask
from gammawatch.field import Field

R = 0.6


def cell_of(field: Field, phi: np.ndarray, p, neighbours=(), ties=None):
    p = np.asarray(p, dtype=float)
    w = field.window(p, R)
    return cell_integrals(field, w, phi[w.slices], p, np.asarray(neighbours, float).reshape(-1, 2), R, ties=ties)


def test_uniform_full_disk(fine_field: Field) -> None:
    c = cell_of(fine_field, np.ones(fine_field.shape), [0.1234, -0.31])
    assert c.mass == pytest.approx(math.pi * R**2, rel=2e-3)
    assert c.area == pytest.approx(math.pi * R**2, rel=2e-3)
    assert c.second == pytest.approx(math.pi * R**4 / 2, rel=2e-3)
    np.testing.assert_allclose(c.first, 0.0, atol=5e-4)  # R³ = 0.22: grid staircase only
    np.testing.assert_allclose(c.edge, 0.0, atol=1e-9)
    np.testing.assert_allclose(c.centroid, c.p, atol=5e-4)


def test_density_scales_linearly(fine_field: Field) -> None:
    one = cell_of(fine_field, np.ones(fine_field.shape), [0.0, 0.0])
    half = cell_of(fine_field, np.full(fine_field.shape, 0.25), [0.0, 0.0])
    assert half.mass == pytest.approx(0.25 * one.mass) and half.area == pytest.approx(one.area)


def test_disk_cut_by_the_field_edge(fine_field: Field) -> None:
    # a drone on the west edge keeps the eastern half disk and half the arc
    c = cell_of(fine_field, np.ones(fine_field.shape), [-2.0, 0.0])
    assert c.mass == pytest.approx(math.pi * R**2 / 2, rel=5e-3)
    assert c.first[0] == pytest.approx(2 * R**3 / 3, rel=5e-3)  # ∫ x over the half disk
    assert c.second == pytest.approx(math.pi * R**4 / 4, rel=5e-3)
    np.testing.assert_allclose(c.edge, [2 * R, 0.0], rtol=1e-2, atol=1e-2)
    # in a corner a quarter is left
    corner = cell_of(fine_field, np.ones(fine_field.shape), [2.0, 2.0])
    assert corner.mass == pytest.approx(math.pi * R**2 / 4, rel=5e-3)


@pytest.mark.parametrize("d", [0.3, 0.8, 1.1])
def test_disk_cut_by_a_neighbour(fine_field: Field, d: float) -> None:
    h = d / 2
    segment = R**2 * math.acos(h / R) - h * math.sqrt(R**2 - h**2)  # the part past the bisector
    left = cell_of(fine_field, np.ones(fine_field.shape), [-h + 0.0013, 0.0017], [[h + 0.0013, 0.0017]])
    assert left.area == pytest.approx(math.pi * R**2 - segment, rel=5e-3)
    alpha = math.acos(h / R)
    np.testing.assert_allclose(left.edge, [-2 * R * math.sin(alpha), 0.0], rtol=1e-2, atol=1e-2)


def test_far_neighbours_change_nothing(fine_field: Field) -> None:
    phi = np.ones(fine_field.shape)
    alone = cell_of(fine_field, phi, [0.0, 0.0])
    with_far = cell_of(fine_field, phi, [0.0, 0.0], [[1.21, 0.0], [-1.5, 1.5]])
    assert with_far.mass == alone.mass and np.array_equal(with_far.edge, alone.edge)


def test_cells_partition_the_covered_set() -> None:
    field = Field(-2, 2, -2, 2, 0.02)
    # two of these are symmetric about a line of cell centres, so cells tie exactly
    p = np.array([[-0.25, 0.01], [0.25, 0.01], [0.0, 0.5], [1.5, -1.5]])
    phi = np.ones(field.shape)
    ids = np.arange(len(p))
    areas = [
        cell_of(field, phi, p[i], np.delete(p, i, axis=0), ties=np.delete(ids, i) < i).area
        for i in range(len(p))
    ]
    assert sum(areas) == pytest.approx(covered_mask(field, p, R).sum() * field.cell_area, abs=1e-12)
