"""J, ∂J/∂p_i and ξ_i against finite differences of the grid model, and the sweep bound."""

from __future__ import annotations

import numpy as np
import pytest

from gammawatch.cells import cell_integrals
from gammawatch.certificate import dJ_dp, dJ_dp_along, performance_from, sweep_bound, xi
from gammawatch.density import covered_mask, nearest_sq_distance, step_phi
from gammawatch.field import Field
from gammawatch.params import SearchParams

SEARCH = SearchParams(R=0.6, b=-1.0, gamma=-4.0, k=0.3)


def J_of(field: Field, phi: np.ndarray, p: np.ndarray, search: SearchParams = SEARCH) -> float:
    return performance_from(nearest_sq_distance(field, p), phi, search, field.cell_area)


def cells_of(field: Field, phi: np.ndarray, p: np.ndarray, search: SearchParams = SEARCH):
    ids = np.arange(len(p))
    out = []
    for i in range(len(p)):
        w = field.window(p[i], search.R)
        out.append(
            cell_integrals(
                field, w, phi[w.slices], p[i], np.delete(p, i, axis=0), search.R,
                ties=np.delete(ids, i) < i,
            )
        )
    return out


def random_team(rng: np.random.Generator, n: int) -> np.ndarray:
    """Positions inside Q, the first two close enough to share a border."""
    p = rng.uniform(-1.2, 1.2, size=(n, 2))
    p[1] = p[0] + rng.uniform(0.5, 0.9) * np.array([np.cos(a := rng.uniform(0, 6.3)), np.sin(a)])
    return p


def test_J_is_minus_watched_plus_b_unwatched() -> None:
    field = Field(-2, 2, -2, 2, 0.02)
    phi = np.ones(field.shape)
    J = J_of(field, phi, np.array([[0.0, 0.0]]))
    R2 = SEARCH.R**2
    assert J == pytest.approx(-np.pi * R2**2 / 2 + SEARCH.b * (16 - np.pi * R2), rel=2e-3)
    assert J_of(field, np.zeros(field.shape), np.array([[0.0, 0.0]])) == 0.0


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_gradient_matches_finite_differences(fine_field: Field, smooth, seed: int) -> None:
    rng = np.random.default_rng(seed)
    phi = smooth(fine_field, seed)
    p = random_team(rng, 3)
    cells = cells_of(fine_field, phi, p)
    h = 0.02  # four cells: J on a grid is a staircase in p; the difference spans several steps
    for i in range(len(p)):
        fd = np.empty(2)
        for axis in range(2):
            dp = np.zeros_like(p)
            dp[i, axis] = h
            fd[axis] = (J_of(fine_field, phi, p + dp) - J_of(fine_field, phi, p - dp)) / (2 * h)
        np.testing.assert_allclose(dJ_dp(cells[i], SEARCH), fd, atol=0.01 * np.linalg.norm(fd) + 2e-3)


@pytest.mark.parametrize("seed", [4, 5, 6, 7])
def test_hdot_plus_k_h_is_the_sum_of_the_drone_terms(fine_field: Field, smooth, seed: int) -> None:
    """ḣ_J + k h_J = Σ_i [(∂J/∂p_i)ᵀ u_i + ξ_i] (docs/design.md §3), by central differences in time."""
    rng = np.random.default_rng(seed)
    search = SearchParams(R=0.6, b=-1.3, gamma=-3.0, k=0.7)  # rates and k all distinct
    phi = smooth(fine_field, seed)
    p = random_team(rng, 4)
    u = rng.uniform(-1.0, 1.0, size=p.shape)
    A = fine_field.cell_area
    covered = covered_mask(fine_field, p, search.R)
    tau = 0.02
    h_plus = J_of(fine_field, step_phi(phi, covered, tau, search.rates), p + u * tau, search)
    h_minus = J_of(fine_field, step_phi(phi, covered, -tau, search.rates), p - u * tau, search)
    h_dot = (h_plus - h_minus) / (2 * tau)
    h = J_of(fine_field, phi, p, search) - search.gamma
    cells = cells_of(fine_field, phi, p, search)
    terms = sum(
        dJ_dp(c, search) @ u_i + xi(c, search, len(p), float(phi.sum()) * A, fine_field.area, search.gamma)
        for c, u_i in zip(cells, u, strict=True)
    )
    scale = abs(h_dot) + abs(search.k * h)
    assert h_dot + search.k * h == pytest.approx(terms, abs=0.01 * scale)


