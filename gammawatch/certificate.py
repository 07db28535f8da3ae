"""The performance function J, its certificate h_J, and the other barrier functions.

Global quantities (J over the whole field) are evaluated by the ground station and the
simulation; the per-drone terms (∂J/∂p_i, ξ_i, h_sur, h_avd, h_chg, the geofence) need
only the drone's cell and the globals ``n`` and ``∫_Q φ`` that the ground station broadcasts.
"""

from __future__ import annotations

import math

import numpy as np

from .cells import CellIntegrals
from .field import Field
from .params import SearchParams


def performance_from(d2: np.ndarray, phi: np.ndarray, search: SearchParams, cell_area: float) -> float:
    """J from ``d(q)²`` and φ on the same cells (eq. 5: ``−∫_C d²φ + b ∫_{Q∖C} φ``)."""
    covered = d2 <= search.R**2
    watched = float(np.vdot(np.where(covered, d2, 0.0), phi))
    unwatched = float(np.sum(phi, where=~covered))
    return (-watched + search.b * unwatched) * cell_area


def dJ_dp(cell: CellIntegrals, search: SearchParams) -> np.ndarray:
    """``∂J/∂p_i = 2 mass (cent − p_i) − (R² + b) ∫_{E_i} (q − p_i)/‖q − p_i‖ φ ds`` (Section 4)."""
    return 2.0 * cell.first - (search.R**2 + search.b) * cell.edge


def dJ_dp_along(cell: CellIntegrals, search: SearchParams, heading: np.ndarray) -> np.ndarray:
    """A linear lower bound of the directional derivative of J, exact for ``u`` along ``heading``.

    φ jumps across the footprint's edge (cleaned inside, grown outside), so J has a kink at
    p_i: moving any way sweeps fresh ground into the footprint (gain ∝ φ just outside) and
    lets clean ground out behind (loss ∝ φ just inside). The paper's ∂J/∂p_i averages the
    two and vanishes when φ around the drone is radially symmetric, although J rises in every
    direction; then eq. 18 has no solution. Taking φ outside on the half of the arc that
    ``heading`` advances and φ inside on the other half gives ``aᵀu = D_u J`` along
    ``heading`` and ``aᵀu ≤ D_u J`` for every ``u`` wherever φ_out ≥ φ_in (the footprint
    cleans), so a constraint on ``aᵀu`` still certifies h_J. As res → 0 with a smooth φ it
    tends to ``dJ_dp``.
    """
    phi_side = np.where(cell.arc_normals @ heading > 0.0, cell.arc_phi_out, cell.arc_phi_in)
    return 2.0 * cell.first - ((search.R**2 + search.b) * cell.ds) * (cell.arc_normals.T @ phi_side)


def xi(
    cell: CellIntegrals, search: SearchParams, n: int, phi_total: float, area: float, gamma: float
) -> float:
    """ξ_i of docs/design.md §3 (the paper's ξ_i with its two rates named), for level ``gamma``.

    ``n`` airborne drones, ``phi_total = ∫_Q φ``, ``area = |Q|``: the globals. Certifying a
    level a little above γ absorbs discrete sampling, so the level is an argument.
    """
    k, b, rd, rg = search.k, search.b, search.rates.decay, search.rates.growth
    over_Q = rg * area + (k - rg) * phi_total  # ∫_Q (δ_g + (k − δ_g) φ)
    over_S = rg * cell.area + (k - rg) * cell.mass  # ∫_{S_i} (δ_g + (k − δ_g) φ)
    return (rd - k) * cell.second + (b / n) * over_Q - b * over_S - k * gamma / n


def h_sur(p: np.ndarray, p_o: np.ndarray, d_sur: float) -> float:
    """``h_sur = d_sur² − ‖p_i − p_o‖²`` (eq. 8)."""
    e = np.asarray(p) - np.asarray(p_o)
    return d_sur * d_sur - float(e @ e)


