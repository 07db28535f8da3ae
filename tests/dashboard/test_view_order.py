"""The dashboard orders the station's globals and tiles and each drone's states as a companion does.

One message the validator passes, with ``epoch = 2**63 - 1`` or a ``t`` stamped ahead of the
receiver's clock within the validator's allowance, must not freeze the operator's page: the
genuine station's globals and tiles and the genuine drone's row come back within the follow
rule's own timeout, or are never left. Both clocks are the test's: nothing here waits.
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np
import pytest
from msgspec.structs import replace

from gammawatch.config import Deployment
from gammawatch.ground_station.dashboard.view import MissionView
from gammawatch.protocol import DropCounter, Dropped, Fsm, Keys, Kind, Quant, Tiling, Validator, encode, encode_phi
from gammawatch.protocol.codec import deflate_phi
from gammawatch.protocol.validation import MAX_CLOCK_SKEW, PhiPatch
from helpers.states import drone_state
from helpers.wire import valid

FORGED_EPOCH = 2**63 - 1
STEP = 0.05  # s between two messages of a stream, on both clocks


class Clocks:
    """The receiver's wall clock and monotonic clock, moved on by the test."""

    def __init__(self) -> None:
        self.wall, self.mono = 1_700_000_000.0, 50.0

    def tick(self, dt: float = STEP) -> None:
        self.wall += dt
        self.mono += dt


def setup() -> tuple[Deployment, Clocks, MissionView, Validator]:
    cfg, clocks = Deployment(), Clocks()
    view = MissionView(cfg, DropCounter(), clock=lambda: clocks.wall, monotonic=lambda: clocks.mono)
    validator = Validator(
        Keys(cfg.mission), Tiling(cfg.field.grid(), cfg.ground.tile_cells), cfg.limits(), max_age=cfg.ground.max_age,
        clock=lambda: clocks.wall,
    )
    return cfg, clocks, view, validator


def passed(validator: Validator, kind: Kind, key: str, message: Any) -> Any:
    """``message`` as the dashboard's inbox hands it on: it must pass the validator."""
    result = validator.check(kind, key, encode(message))
    assert not isinstance(result, Dropped), f"the validator refused it: {result}"
    return result


# --- (a) globals


@pytest.mark.parametrize("forged_first", [False, True], ids=["after_genuine", "heard_first"])
def test_a_forged_huge_epoch_globals_does_not_freeze_the_stations_values(forged_first: bool) -> None:
    cfg, clocks, view, validator = setup()
    key, genuine = valid(cfg, Kind.GLOBALS, clocks.wall)
    genuine = replace(genuine, epoch=5, gamma=-1.0, paused=False)
    forged = replace(genuine, epoch=FORGED_EPOCH, gamma=-0.01, paused=True, J=-0.001)

    def put(g) -> None:
        view.on_globals(passed(validator, Kind.GLOBALS, key, replace(g, t=clocks.wall)))
        clocks.tick()

    if not forged_first:
        for _ in range(3):
            put(genuine)
    put(forged)
    shown = []
    # the genuine station goes on, well past the follow rule's switch timeout
    for _ in range(round(3 * cfg.ground.restart_after / STEP)):
        put(replace(genuine, gamma=-2.0))
        g = view.frame(0, 0)["globals"]
        shown.append((g["epoch"], g["gamma"], g["paused"]))
    assert shown[-1] == (5, -2.0, False)
    back = shown.index((5, -2.0, False))
    assert all(s == (5, -2.0, False) for s in shown[back:]), "the forged globals came back"
    # the J chart's latest samples are the genuine station's
    assert view.hello()["series"][-1][2] == -2.0


# --- (b) tiles


