"""φ around the drone, put together from the tiles the ground station sends.

The companion keeps only the tiles it subscribed to (those meeting a disk around it,
``Tiling.near``) and cuts the window its cell integrals need out of them, so what it holds
and receives does not grow with the field.

A tile is believed only if eq. 6 could have taken the tile it replaces to it: in a span
``s`` a cell's φ falls at most to ``φ e^(−δ_decay s)`` (watched all along) and rises at most
to ``1 − (1 − φ) e^(−δ_growth s)`` (unwatched all along). The span is the lesser of the
sender's and the receiver's, so neither a forged ``t`` nor a delay widens it; a φ ≡ 0 or
φ ≡ 1 forged over a real map is refused as implausible.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from gammawatch.field import Field, Window
from gammawatch.params import Rates
from gammawatch.protocol import Dropped, DropReason, PhiPatch, Quant, Tile, Tiling

# s added to the span of two tiles: publication jitter, and a tile sent twice in one tick
_SPAN_SLACK = 0.1
_QUANT_STEP = {Quant.U8: 1.0 / 255.0, Quant.U16: 1.0 / 65535.0}


@dataclass(frozen=True, slots=True)
class _Held:
    t: float  # the station's time of it
    recv: float  # monotonic time it arrived
    phi: np.ndarray
    age: float = 0.0  # how old it was when it arrived (s, by this receiver's wall clock)


class LocalPhi:
    """The latest tiles of the followed epoch by index; safe to fill from Zenoh callback threads."""

    def __init__(self, tiling: Tiling, rates: Rates) -> None:
        self.tiling, self.rates = tiling, rates
        self.field: Field = tiling.field
        self._lock = threading.Lock()
        self._tiles: dict[tuple[int, int], _Held] = {}
        self._epoch: int | None = None

    def put(self, patch: PhiPatch, epoch: int | None, recv: float, age: float = 0.0) -> Dropped | None:
        """Keep ``patch`` if it is of the followed ``epoch`` and plausible; else why not.

        ``recv``: monotonic time of arrival; ``age``: the tile's age then (receiver's wall clock
        less its t), which the validator has already bounded by ``ground.max_age``.
        """
        m = patch.message
        if not isinstance(m, Tile):  # a snapshot has no place among the tiles
            return Dropped(DropReason.KEY, f"a {type(m).__name__} where a tile was expected")
        if m.epoch != epoch:
            return Dropped(DropReason.MISMATCH, f"tile of epoch {m.epoch}, following {epoch}")
        key = (m.tx, m.ty)
        with self._lock:
            if epoch != self._epoch:  # a restarted station: its map starts afresh
                self._tiles, self._epoch = {}, epoch
            old = self._tiles.get(key)
            if old is not None:
                if m.t < old.t:
                    return Dropped(DropReason.ORDER, f"tile of t = {m.t:.3f} after {old.t:.3f}")
                why = self._implausible(old, patch.phi, m.t, recv, _QUANT_STEP[Quant(m.quant)])
                if why is not None:
                    return Dropped(DropReason.IMPLAUSIBLE, why)
            self._tiles[key] = _Held(m.t, recv, patch.phi, age)
            return None

    def _implausible(self, old: _Held, phi: np.ndarray, t: float, recv: float, step: float) -> str | None:
        # the time φ can have moved in: what the station says, but no more than this receiver saw
        # pass since the old tile was made (its arrival, plus how old it already was then: a
        # receiver that fell behind takes a backlog of tiles in a burst, and the old one was late);
        # a sender that stamps tiles old to gain time gains it once, not per tile (docs/design.md §10)
        span = max(0.0, min(t - old.t, recv - old.recv + max(0.0, old.age))) + _SPAN_SLACK
        tol = 2.0 * step  # both tiles were quantised
        low = old.phi * math.exp(-self.rates.decay * span) - tol  # eq. 6, watched throughout
        high = 1.0 - (1.0 - old.phi) * math.exp(-self.rates.growth * span) + tol  # unwatched
        bad = (phi < low) | (phi > high)
        if bad.any():
            return f"{int(bad.sum())} cells changed faster than eq. 6 allows in {span:.3f} s"
        return None

    def keep_only(self, tiles: set[tuple[int, int]]) -> None:
        with self._lock:
            for key in set(self._tiles) - tiles:
                del self._tiles[key]

    def window(self, p: np.ndarray, R: float, now: float, max_age: float) -> tuple[Window, np.ndarray] | None:
        """The window around ``p`` from tiles received no more than ``max_age`` before ``now``
        (monotonic); None if any is missing."""
        w = self.field.window(p, R)
        if w.shape[0] == 0 or w.shape[1] == 0:
            return None
        out = np.empty(w.shape)
        c = self.tiling.cells
        with self._lock:
            for ty in range(w.iy0 // c, (w.iy1 - 1) // c + 1):
                for tx in range(w.ix0 // c, (w.ix1 - 1) // c + 1):
                    tile = self._tiles.get((tx, ty))
                    if tile is None or now - tile.recv > max_age:
                        return None
                    tw = self.tiling.window(tx, ty)
                    y0, y1 = max(w.iy0, tw.iy0), min(w.iy1, tw.iy1)
                    x0, x1 = max(w.ix0, tw.ix0), min(w.ix1, tw.ix1)
                    out[y0 - w.iy0 : y1 - w.iy0, x0 - w.ix0 : x1 - w.ix0] = tile.phi[
                        y0 - tw.iy0 : y1 - tw.iy0, x0 - tw.ix0 : x1 - tw.ix0
                    ]
        return w, out