def h_avd(p: np.ndarray, neighbours: np.ndarray, d_avd: float) -> np.ndarray:
    """``‖p_i − p_j‖² − d_avd²`` for every neighbour j (eq. 9, each neighbour not only the nearest)."""
    e = np.asarray(p) - np.asarray(neighbours, dtype=float).reshape(-1, 2)
    return (e * e).sum(axis=1) - d_avd * d_avd


def h_chg(
    p: np.ndarray, pad: np.ndarray, E: float, E_min: float, K_chg: float, k_chg: float, d_chg: float
) -> float:
    """``h_chg = E − E_min − (K_chg/k_chg)(‖p_i − p̂_i‖ − d_chg)`` (eq. 10)."""
    return E - E_min - (K_chg / k_chg) * (math.hypot(float(p[0]) - float(pad[0]), float(p[1]) - float(pad[1])) - d_chg)


def energy_binds_within(h_chg: float, K_chg: float, beta_chg: float, lead_s: float) -> bool:
    """Whether the energy row (eq. 16) pulls the drone home within ``lead_s``.

    With u = 0 the row asks ``β₃ h_chg ≥ K_chg``: it binds once ``h_chg < K_chg/β₃``, and h_chg
    falls by K_chg a second. A holder hovering over its object is pulled off it from then on.
    """
    return h_chg <= K_chg * (1.0 / beta_chg + lead_s)


def fence_distances(p: np.ndarray, field: Field, margin: float) -> np.ndarray:
    """Distance from ``p`` to each side of Q shrunk by ``margin``: (west, east, south, north)."""
    x, y = float(p[0]), float(p[1])
    return np.array(
        [
            x - (field.x_min + margin),
            (field.x_max - margin) - x,
            y - (field.y_min + margin),
            (field.y_max - margin) - y,
        ]
    )


def sweep_bound(area: float, n: int, R: float, v: float, b: float, growth: float) -> float:
    """``J_ub``: the best J that ``n`` drones at speed ``v`` can hold (docs/design.md §7).

    A perfect sweep with instant cleaning: ``J_ub = −|b| (c/δ_g)(x − 1 + e^(−x))`` with
    ``c = 2Rvn`` and ``x = δ_g A_u / c``, ``A_u = |Q| − nπR²``. Any γ above it cannot be held.
    """
    if n <= 0 or v <= 0:
        return -math.inf
    uncovered = max(area - n * math.pi * R * R, 0.0)
    c = 2.0 * R * v * n
    x = growth * uncovered / c
    return -abs(b) * (c / growth) * (x - 1.0 + math.exp(-x))


def J_bound(area: float, search: SearchParams) -> float:
    """``|J| ≤ (R² + |b|) |Q|`` for any φ in [0, 1] (eq. 5): how low J, and so γ, can be."""
    return (search.R**2 + abs(search.b)) * area


def xi_bound(area: float, search: SearchParams) -> float:
    """``|ξ_i|`` for any φ in [0, 1], any cell and any level a field allows (term by term of ``xi``).

    A cell lies in the footprint (area ≤ πR², ∫‖q − p‖² φ ≤ πR⁴/2 ≤ πR⁴), n ≥ 1 and
    |γ| ≤ ``J_bound``: a larger ξ in a message is not one the field can produce.
    """
    k, b, rd, rg = search.k, abs(search.b), search.rates.decay, search.rates.growth
    disk = math.pi * search.R**2
    rate = rg + abs(k - rg)  # bounds δ_g + (k − δ_g) φ
    return abs(rd - k) * disk * search.R**2 + b * rate * (area + disk) + k * J_bound(area, search)


def a2_bound(search: SearchParams) -> float:
    """``‖∂J/∂p_i‖²`` for any φ in [0, 1]: ‖2 ∫(q − p)φ‖ ≤ 2πR³ and the arc term ≤ (R² + |b|) 2πR."""
    R = search.R
    a = 2.0 * math.pi * R**3 + (R**2 + abs(search.b)) * 2.0 * math.pi * R
    return a * a
