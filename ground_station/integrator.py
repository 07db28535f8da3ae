"""The density φ integrated at a cost that does not grow with the field (docs/design.md §2).

An uncovered cell's φ is a closed-form function of time: ``1 − φ(t) = (1 − φ_c) e^(−δ_g (t − t_c))``
from the time ``t_c`` it was last covered and ``φ_c`` then. With a common reference ``t₀``
each uncovered cell keeps one number, ``w = (1 − φ_c) e^(δ_g (t_c − t₀))``, so that

    φ(t) = 1 − w e^(−δ_g (t − t₀))   and   ∫_{Q∖C} φ = res² (N_u − e^(−δ_g (t − t₀)) Σ w).

Covered cells keep φ itself and decay by ``e^(−δ_decay dt)``. A step therefore touches the
cells under footprints and those entering or leaving coverage: O(n (R/res)²). ``Σ w``
is a running sum updated on those transitions. ``w`` grows like ``e^(δ_g (t − t₀))``: before
that could overflow, ``rebase`` moves ``t₀`` to now (one pass over the field, every
``_REBASE_EXPONENT / δ_g`` seconds) and recomputes the sum, which also clears its rounding.

The result equals ``gammawatch.density.step_phi`` iterated on the full grid with the
coverage of each step's start (eq. 6 integrated exactly), to rounding.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import numpy as np

from gammawatch.field import Field, Window
from gammawatch.params import SearchParams

# δ_g (t − t₀) at which to rebase: w stays below e^60 ≈ 1e26, far from float64's 1e308,
# and a sum of millions of such terms is still exact to 1e-16 relative to its largest.
_REBASE_EXPONENT = 60.0


def footprints(
    field: Field, positions: np.ndarray, R: float, rows: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``C = ∪ B_i`` as flat cell indices (each once) and ``d(q)² = min_i ‖q − p_i‖²`` on them.

    ``rows``: only the cell rows ``[iy0, iy1)`` of the field (a shard's band), indexed from its
    first; the centres are the whole field's, so that a band's cells are the field's bit for bit.

    All drones at once, on a square stencil of ``2⌈R/res⌉ + 3`` cells around each drone's
    cell. A cell is listed by the drone nearest to it (the lower index on a tie), so the
    lists of the drones are disjoint without a pass over the field; only drones within 2R
    of each other can share a cell, so only those pairs are compared. Centres and distances
    are computed as ``density.nearest_sq_distance`` does: the set is the reference's cell
    for cell.
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    iy0, iy1 = (0, field.ny) if rows is None else rows
    half = math.ceil(R / field.res) + 1
    offsets = np.arange(-half, half + 1)
    ix = np.floor((p[:, 0] - field.x_min) / field.res).astype(np.intp)[:, None] + offsets  # (n, S)
    iy = np.floor((p[:, 1] - field.y_min) / field.res).astype(np.intp)[:, None] + offsets
    cx = field.x_min + (ix + 0.5) * field.res  # cell centres
    cy = field.y_min + (iy + 0.5) * field.res

    def sq_distance(rows: np.ndarray, of: np.ndarray) -> np.ndarray:
        """``‖q − p_of‖²`` on the stencils of drones ``rows``: ``(len, S, S)``, [drone, row, column]."""
        return (cy[rows] - p[of, 1:])[:, :, None] ** 2 + (cx[rows] - p[of, :1])[:, None, :] ** 2

    everyone = np.arange(len(p))
    d2 = sq_distance(everyone, everyone)
    mine = (
        (d2 <= R * R)
        & ((iy >= iy0) & (iy < iy1))[:, :, None]
        & ((ix >= 0) & (ix < field.nx))[:, None, :]
    )
    gap = p[:, None, :] - p[None, :, :]
    i, j = np.nonzero((np.einsum("ijk,ijk->ij", gap, gap) <= 4.0 * R * R) & (everyone[:, None] != everyone))
    if len(i):
        # a drone's stencil loses the cells a nearer drone takes (or an equally near one of lower
        # index). i is sorted, one run of pairs per drone: taken a pair per drone at a time, each
        # round is one update of distinct stencils (reducing every pair at once took a fifth of a
        # shard's tick with 1000 drones, bench scale)
        starts = np.flatnonzero(np.r_[True, i[1:] != i[:-1]])
        runs = np.diff(np.r_[starts, len(i)])
        for k in range(int(runs.max())):
            pair = starts[runs > k] + k
            a, b = i[pair], j[pair]
            other, own = sq_distance(a, b), d2[a]
            mine[a] &= ~((other < own) | ((other == own) & (b < a)[:, None, None]))
    flat = (iy - iy0)[:, :, None] * field.nx + ix[:, None, :]
    return flat[mine], d2[mine]


class DensityIntegrator:
    """φ over Q at time ``t`` under the coverage ``C`` of the last ``cover`` call.

    ``cover(positions)`` sets ``C`` at the current time; ``advance(t)`` integrates eq. 6 to
    ``t`` with ``C`` held; ``J``, ``phi_total`` and ``phi_block`` read the current state.
    """

    def __init__(
        self, field: Field, search: SearchParams, phi0: float | np.ndarray, t: float, rows: tuple[int, int] | None = None,
    ) -> None:
        """``rows``: integrate the cell rows ``[iy0, iy1)`` of ``field`` only (a shard's band,
        ``ground_station.shard``); ``phi0`` and every array read are the band's."""
        self.field, self.search = field, search
        self.rows = (0, field.ny) if rows is None else rows
        if not 0 <= self.rows[0] < self.rows[1] <= field.ny:
            raise ValueError(f"rows {self.rows} outside the field's 0..{field.ny}")
        self.shape = (self.rows[1] - self.rows[0], field.nx)
        self._growth, self._decay = search.rates.growth, search.rates.decay
        size = self.shape[0] * self.shape[1]
        phi = np.broadcast_to(np.asarray(phi0, dtype=float), self.shape).reshape(-1)
        if not (np.all(np.isfinite(phi)) and phi.min() >= 0.0 and phi.max() <= 1.0):
            raise ValueError("φ₀ must lie in [0, 1] everywhere")
        self.t = self._t0 = float(t)
        # state: φ on covered cells, w on uncovered ones (all uncovered to begin with)
        self._state = 1.0 - phi
        self._covered = np.zeros(size, dtype=bool)
        self._cov_idx = np.zeros(0, dtype=np.intp)
        self._cov_d2 = np.zeros(0)
        self._w_sum = float(self._state.sum())

    # --- the step

    def cover(self, positions: np.ndarray) -> None:
        """Set ``C = ∪ B_i`` for the airborne drones at ``positions`` (``(n, 2)``) at time ``t``."""
        cells, cell_d2 = footprints(self.field, positions, self.search.R, self.rows)

        scale = math.exp(self._growth * (self.t - self._t0))  # e^(δ_g (t − t₀))
        was = self._covered[cells]
        self._covered[self._cov_idx] = False
        self._covered[cells] = True  # the new C; old cells now unmarked are leaving it
        leaving = self._cov_idx[~self._covered[self._cov_idx]]
        entering = cells[~was]
        # leaving coverage: φ → w = (1 − φ) e^(δ_g (t − t₀))
        w_out = (1.0 - self._state[leaving]) * scale
        self._state[leaving] = w_out
        # entering coverage: w → φ = 1 − w e^(−δ_g (t − t₀))
        w_in = self._state[entering]
        self._state[entering] = 1.0 - w_in / scale
        self._w_sum += float(w_out.sum()) - float(w_in.sum())
        self._cov_idx, self._cov_d2 = cells, cell_d2

    def advance(self, t: float) -> None:
        """Integrate eq. 6 exactly from ``self.t`` to ``t`` with the coverage held."""
        dt = t - self.t
        if dt < 0:
            raise ValueError(f"time runs forward: {t} < {self.t}")
        self._state[self._cov_idx] *= math.exp(-self._decay * dt)
        self.t = float(t)
        if self._growth * (self.t - self._t0) > _REBASE_EXPONENT:
            self.rebase()

    def rebase(self) -> None:
        """Move the reference time ``t₀`` to now (O(field), rare); recompute ``Σ w`` exactly."""
        uncovered = ~self._covered
        np.multiply(self._state, math.exp(-self._growth * (self.t - self._t0)), out=self._state, where=uncovered)
        self._t0 = self.t
        self._w_sum = float(np.sum(self._state, where=uncovered))

    def copy(self) -> DensityIntegrator:
        """An independent copy (a memcpy of the state: cheaper than materialising φ)."""
        twin = copy.copy(self)
        twin._state, twin._covered = self._state.copy(), self._covered.copy()
        return twin

    # --- what it reads

    @property
    def n_covered(self) -> int:
        return len(self._cov_idx)

    def _uncovered_sum(self) -> float:
        """``Σ_{Q∖C} φ`` over cells (not yet times res²)."""
        n_uncovered = self._state.size - len(self._cov_idx)
        return n_uncovered - self._w_sum * math.exp(-self._growth * (self.t - self._t0))

    def phi_total(self) -> float:
        """``∫_Q φ``."""
        return (float(self._state[self._cov_idx].sum()) + self._uncovered_sum()) * self.field.cell_area

    def J(self) -> float:
        """``J = −∫_C d² φ + b ∫_{Q∖C} φ`` (eq. 5), from the footprint cells and the running sum."""
        # multiply-and-sum rather than BLAS's dot: its threads cost more than they save here
        watched = float(np.sum(self._cov_d2 * self._state[self._cov_idx]))
        return (-watched + self.search.b * self._uncovered_sum()) * self.field.cell_area

    def phi_block(self, window: Window) -> np.ndarray:
        """φ over ``window`` (a new array)."""
        return self.phi_stack([window])[0]

    def phi_stack(self, windows: Sequence[Window]) -> np.ndarray:
        """φ over windows of one shape, as a ``(k, ny, nx)`` stack (a tick's tiles in one pass)."""
        state2d, covered2d = self._state.reshape(self.shape), self._covered.reshape(self.shape)
        state = np.stack([state2d[w.slices] for w in windows])
        covered = np.stack([covered2d[w.slices] for w in windows])
        return np.where(covered, state, 1.0 - state * math.exp(-self._growth * (self.t - self._t0)))

    def phi(self) -> np.ndarray:
        """φ over the whole field, or band (O(field): for snapshots and the full map, not per step)."""
        return self.phi_block(Window(0, self.shape[1], 0, self.shape[0]))
