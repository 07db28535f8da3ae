"""Every Zenoh key expression of the mission (docs/design.md §9), built and parsed in one place.

Keys live under ``pss/<mission>/``. Ids that become key chunks (mission, drone, object,
command verb) are restricted to ``[A-Za-z0-9_-]``: a ``/``, ``*`` or ``$`` in an id would
change what a key expression matches.
"""

from __future__ import annotations

import re
from enum import StrEnum

from ..errors import ConfigError

ROOT = "pss"
_CHUNK = re.compile(r"[A-Za-z0-9_-]{1,64}")
_INDEX = re.compile(r"[0-9]{1,10}")  # a tile's index on a key: tiles of a grid fit int32
_CANONICAL_INDEX = re.compile(r"0|[1-9][0-9]{0,9}")  # as f"{int}" writes it: no leading zero


def valid_chunk(text: str) -> bool:
    """Whether ``text`` may stand as one chunk of a key (an id, a mission name, a verb)."""
    return isinstance(text, str) and _CHUNK.fullmatch(text) is not None


def require_chunk(what: str, text: str) -> str:
    if not valid_chunk(text):
        raise ConfigError(f"{what} {text!r} must be 1-64 characters of [A-Za-z0-9_-]")
    return text


class Kind(StrEnum):
    """What a key carries; the parsed arguments of each are listed beside it."""

    TILE = "tile"  # (tx, ty)
    GLOBALS = "globals"  # ()
    ROTA = "rota"  # (): the station's charging rota
    SNAPSHOT = "snapshot"  # ()
    STATE = "state"  # (drone id, tx, ty): the tile (region) its position lies in
    DETECTION = "detection"  # (drone id,)
    CUSTODY = "custody"  # (object id,)
    COMMAND = "command"  # (verb,)
    ACK = "ack"  # (drone id,): a companion's answer to a command
    PARTIAL = "partial"  # (shard index,): a ground-station shard's part of the globals


class Keys:
    """The keys of one mission: builders for publishers, wildcards for subscribers, a parser."""

    def __init__(self, mission: str) -> None:
        self.mission = require_chunk("mission name", mission)
        self.prefix = f"{ROOT}/{mission}/"

    # --- ground → all
    def tile(self, tx: int, ty: int) -> str:
        return f"{self.prefix}phi/tile/{tx}/{ty}"

    @property
    def tiles(self) -> str:
        return f"{self.prefix}phi/tile/*/*"

    @property
    def globals(self) -> str:
        return f"{self.prefix}globals"

    @property
    def snapshot(self) -> str:
        return f"{self.prefix}phi/snapshot"

    @property
    def rota(self) -> str:
        return f"{self.prefix}rota"

    # --- ground-station shard → the elected shard
    def partial(self, shard: int) -> str:
        return f"{self.prefix}shard/{int(shard)}/partial"

    @property
    def partials(self) -> str:
        return f"{self.prefix}shard/*/partial"

    # --- companion → the drones and the stations that hear its region
    def state(self, drone: str, region: tuple[int, int]) -> str:
        """A drone's state, under the region (the tile, ``Tiling.region_of``) its position lies in:
        it reaches those who hear that region, not the whole fleet (docs/design.md §9)."""
        return f"{self.prefix}drone/{require_chunk('drone id', drone)}/state/{int(region[0])}/{int(region[1])}"

    def drone_states(self, drone: str) -> str:
        """One drone's states, in any region."""
        return f"{self.prefix}drone/{require_chunk('drone id', drone)}/state/*/*"

    def states_in(self, region: tuple[int, int]) -> str:
        """Every drone's states put in one region."""
        return f"{self.prefix}drone/*/state/{int(region[0])}/{int(region[1])}"

    def states_in_row(self, ty: int) -> str:
        """Every drone's states put in one row of regions (a ground-station shard's band is rows)."""
        return f"{self.prefix}drone/*/state/*/{int(ty)}"

    @property
    def states(self) -> str:
        return f"{self.prefix}drone/*/state/*/*"

    def detection(self, drone: str) -> str:
        return f"{self.prefix}drone/{require_chunk('drone id', drone)}/detection"

    @property
    def detections(self) -> str:
        return f"{self.prefix}drone/*/detection"

    def ack(self, drone: str) -> str:
        return f"{self.prefix}drone/{require_chunk('drone id', drone)}/ack"

    @property
    def acks(self) -> str:
        return f"{self.prefix}drone/*/ack"

    def custody(self, obj: str) -> str:
        return f"{self.prefix}object/{require_chunk('object id', obj)}/custody"

    @property
    def custodies(self) -> str:
        return f"{self.prefix}object/*/custody"

    # --- dashboard → ground / companions
    def command(self, verb: str) -> str:
        return f"{self.prefix}cmd/{require_chunk('command verb', verb)}"

    @property
    def commands(self) -> str:
        return f"{self.prefix}cmd/*"

    def state_query(self, expr: str) -> tuple[str, None] | tuple[None, tuple[int, int]] | None:
        """What a query for states asks, when it is one a companion asks (``companion.hearing``):
        ``(drone, None)`` for ``drone_states(drone)``, ``(None, region)`` for ``states_in(region)``;
        None for any other expression (every drone's states at once, a row, ``**``)."""
        if not expr.startswith(self.prefix):
            return None
        match expr[len(self.prefix) :].split("/"):
            case ["drone", drone, "state", "*", "*"] if valid_chunk(drone):
                return drone, None
            # as states_in writes it: "03" names region 3 too, but a reply on ".../3/4" does not
            # match the query's ".../03/4", and Zenoh refuses it (a review's poisoned query)
            case ["drone", "*", "state", tx, ty] if _CANONICAL_INDEX.fullmatch(tx) and _CANONICAL_INDEX.fullmatch(ty):
                return None, (int(tx), int(ty))
        return None

    def parse(self, key: str) -> tuple[Kind, tuple[str, ...]] | None:
        """``(kind, args)`` of a concrete key of this mission, or None when it is none of ours."""
        if not key.startswith(self.prefix):
            return None
        parts = key[len(self.prefix) :].split("/")
        match parts:
            # ASCII digits only: str.isdigit() also takes "²", which int() refuses, and int() refuses
            # more than 4300 digits
            case ["phi", "tile", tx, ty] if _INDEX.fullmatch(tx) and _INDEX.fullmatch(ty):
                return Kind.TILE, (tx, ty)
            case ["globals"]:
                return Kind.GLOBALS, ()
            case ["rota"]:
                return Kind.ROTA, ()
            case ["phi", "snapshot"]:
                return Kind.SNAPSHOT, ()
            case ["shard", shard, "partial"] if _INDEX.fullmatch(shard):
                return Kind.PARTIAL, (shard,)
            case ["drone", drone, "state", tx, ty] if valid_chunk(drone) and _INDEX.fullmatch(tx) and _INDEX.fullmatch(ty):
                return Kind.STATE, (drone, tx, ty)
            case ["drone", drone, "detection"] if valid_chunk(drone):
                return Kind.DETECTION, (drone,)
            case ["drone", drone, "ack"] if valid_chunk(drone):
                return Kind.ACK, (drone,)
            case ["object", obj, "custody"] if valid_chunk(obj):
                return Kind.CUSTODY, (obj,)
            case ["cmd", verb] if valid_chunk(verb):
                return Kind.COMMAND, (verb,)
        return None
