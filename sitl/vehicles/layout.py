"""Where the simulated world is: the field, its geodetic origin, the drones' pads, the mission altitude.

The simulator keeps every vehicle in the field's local ENU frame and reports geodetic positions
converted with pymap3d from ``origin`` (docs/design.md §1: no hand-written earth maths).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d

from gammawatch.config import Deployment, Origin
from gammawatch.errors import ConfigError
from gammawatch.field import Field

DEFAULT_FIELD = Field(x_min=-2.0, x_max=2.0, y_min=-2.0, y_max=2.0, res=0.05)
# m between pads at the controller's defaults (Deployment.pad_spacing says why)
PAD_SPACING = Deployment().pad_spacing()


@dataclass(frozen=True, slots=True)
class Pad:
    """A drone's charging pad, and the heading the drone rests at on it (degrees, 0 north)."""

    x: float
    y: float
    yaw_deg: float = 0.0


@dataclass(frozen=True, slots=True)
class Layout:
    pads: tuple[Pad, ...]
    field: Field = DEFAULT_FIELD
    origin: Origin = Origin()
    altitude: float = 1.2  # mission altitude above the pads (m)
    pad_radius: float = 0.15  # a drone landed within this of its pad's centre charges

    def __post_init__(self) -> None:
        if not self.pads:
            raise ConfigError("a layout needs at least one pad (one per drone)")
        if not (math.isfinite(self.altitude) and self.altitude > 0):
            raise ConfigError(f"mission altitude must be positive, got {self.altitude!r}")
        if not (math.isfinite(self.pad_radius) and self.pad_radius > 0):
            raise ConfigError(f"pad radius must be positive, got {self.pad_radius!r}")
        f = self.field
        for k, pad in enumerate(self.pads):
            if not (f.x_min <= pad.x <= f.x_max and f.y_min <= pad.y <= f.y_max):
                raise ConfigError(f"pad {k} at ({pad.x:g}, {pad.y:g}) lies outside the field")
            for j, other in enumerate(self.pads[:k]):
                if math.hypot(pad.x - other.x, pad.y - other.y) < 2 * self.pad_radius:
                    raise ConfigError(f"pads {j} and {k} overlap (closer than twice the pad radius)")

    @classmethod
    def along_edge(
        cls,
        drones: int,
        field: Field = DEFAULT_FIELD,
        origin: Origin = Origin(),
        altitude: float = 1.2,
        margin: float = 0.4,
        spacing: float = PAD_SPACING,
    ) -> Layout:
        """``drones`` pads evenly spaced along the field's southern edge, ``margin`` inside it;
        when they would come closer than ``spacing``, half of them along the northern edge.

        ``spacing``: at least the deployment's ``pad_spacing()``, below which its config refuses
        the pads (``along_edge_of`` lays them at it).
        """
        if drones < 1:
            raise ConfigError(f"the number of drones must be >= 1, got {drones}")
        x0, x1 = field.x_min + margin, field.x_max - margin
        if x1 < x0:
            raise ConfigError(f"the field is too narrow for pads {margin:g} m inside its edges")

        def row(n: int, y: float) -> list[Pad]:
            step = (x1 - x0) / (n - 1) if n > 1 else 0.0
            return [Pad(x0 + k * step, y) for k in range(n)] if n > 1 else [Pad((x0 + x1) / 2, y)]

        def fits(n: int) -> bool:
            return n <= 1 or (x1 - x0) / (n - 1) >= spacing

        south = drones if fits(drones) else math.ceil(drones / 2)
        if not (fits(south) and fits(drones - south)):
            raise ConfigError(
                f"no room for {drones} pads {spacing:g} m apart along the southern and northern edges of the field"
            )
        pads = row(south, field.y_min + margin) + (row(drones - south, field.y_max - margin) if drones > south else [])
        return cls(pads=tuple(pads), field=field, origin=origin, altitude=altitude)

    @classmethod
    def along_edge_of(cls, deployment: Deployment, drones: int) -> Layout:
        """``drones`` pads along the edges of ``deployment``'s field, at its own pad spacing: the
        demo's and ``ground_station plan``'s fleets."""
        return cls.along_edge(drones, field=deployment.field.grid(), spacing=deployment.pad_spacing())

    @classmethod
    def from_deployment(cls, deployment: Deployment) -> Layout:
        """The world a deployment config describes: its field, origin, drones' pads and altitude."""
        pads = tuple(Pad(*drone.pad) for drone in deployment.drones)
        return cls(
            pads=pads,
            field=deployment.field.grid(),
            origin=deployment.field.origin,
            altitude=deployment.companion.altitude,
            # the paper's model: a drone within d_chg of its station charges (Section 3)
            pad_radius=deployment.controller.d_chg,
        )

    def geodetic(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """(lat, lon, alt) of the local ENU point (x, y, z)."""
        o = self.origin
        lat, lon, alt = pymap3d.enu2geodetic(x, y, z, o.lat, o.lon, o.alt)
        return float(lat), float(lon), float(alt)

    def local(self, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        """The local ENU point of a geodetic position (the inverse of ``geodetic``)."""
        o = self.origin
        x, y, z = pymap3d.geodetic2enu(lat, lon, alt, o.lat, o.lon, o.alt)
        return float(x), float(y), float(z)
