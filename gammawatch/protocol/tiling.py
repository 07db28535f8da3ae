"""The field cut into square tiles of ``cells × cells`` (the last row and column may be smaller).

A companion needs φ only where its own cell integrals read it (``cells.cell_integrals``
reads the cells within ``R`` of ``p_i`` and the cells nearest to points one cell either side
of its arc, all within ``R + √2·res``), so it subscribes to the tiles that meet that disk; their number does not
depend on the size of the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..field import Field, Window
from .keys import Keys

# m: how far outside its key's region a state may lie (``Tiling.holds``): between two states at
# 20 Hz a drone moves 0.015 m at the paper's u_max, 0.1 m at the ground station's max_speed
# (2 m/s, the fastest state it takes as plausible)
CROSSING_M = 0.1


@dataclass(frozen=True, slots=True)
class Tiling:
    field: Field
    cells: int  # tile side in cells

    def __post_init__(self) -> None:
        if not (isinstance(self.cells, int) and 1 <= self.cells <= 1024):
            raise ConfigError(f"ground.tile_cells must be an integer in 1..1024, got {self.cells!r}")

    @property
    def shape(self) -> tuple[int, int]:
        """Tiles along (y, x): ``(nty, ntx)``."""
        return (math.ceil(self.field.ny / self.cells), math.ceil(self.field.nx / self.cells))

    def contains(self, tx: int, ty: int) -> bool:
        nty, ntx = self.shape
        return 0 <= tx < ntx and 0 <= ty < nty

    def window(self, tx: int, ty: int) -> Window:
        """The cells of tile ``(tx, ty)``."""
        c = self.cells
        return Window(
            tx * c, min((tx + 1) * c, self.field.nx), ty * c, min((ty + 1) * c, self.field.ny)
        )

    def region_of(self, p: tuple[float, float] | np.ndarray) -> tuple[int, int]:
        """The tile a position lies in, clamped to the grid (a drone up to ``outside_slack``
        outside Q is in an edge tile): the region chunk of its state's key (``Keys.state``).
        Sender and receiver compute it from the same floats, so they agree exactly."""
        f, side = self.field, self.cells * self.field.res
        nty, ntx = self.shape
        tx = min(max(math.floor((float(p[0]) - f.x_min) / side), 0), ntx - 1)
        ty = min(max(math.floor((float(p[1]) - f.y_min) / side), 0), nty - 1)
        return tx, ty

    def holds(self, region: tuple[int, int], p: tuple[float, float] | np.ndarray) -> bool:
        """Whether a state at ``p`` may go under ``region``'s key: ``p`` lies in it, or within
        ``CROSSING_M`` of it (edge tiles reach beyond Q, as in ``region_of``). A drone puts its
        first state past a region's edge under the region it left, so that those who hear only
        that region see where it went rather than take it for silent (``companion.hearing``)."""
        if self.region_of(p) == region:
            return True
        f, side = self.field, self.cells * self.field.res
        nty, ntx = self.shape
        tx, ty = region
        if not self.contains(tx, ty):
            return False
        x, y = float(p[0]) - f.x_min, float(p[1]) - f.y_min
        gx = max(tx * side - x if tx > 0 else 0.0, x - (tx + 1) * side if tx < ntx - 1 else 0.0, 0.0)
        gy = max(ty * side - y if ty > 0 else 0.0, y - (ty + 1) * side if ty < nty - 1 else 0.0, 0.0)
        return gx * gx + gy * gy <= CROSSING_M * CROSSING_M

    def all(self) -> list[tuple[int, int]]:
        nty, ntx = self.shape
        return [(tx, ty) for ty in range(nty) for tx in range(ntx)]

    def near(self, p: np.ndarray, radius: float) -> list[tuple[int, int]]:
        """Tiles whose rectangle meets the disk of ``radius`` around ``p``, row by row (``(tx, ty)`` list)."""
        return sorted(self.near_any(np.asarray(p, dtype=float)[None, :2], radius), key=lambda t: (t[1], t[0]))

    def near_any(self, positions: np.ndarray, radius: float) -> set[tuple[int, int]]:
        """Tiles meeting the disk of ``radius`` around any of ``positions`` (n × 2), in one pass
        for all: the ground station's local tiles (one call per drone took 31 ms a tick with
        1000 drones, bench scale)."""
        p = np.asarray(positions, dtype=float).reshape(-1, 2)
        if not len(p):
            return set()
        f, side = self.field, self.cells * self.field.res
        nty, ntx = self.shape
        px, py = p[:, :1] - f.x_min, p[:, 1:] - f.y_min  # (n, 1)
        # the tiles each disk's bounding box spans, clipped to the field's
        span = np.arange(math.floor(2.0 * radius / side) + 2)
        tx = np.floor((px - radius) / side).astype(np.intp) + span
        ty = np.floor((py - radius) / side).astype(np.intp) + span
        in_x = (tx >= 0) & (tx <= ntx - 1) & (tx <= np.floor((px + radius) / side))
        in_y = (ty >= 0) & (ty <= nty - 1) & (ty <= np.floor((py + radius) / side))
        # distance from p to each tile rectangle, per axis (zero when p is within its span)
        gx = np.maximum(np.maximum(tx * side - px, px - (tx + 1) * side), 0.0)
        gy = np.maximum(np.maximum(ty * side - py, py - (ty + 1) * side), 0.0)
        hit = (gy[:, :, None] ** 2 + gx[:, None, :] ** 2 <= radius * radius) & in_y[:, :, None] & in_x[:, None, :]
        k, j, i = np.nonzero(hit)
        return set(zip(tx[k, i].tolist(), ty[k, j].tolist(), strict=True))

    def local_radius(self, R: float, margin: float = 0.0) -> float:
        """The disk a drone's own cell integrals read, widened by ``margin`` metres of travel."""
        return R + math.sqrt(2.0) * self.field.res + margin

    def state_key(self, keys: Keys, drone: str, p: tuple[float, float] | np.ndarray) -> str:
        """The key a drone at ``p`` puts its state on: its region's (``region_of``)."""
        return keys.state(drone, self.region_of(p))

    def keys_near(self, keys: Keys, p: np.ndarray, radius: float) -> list[str]:
        """The tile keys a companion at ``p`` subscribes to (one subscriber per key)."""
        return [keys.tile(tx, ty) for tx, ty in self.near(p, radius)]
