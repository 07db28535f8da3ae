"""What the ground station puts on the wire: φ tiles, the snapshot reply and the globals.

Tiles near drones go out at the control rate (the tiles meeting each airborne drone's
``Tiling.local_radius``, the same disk a companion subscribes to), every tile at the low
full-map rate. The bytes per second a companion receives depend on R/res and the tile
size, not on the field.
"""

from __future__ import annotations

from collections.abc import Iterable

import zenoh

from gammawatch.config import Deployment
from gammawatch.field import Window
from gammawatch.protocol import (
    FieldSpec,
    Globals,
    Keys,
    Partial,
    Quant,
    Snapshot,
    Tile,
    Tiling,
    encode,
    encode_phi,
    encode_phi_stack,
)
from gammawatch.protocol.messages import Rota

from .integrator import DensityIntegrator
from .shard import Region


def field_spec(cfg: Deployment) -> FieldSpec:
    f, o = cfg.field, cfg.field.origin
    return FieldSpec(
        x_min=f.x_min, x_max=f.x_max, y_min=f.y_min, y_max=f.y_max, res=f.res,
        lat=o.lat, lon=o.lon, alt=o.alt, hash=f.grid().fingerprint(),
    )


def tile_messages(
    integ: DensityIntegrator, tiling: Tiling, tiles: Iterable[tuple[int, int]], epoch: int, quant: Quant,
    region: Region | None = None,
) -> list[Tile]:
    """The tiles ``(tx, ty)`` of the current φ; those of one shape are quantised together.

    ``region``: ``integ`` holds that band of the field only (a shard's), and the tiles lie in it.
    """
    by_shape: dict[tuple[int, int], list[tuple[int, int, Window]]] = {}
    for tx, ty in tiles:
        w = tiling.window(tx, ty)
        by_shape.setdefault(w.shape, []).append((tx, ty, w))
    messages, field_hash = [], tiling.field.fingerprint()
    for group in by_shape.values():
        bands = [w if region is None else region.window((tx, ty)) for tx, ty, w in group]
        datas = encode_phi_stack(integ.phi_stack(bands), quant)
        messages += [
            Tile(
                field=field_hash, t=integ.t, epoch=epoch, tx=tx, ty=ty,
                ix0=w.ix0, iy0=w.iy0, nx=w.shape[1], ny=w.shape[0], quant=quant, data=data,
            )
            for (tx, ty, w), data in zip(group, datas, strict=True)
        ]
    return messages


def snapshot_message(integ: DensityIntegrator, epoch: int, quant: Quant) -> Snapshot:
    f = integ.field
    return Snapshot(
        field=f.fingerprint(), t=integ.t, epoch=epoch, ix0=0, iy0=0, nx=f.nx, ny=f.ny,
        quant=quant, data=encode_phi(integ.phi(), quant),
    )


class Publisher:
    """Puts tiles and globals on the ground station's session; counts the bytes it sent."""

    def __init__(
        self, session: zenoh.Session, keys: Keys, tiling: Tiling, quant: Quant, region: Region | None = None,
    ) -> None:
        self.session, self.keys, self.tiling, self.quant, self.region = session, keys, tiling, quant, region
        self._globals = session.declare_publisher(keys.globals)
        self._rota = session.declare_publisher(keys.rota)
        self.bytes_sent = 0

    def tiles(self, integ: DensityIntegrator, tiles: Iterable[tuple[int, int]], epoch: int) -> None:
        for tile in tile_messages(integ, self.tiling, tiles, epoch, self.quant, self.region):
            payload = encode(tile)
            self.session.put(self.keys.tile(tile.tx, tile.ty), payload)
            self.bytes_sent += len(payload)

    def globals(self, message: Globals) -> None:
        payload = encode(message)
        self._globals.put(payload)
        self.bytes_sent += len(payload)

    def partial(self, message: Partial) -> None:
        payload = encode(message)
        self.session.put(self.keys.partial(message.shard), payload)
        self.bytes_sent += len(payload)

    def rota(self, message: Rota) -> None:
        payload = encode(message)
        self._rota.put(payload)
        self.bytes_sent += len(payload)