def tile_patch(cfg: Deployment, validator: Validator, clocks: Clocks, epoch: int, value: float, tx: int = 1) -> PhiPatch:
    """Tile (tx, 0) of φ = ``value`` everywhere, of ``epoch``, made now."""
    _, tile = valid(cfg, Kind.TILE, clocks.wall)
    window = Tiling(cfg.field.grid(), cfg.ground.tile_cells).window(tx, 0)
    tile = replace(
        tile, epoch=epoch, tx=tx, ix0=window.ix0, iy0=window.iy0, nx=window.shape[1], ny=window.shape[0],
        data=encode_phi(np.full(window.shape, value), tile.quant),
    )
    patch = passed(validator, Kind.TILE, Keys(cfg.mission).tile(tx, 0), tile)
    assert isinstance(patch, PhiPatch)
    return patch


def coded(p: PhiPatch) -> str:
    """The block's bytes as a page gets them."""
    return base64.b64encode(deflate_phi(p.phi, Quant(p.message.quant))).decode()


@pytest.mark.parametrize("forged_first", [False, True], ids=["after_genuine", "before_the_globals"])
def test_a_forged_huge_epoch_tile_does_not_freeze_the_map(forged_first: bool) -> None:
    cfg, clocks, view, validator = setup()
    gkey, g = valid(cfg, Kind.GLOBALS, clocks.wall)
    g = replace(g, epoch=5)

    def globals_now() -> None:
        view.on_globals(passed(validator, Kind.GLOBALS, gkey, replace(g, t=clocks.wall)))

    # the forger's φ = 1 on the window the station sends and on one it has not sent yet
    forged, forged_elsewhere = (tile_patch(cfg, validator, clocks, FORGED_EPOCH, 1.0, tx) for tx in (1, 2))
    if forged_first:  # the page opened before the station's first globals
        view.on_block(forged)
        view.on_block(forged_elsewhere)
        clocks.tick()
    globals_now()
    if not forged_first:
        view.on_block(tile_patch(cfg, validator, clocks, 5, 0.25))
        clocks.tick()
        view.on_block(forged)
        view.on_block(forged_elsewhere)
    last = None
    for _ in range(round(3 * cfg.ground.restart_after / STEP)):
        clocks.tick()
        globals_now()
        last = tile_patch(cfg, validator, clocks, 5, 0.5)
        view.on_block(last)
    assert last is not None
    # a page opened now gets the genuine station's block for the window, and nothing of the forger's
    blocks = {(b["ix0"], b["iy0"]): b["d"] for b in view.frame(0, 0)["blocks"]}
    assert blocks == {(last.window.ix0, last.window.iy0): coded(last)}
    # and the forged block is never pushed again to a page that has everything so far
    seen = view.frame(0, 0)["blocks_seen"]
    view.on_block(forged)
    assert view.frame(seen, 0)["blocks"] == []


# --- (c) states


@pytest.mark.parametrize("forged_seq", ["next", "huge"])
def test_a_future_stamped_state_does_not_hide_the_genuine_drone(forged_seq: str) -> None:
    cfg, clocks, view, validator = setup()
    key = Tiling(cfg.field.grid(), cfg.ground.tile_cells).state_key(Keys(cfg.mission), "d1", (0.0, 0.0))

    def put(**change) -> None:
        state = drone_state(cfg, lambda: clocks.wall, **change)
        view.on_state(passed(validator, Kind.STATE, key, state))
        clocks.tick()

    seq = 1
    for _ in range(3):
        put(seq=seq, t=clocks.wall)
        seq += 1
    # ahead of the receiver's clock by just less than the validator allows, and landing
    ahead = 0.9 * MAX_CLOCK_SKEW
    put(seq=seq if forged_seq == "next" else 2**62, t=clocks.wall + ahead, fsm=Fsm.LANDING, E=100.0)
    # the genuine drone goes on, for less time than the forged t is ahead
    for _ in range(max(3, int(ahead / STEP) - 2)):
        put(seq=seq, t=clocks.wall)
        seq += 1
    (row,) = view.frame(0, 0)["drones"]
    assert (row["fsm"], row["E"]) == ("airborne", 3000.0)
