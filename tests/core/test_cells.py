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


def test_integrals_are_the_sums_of_the_definition_over_the_whole_field() -> None:
    # cell_integrals works in a window and in few numpy calls; here the sets are written as
    # the paper's, over every cell of Q: the disk, each neighbour's half-plane, the arc inside Q
    rng = np.random.default_rng(7)
    field = Field(-2, 2, -1.5, 1.5, 0.025)
    xs, ys = np.meshgrid(field.xs(), field.ys())
    for _ in range(200):
        r = rng.uniform(0.2, 0.9)
        p = rng.uniform([-2.1, -1.6], [2.1, 1.6])  # some by the edges, some just outside Q
        others = p + rng.normal(scale=r, size=(rng.integers(0, 5), 2))
        phi = rng.random(field.shape)
        w = field.window(p, r)
        c = cell_integrals(field, w, phi[w.slices], p, others, r)
        qx, qy = xs - p[0], ys - p[1]
        in_cell = qx**2 + qy**2 <= r * r
        for a in others - p:
            in_cell &= qx * a[0] + qy * a[1] <= 0.5 * (a @ a)
        A = field.cell_area
        assert c.mass == pytest.approx((phi * in_cell).sum() * A, rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(c.first, [(phi * qx * in_cell).sum() * A, (phi * qy * in_cell).sum() * A], atol=1e-13)
        assert c.second == pytest.approx((phi * (qx**2 + qy**2) * in_cell).sum() * A, rel=1e-12, abs=1e-15)
        assert c.area == pytest.approx(in_cell.sum() * A, abs=1e-15)
        m = max(64, math.ceil(2 * math.pi * r / field.res))
        theta = np.arange(m) * (2 * math.pi / m)
        n = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        keep = field.contains(p + r * n)
        for a in others - p:
            keep &= r * (n @ a) <= 0.5 * (a @ a)
        np.testing.assert_allclose(c.arc_normals, n[keep], atol=1e-15)
        np.testing.assert_array_equal(c.arc_phi_in, phi_at(field, phi, p + (r - field.res) * n[keep]))
        np.testing.assert_array_equal(c.arc_phi_out, phi_at(field, phi, p + (r + field.res) * n[keep]))


def phi_at(field: Field, phi: np.ndarray, q: np.ndarray) -> np.ndarray:
    """φ of the cell holding each point q, or of the nearest cell of Q to it."""
    ix = np.clip(np.floor((q[:, 0] - field.x_min) / field.res).astype(int), 0, field.nx - 1)
    iy = np.clip(np.floor((q[:, 1] - field.y_min) / field.res).astype(int), 0, field.ny - 1)
    return phi[iy, ix]