def test_time_part_of_the_identity_is_exact_on_the_grid(smooth) -> None:
    """With u = 0 the grid model satisfies the identity to rounding: ξ_i are exact sums."""
    field = Field(-2, 2, -2, 2, 0.02)
    search = SearchParams(R=0.6, b=-1.3, gamma=-3.0, k=0.7)
    phi = smooth(field, 9)
    p = random_team(np.random.default_rng(9), 3)
    covered = covered_mask(field, p, search.R)
    tau = 1e-4
    h_dot = (
        J_of(field, step_phi(phi, covered, tau, search.rates), p, search)
        - J_of(field, step_phi(phi, covered, -tau, search.rates), p, search)
    ) / (2 * tau)
    h = J_of(field, phi, p, search) - search.gamma
    total = float(phi.sum()) * field.cell_area
    terms = sum(xi(c, search, len(p), total, field.area, search.gamma) for c in cells_of(field, phi, p, search))
    assert h_dot + search.k * h == pytest.approx(terms, rel=1e-6)


def test_one_sided_gradient_sees_the_kink_of_a_cleaned_footprint() -> None:
    """Around a drone that cleaned its footprint, φ jumps at the edge and J rises every way.

    The paper's ∂J/∂p_i (φ averaged across the edge) then vanishes by symmetry; the one-sided
    form matches the forward difference along its heading and bounds it in other directions.
    """
    field = Field(-2, 2, -2, 2, 0.005)
    p = np.array([[0.0025, 0.0025]])  # on a cell centre, so the grid is symmetric about p
    phi = np.where(covered_mask(field, p, SEARCH.R), 0.02, 0.6)
    (cell,) = cells_of(field, phi, p)
    assert np.linalg.norm(dJ_dp(cell, SEARCH)) < 1e-4  # rounding of the footprint's rim only
    h = 0.01
    for angle in np.linspace(0, 2 * np.pi, 7)[:-1]:
        d = np.array([np.cos(angle), np.sin(angle)])
        forward = (J_of(field, phi, p + h * d) - J_of(field, phi, p)) / h
        along = dJ_dp_along(cell, SEARCH, d) @ d
        assert forward > 0.1  # J rises in every direction: a kink, not a stationary point
        assert along == pytest.approx(forward, rel=0.05)
        other = np.array([-d[1], d[0]])  # a direction the linearisation is not tight for
        assert dJ_dp_along(cell, SEARCH, d) @ other <= (J_of(field, phi, p + h * other) - J_of(field, phi, p)) / h


def test_one_sided_gradient_is_the_paper_gradient_for_smooth_density(fine_field: Field, smooth) -> None:
    phi = smooth(fine_field, 11)
    (cell,) = cells_of(fine_field, phi, np.array([[0.3, -0.4]]))
    g = dJ_dp(cell, SEARCH)
    np.testing.assert_allclose(dJ_dp_along(cell, SEARCH, g), g, atol=0.02 * np.linalg.norm(g) + 1e-3)


@pytest.mark.parametrize(
    ("b", "v", "expected"),
    [(-1.0, 0.3, -3.06), (-1.0, 0.5, -1.97), (-1.0, 1.0, -1.04), (-1.36, 0.3, -4.16)],
)
def test_sweep_bound_figures(b: float, v: float, expected: float) -> None:
    assert sweep_bound(16.0, 3, 0.6, v, b, 0.05) == pytest.approx(expected, abs=0.01)


def test_sweep_bound_needs_a_moving_team() -> None:
    assert sweep_bound(16.0, 0, 0.6, 0.3, -1.0, 0.05) == -np.inf
    # γ = −4 needs v ≥ 0.214 m/s with b = −1 (docs/design.md §7: 0.214), ≥ 0.314 with b = −1.36 (docs/design.md §7: 0.314)
    assert sweep_bound(16.0, 3, 0.6, 0.215, -1.0, 0.05) > -4.0 > sweep_bound(16.0, 3, 0.6, 0.213, -1.0, 0.05)
    assert sweep_bound(16.0, 3, 0.6, 0.315, -1.36, 0.05) > -4.0 > sweep_bound(16.0, 3, 0.6, 0.313, -1.36, 0.05)
