"""φ around the drone, put together from the tiles the ground station sends.

The companion keeps only the tiles it subscribed to (those meeting a disk around it,
``Tiling.near``) and cuts the window its cell integrals need out of them, so what it holds
and receives does not grow with the field.
"""

from __future__ import annotations

import threading

import numpy as np

from gammawatch.field import Field, Window
from gammawatch.protocol import PhiPatch, Tiling


class LocalPhi:
    """The latest tiles by index; safe to fill from Zenoh callback threads."""

    def __init__(self, tiling: Tiling) -> None:
        self.tiling = tiling
        self.field: Field = tiling.field
        self._lock = threading.Lock()
        self._tiles: dict[tuple[int, int], tuple[float, int, np.ndarray]] = {}  # (t, epoch, φ)

    def put(self, patch: PhiPatch) -> None:
        m = patch.message
        key = (m.tx, m.ty)
        with self._lock:
            old = self._tiles.get(key)
            if old is None or (m.epoch, m.t) >= (old[1], old[0]):  # never go back in time
                self._tiles[key] = (m.t, m.epoch, patch.phi)

    def keep_only(self, tiles: set[tuple[int, int]]) -> None:
        with self._lock:
            for key in set(self._tiles) - tiles:
                del self._tiles[key]

    def window(self, p: np.ndarray, R: float, now: float, max_age: float) -> tuple[Window, np.ndarray] | None:
        """The window around ``p`` filled from tiles no older than ``max_age``; None if any is missing."""
        w = self.field.window(p, R)
        if w.shape[0] == 0 or w.shape[1] == 0:
            return None
        out = np.empty(w.shape)
        c = self.tiling.cells
        with self._lock:
            for ty in range(w.iy0 // c, (w.iy1 - 1) // c + 1):
                for tx in range(w.ix0 // c, (w.ix1 - 1) // c + 1):
                    tile = self._tiles.get((tx, ty))
                    if tile is None or now - tile[0] > max_age:
                        return None
                    tw = self.tiling.window(tx, ty)
                    y0, y1 = max(w.iy0, tw.iy0), min(w.iy1, tw.iy1)
                    x0, x1 = max(w.ix0, tw.ix0), min(w.ix1, tw.ix1)
                    out[y0 - w.iy0 : y1 - w.iy0, x0 - w.ix0 : x1 - w.ix0] = tile[2][
                        y0 - tw.iy0 : y1 - tw.iy0, x0 - tw.ix0 : x1 - tw.ix0
                    ]
        return w, out
