"""The field Q, its grid of cells, and the local windows the per-drone maths works in.

Every integral of the model is a sum over cell centres times ``res**2`` (docs/design.md §2). Cell
``(iy, ix)`` has its centre at ``(x_min + (ix + 0.5) res, y_min + (iy + 0.5) res)``; arrays
over the field are indexed ``[iy, ix]`` (rows are y) so that they plot the right way up.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .errors import ConfigError

# A field side that is not a whole number of cells within this relative error is refused
# rather than silently rounded: the ground station and every companion must agree on
# the grid cell for cell.
_GRID_TOLERANCE = 1e-9


@dataclass(frozen=True, slots=True)
class Field:
    """``Q = [x_min, x_max] × [y_min, y_max]`` in the local ENU frame (metres), cells of side ``res``."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    res: float

    def __post_init__(self) -> None:
        for name in ("x_min", "x_max", "y_min", "y_max", "res"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"field.{name} must be a finite number, got {getattr(self, name)!r}")
        if self.res <= 0:
            raise ConfigError(f"field.res must be positive, got {self.res}")
        width, height = self.x_max - self.x_min, self.y_max - self.y_min
        if width < self.res or height < self.res:
            raise ConfigError(
                f"the field ({width:g} m × {height:g} m) is smaller than one cell (res = {self.res:g} m)"
            )
        for side, length in (("width", width), ("height", height)):
            cells = length / self.res
            if abs(cells - round(cells)) > _GRID_TOLERANCE * max(1.0, cells):
                raise ConfigError(
                    f"the field {side} {length:g} m is not a whole number of cells of {self.res:g} m "
                    f"({cells:.6g} cells): choose res so that it divides the field"
                )

    @property
    def nx(self) -> int:
        return round((self.x_max - self.x_min) / self.res)

    @property
    def ny(self) -> int:
        return round((self.y_max - self.y_min) / self.res)

    @property
    def shape(self) -> tuple[int, int]:
        """Shape of an array over the field, ``(ny, nx)``."""
        return (self.ny, self.nx)

    @property
    def area(self) -> float:
        """``|Q|`` as the grid sees it."""
        return self.nx * self.ny * self.res**2

    @property
    def cell_area(self) -> float:
        return self.res**2

    def xs(self, ix0: int = 0, ix1: int | None = None) -> np.ndarray:
        """x of the cell centres of columns ``ix0 .. ix1-1``."""
        return self.x_min + (np.arange(ix0, self.nx if ix1 is None else ix1) + 0.5) * self.res

    def ys(self, iy0: int = 0, iy1: int | None = None) -> np.ndarray:
        """y of the cell centres of rows ``iy0 .. iy1-1``."""
        return self.y_min + (np.arange(iy0, self.ny if iy1 is None else iy1) + 0.5) * self.res

    def contains(self, p: npt.ArrayLike, margin: float = 0.0) -> np.ndarray | bool:
        """Whether points ``p`` (``(..., 2)``) lie in Q shrunk by ``margin``."""
        p = np.asarray(p, dtype=float)
        inside = (
            (p[..., 0] >= self.x_min + margin)
            & (p[..., 0] <= self.x_max - margin)
            & (p[..., 1] >= self.y_min + margin)
            & (p[..., 1] <= self.y_max - margin)
        )
        return bool(inside) if inside.ndim == 0 else inside

    def window(self, p: np.ndarray, radius: float) -> Window:
        """The cells whose centres can lie within ``radius`` of ``p``, plus two cells of margin.

        The margin keeps the cell nearest to every point up to one cell outside the
        circle of that radius inside the window, so the edge-arc integrals (which look at φ
        just inside and just outside the arc) never need cells beyond it.
        """
        reach = radius + 2.0 * self.res
        ix0 = max(0, math.floor((p[0] - reach - self.x_min) / self.res))
        ix1 = min(self.nx, math.ceil((p[0] + reach - self.x_min) / self.res))
        iy0 = max(0, math.floor((p[1] - reach - self.y_min) / self.res))
        iy1 = min(self.ny, math.ceil((p[1] + reach - self.y_min) / self.res))
        return Window(ix0, max(ix0, ix1), iy0, max(iy0, iy1))

    def fingerprint(self) -> str:
        """A short hash of the grid: messages about another field are refused by it."""
        text = f"{self.x_min!r}:{self.x_max!r}:{self.y_min!r}:{self.y_max!r}:{self.res!r}"
        return hashlib.blake2s(text.encode(), digest_size=8).hexdigest()


@dataclass(frozen=True, slots=True)
class Window:
    """A rectangle of cells ``[iy0, iy1) × [ix0, ix1)`` of the field grid."""

    ix0: int
    ix1: int
    iy0: int
    iy1: int

    @property
    def slices(self) -> tuple[slice, slice]:
        """Index an array over the field with this to get the window (a view, no copy)."""
        return (slice(self.iy0, self.iy1), slice(self.ix0, self.ix1))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.iy1 - self.iy0, self.ix1 - self.ix0)
