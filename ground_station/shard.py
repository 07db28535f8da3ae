"""A ground station in shards: each integrates φ over one band of Q (docs/design.md §2, "Shards").

``python -m gammawatch.ground_station --config FILE --shard K/N`` runs shard K of N. The field's
tile rows are cut into N contiguous bands, one per shard; shard K integrates eq. 6 over its
band only, from the drones whose footprint reaches into it, and publishes that band's tiles.
J (eq. 5) and ∫_Q φ are sums over cells, so each shard's parts sum to the whole: every shard
but 0 puts its parts (``Partial``) on ``shard/<K>/partial`` each tick, and shard 0, the
elected one, adds them to its own and publishes the globals, runs the record, the rota and the
operator's commands, as the single station does. The sum equals the unsharded station's to
round-off for partials of the same instant; live, each partial is at most ``ground.max_age``
old, one tick or two.

A shard whose partial is missing or stale counts at the least its band can hold,
``J_k ≥ −(R² + |b|)|Q_k|`` (``certificate.J_bound``), so that the globals never claim J ≥ γ
that the missing band might break; shard 0 logs and records when a shard goes missing and when
it is back. Its band's tiles go stale for the companions there, which then hold as
for a lost station, and only there. A shard restarts from its own snapshot of its band.

Every shard follows shard 0's epoch (its globals): companions believe tiles of the epoch they
follow, and a shard that has not heard shard 0 yet publishes nothing.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gammawatch.certificate import J_bound
from gammawatch.errors import ConfigError
from gammawatch.field import Field, Window
from gammawatch.params import SearchParams
from gammawatch.protocol import Partial, Tiling
from gammawatch.protocol.validation import MAX_SHARDS

_SPEC = re.compile(r"([0-9]{1,3})/([0-9]{1,3})")


@dataclass(frozen=True, slots=True)
class Shard:
    """Shard ``k`` of ``n`` (0-based): ``Shard(0, 1)`` is the whole station."""

    k: int = 0
    n: int = 1

    def __post_init__(self) -> None:
        if not (1 <= self.n <= MAX_SHARDS and 0 <= self.k < self.n):
            raise ConfigError(f"--shard {self.k}/{self.n}: need 0 ≤ K < N ≤ {MAX_SHARDS}")

    @classmethod
    def parse(cls, text: str) -> Shard:
        """``"K/N"``, as ``--shard`` gives it."""
        match = _SPEC.fullmatch(text.strip())
        if match is None:
            raise ConfigError(f"--shard {text!r}: expected K/N, shard K (from 0) of N")
        return cls(int(match[1]), int(match[2]))

    @property
    def elected(self) -> bool:
        """Shard 0 sums the parts and speaks for the station (globals, record, rota, commands)."""
        return self.k == 0

    def __str__(self) -> str:
        return f"{self.k}/{self.n}"

    def path(self, path: Path) -> Path:
        """A file of this shard's band (its snapshot): ``phi.snapshot`` → ``phi.shard1of4.snapshot``."""
        return path if self.n == 1 else path.with_name(f"{path.stem}.shard{self.k}of{self.n}{path.suffix}")

    def record(self, path: Path) -> Path:
        """Its mission record: the deployment's for shard 0, which speaks for the station (the
        dashboard, the report and the mission figures read it), one of its own beside it for the others."""
        return path if self.elected else self.path(path)


@dataclass(frozen=True, slots=True)
class Region:
    """The band of Q a shard integrates: tile rows ``[ty0, ty1)``, cell rows ``[iy0, iy1)``.

    ``field`` is the band as a field of its own, on the same grid: its cell ``(iy, ix)`` is
    the whole field's ``(iy0 + iy, ix)``. It names the band (its snapshot's fingerprint and
    shape) and bounds it; the integrator works on the whole field's centres (``rows``).
    """

    whole: Field
    tiling: Tiling
    ty0: int
    ty1: int

    @classmethod
    def of(cls, shard: Shard, tiling: Tiling) -> Region:
        """The shard's contiguous share of the tile rows, as even as whole rows allow."""
        rows = tiling.shape[0]
        if shard.n > rows:
            raise ConfigError(f"{shard.n} shards for {rows} rows of tiles: at most one shard per row")
        return cls(tiling.field, tiling, shard.k * rows // shard.n, (shard.k + 1) * rows // shard.n)

    @property
    def iy0(self) -> int:
        return self.ty0 * self.tiling.cells

    @property
    def iy1(self) -> int:
        return min(self.ty1 * self.tiling.cells, self.whole.ny)

    @property
    def rows(self) -> tuple[int, int]:
        """Its cell rows of the whole field, as ``DensityIntegrator`` takes them."""
        return (self.iy0, self.iy1)

    @property
    def field(self) -> Field:
        f = self.whole
        if (self.iy0, self.iy1) == (0, f.ny):  # the whole field, its fingerprint (snapshots) included
            return f
        return Field(f.x_min, f.x_max, f.y_min + self.iy0 * f.res, f.y_min + self.iy1 * f.res, f.res)

    def tiles(self) -> list[tuple[int, int]]:
        return [(tx, ty) for tx, ty in self.tiling.all() if self.ty0 <= ty < self.ty1]

    def owns(self, tile: tuple[int, int]) -> bool:
        return self.ty0 <= tile[1] < self.ty1

    def window(self, tile: tuple[int, int]) -> Window:
        """The cells of ``tile`` in the band's own grid."""
        w = self.tiling.window(*tile)
        return Window(w.ix0, w.ix1, w.iy0 - self.iy0, w.iy1 - self.iy0)

    def heard_rows(self, radius: float) -> range:
        """The rows of regions (tile rows, ``Tiling.region_of``) whose drones may come within
        ``radius`` of the band in y: the states this shard subscribes to (``Keys.states_in_row``)."""
        f, side, nty = self.whole, self.tiling.cells * self.whole.res, self.tiling.shape[0]
        lo = np.floor((self.iy0 * f.res - radius) / side)
        hi = np.floor((self.iy1 * f.res + radius) / side)
        return range(max(int(lo), 0), min(int(hi), nty - 1) + 1)

    def reaching(self, positions: np.ndarray, R: float) -> np.ndarray:
        """The positions whose footprint (radius R) may cover a cell of the band: within R of it
        in y. A drone further off is further than R from every cell here, so it neither covers
        one nor is the nearest covering one (``integrator.footprints``)."""
        p = np.asarray(positions, dtype=float).reshape(-1, 2)
        f = self.field
        return p[(p[:, 1] >= f.y_min - R) & (p[:, 1] <= f.y_max + R)]


@dataclass(frozen=True, slots=True)
class Parts:
    """The additive global terms over a set of bands: eq. 5's J and ∫φ, and the area they cover."""

    J: float
    phi_total: float
    area: float

    @classmethod
    def of(cls, partial: Partial) -> Parts:
        return cls(partial.J, partial.phi_total, partial.area)

    def __add__(self, other: Parts) -> Parts:
        return Parts(self.J + other.J, self.phi_total + other.phi_total, self.area + other.area)


def least(area: float, search: SearchParams) -> Parts:
    """What a band of ``area`` whose partial is missing counts as: the least J any φ there gives
    (eq. 5 with φ = 1 and every cell at R or uncovered), and φ = 1 throughout."""
    return Parts(-J_bound(area, search), area, area)


def band_areas(shard_count: int, tiling: Tiling) -> list[float]:
    """|Q_k| of each shard's band."""
    return [Region.of(Shard(k, shard_count), tiling).field.area for k in range(shard_count)]
