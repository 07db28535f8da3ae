"""The valid message of every kind on the wire, on its key: what the fuzzer and the flood corrupt.

Each is one the ``Validator`` of the default deployment (``Deployment()``: the paper's field,
drones d1-d3) accepts at the time it was made.
"""

from __future__ import annotations

import numpy as np

from gammawatch.config import Deployment
from gammawatch.protocol import (
    Ack,
    Command,
    Custody,
    CustodyAction,
    Detection,
    FieldSpec,
    Globals,
    Keys,
    Kind,
    Message,
    Partial,
    Quant,
    Snapshot,
    Tile,
    Tiling,
    Verb,
    encode_phi,
    search_spec,
)
from gammawatch.protocol.messages import Rota

from .states import drone_state


def valid(cfg: Deployment, kind: Kind, now: float) -> tuple[str, Message]:
    """A message of ``kind`` made at ``now`` that ``cfg``'s validator accepts then, and its key."""
    field, keys = cfg.field.grid(), Keys(cfg.mission)
    tiling = Tiling(field, cfg.ground.tile_cells)
    fp, spec = field.fingerprint(), search_spec(cfg.search.params())
    window = tiling.window(1, 0)
    match kind:
        case Kind.STATE:
            return tiling.state_key(keys, "d1", (0.0, 0.0)), drone_state(cfg, lambda: now)
        case Kind.DETECTION:
            return keys.detection("d2"), Detection(field=fp, t=now, drone="d2", object="car", pos=(0.3, 0.2), confidence=0.9)
        case Kind.CUSTODY:
            return keys.custody("car"), Custody(
                field=fp, t=now, object="car", sender="d1", holder="d2", action=CustodyAction.HANDOVER, pos=(0.1, -0.4), since=now - 5,
            )
        case Kind.COMMAND:
            return keys.command("land"), Command(field=fp, t=now, verb=Verb.LAND, operator="op", drone="d3")
        case Kind.ACK:
            return keys.ack("d1"), Ack(field=fp, t=now, drone="d1", verb=Verb.PAUSE, command_t=now - 0.2, operator="op", ok=True)
        case Kind.GLOBALS:
            f, roster = cfg.field, cfg.limits().roster
            field_spec = FieldSpec(
                x_min=f.x_min, x_max=f.x_max, y_min=f.y_min, y_max=f.y_max, res=f.res,
                lat=f.origin.lat, lon=f.origin.lon, alt=f.origin.alt, hash=fp,
            )
            return keys.globals, Globals(
                field=fp, t=now, epoch=3, n=2, roster=roster.digest, airborne=roster.bits(["d1", "d2"]),
                phi_total=0.4 * field.area, area=field.area, J=-1.0, gamma=spec.gamma, J_ub=-0.5, field_spec=field_spec,
                search=spec, tile_cells=tiling.cells, paused=False, searching=roster.bits(["d1"]), sum_xi=0.1, sum_a2=0.2,
            )
        case Kind.ROTA:
            return keys.rota, Rota(field=fp, t=now, epoch=3, take_off=["d3"], go_home=["d1"])
        case Kind.TILE:
            phi = np.linspace(0.0, 1.0, window.shape[0] * window.shape[1]).reshape(window.shape)
            return keys.tile(1, 0), Tile(
                field=fp, t=now, epoch=3, ix0=window.ix0, iy0=window.iy0, nx=window.shape[1], ny=window.shape[0],
                quant=Quant.U8, data=encode_phi(phi, Quant.U8), tx=1, ty=0,
            )
        case Kind.PARTIAL:
            return keys.partial(1), Partial(
                field=fp, t=now, epoch=3, shard=1, shards=2, J=-1.0, phi_total=0.2 * field.area, area=0.5 * field.area,
                since=now - 60.0, resumed=True,
            )
        case Kind.SNAPSHOT:
            phi = np.full(field.shape, 0.25)
            return keys.snapshot, Snapshot(
                field=fp, t=now, epoch=3, ix0=0, iy0=0, nx=field.nx, ny=field.ny, quant=Quant.U16, data=encode_phi(phi, Quant.U16),
            )
    raise AssertionError(kind)
