"""The wire protocol of docs/design.md §9, the one module both the ground station and the companions import.

* ``keys``: every key expression under ``pss/<mission>/`` (``Keys``), and their parser;
* ``messages``: the versioned msgspec schemas (drone state, detection, custody, command,
  globals, φ tiles and snapshot, a ground-station shard's partial sums) and ``encode``;
* ``codec``: φ quantised (u8 / u16), delta-coded, byte-shuffled and Zstandard-compressed;
* ``tiling``: the field cut into tiles, and the tiles (keys) near a drone;
* ``validation``: ``Validator`` (typed result or ``Dropped(reason)``) against the
  deployment's ``Limits``, ``DropCounter``, ``Inbox`` (validated Zenoh callbacks that never raise);
* ``ordering``: what a receiver believes of a sender's counters (``SenderOrder`` for drone
  states, ``StationFollow`` for the ground station's epoch);
* ``session``: Zenoh sessions built from the deployment config (explicit endpoints only).

A companion: ``Inbox(Validator(keys, tiling, Limits.of(...), max_age=...))``; ``get`` the
``keys.snapshot`` once and ``inbox.receive(Kind.SNAPSHOT, ...)`` it; then subscribe with
``inbox.callback(Kind.TILE, ...)`` to each of ``tiling.keys_near(keys, p_i,
tiling.local_radius(R, ground.tile_margin))``, re-declaring when that list changes; each
``PhiPatch`` goes into its local map at ``patch.window.slices`` (newest epoch and t first).
"""

from .codec import CodecError, decode_phi, encode_phi, encode_phi_stack
from .keys import Keys, Kind
from .messages import (
    SCHEMA_VERSION,
    Ack,
    Certificate,
    Command,
    Custody,
    CustodyAction,
    Detection,
    DroneState,
    FieldSpec,
    Fsm,
    Globals,
    Message,
    Partial,
    PhiBlock,
    Quant,
    Refusal,
    Roster,
    SearchSpec,
    Snapshot,
    Tile,
    Verb,
    encode,
    search_spec,
)
from .ordering import SenderOrder, StationFollow
from .tiling import Tiling
from .validation import DropCounter, Dropped, DropReason, Inbox, Limits, PhiPatch, Validator

__all__ = [
    "SCHEMA_VERSION", "Ack", "Certificate", "CodecError", "Command", "Custody", "CustodyAction",
    "Detection", "DroneState", "DropCounter", "DropReason", "Dropped", "FieldSpec", "Fsm",
    "Globals", "Inbox", "Keys", "Kind", "Limits", "Message", "Partial", "PhiBlock", "PhiPatch", "Quant",
    "Refusal", "Roster", "SearchSpec", "SenderOrder", "Snapshot", "StationFollow", "Tile", "Tiling", "Validator", "Verb",
    "decode_phi", "encode", "encode_phi", "encode_phi_stack", "search_spec",
]
