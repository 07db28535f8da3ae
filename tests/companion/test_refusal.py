"""Why a companion refuses its station's globals: said only while the station is unheard, in one cause at a time."""

from __future__ import annotations

import math
import time

from gammawatch.companion.companion import Companion
from gammawatch.config import Deployment
from gammawatch.protocol import Dropped, DropReason, Kind, Refusal

ANOTHER_FIELD = Dropped(DropReason.FIELD, "field 'x'", refusal=Refusal.FIELD)
STALE = Dropped(DropReason.STALE, "5 s old", age=5.0)


def test_a_refused_message_beside_the_stations_own_globals_is_no_refusal() -> None:
    # a forger, or a second station on the mission, putting globals of another field while the
    # station is heard: the drone follows its station, and its states must not say it holds
    cfg = Deployment()
    c = Companion(cfg, cfg.drones[0].id)
    c.globals_heard = time.monotonic()
    c.on_drop(Kind.GLOBALS, ANOTHER_FIELD)
    assert c.globals_refused(time.monotonic()) is None
    # the station unheard for longer than ground_timeout: now it is the cause
    c.globals_heard = time.monotonic() - 2.0 * cfg.companion.ground_timeout
    c.on_drop(Kind.GLOBALS, ANOTHER_FIELD)
    assert c.globals_refused(time.monotonic()) is Refusal.FIELD
    # refusals stopped for longer than ground_timeout: no station at all, nothing refused
    assert c.globals_refused(time.monotonic() + 2.0 * cfg.companion.ground_timeout) is None


def test_causes_alternating_every_message_are_said_as_the_first_for_a_while() -> None:
    # a forger alternating another field and a stale t would have the reason, and the log,
    # change every tick: the first cause is kept REFUSAL_HOLD_S while refusals go on
    cfg = Deployment()
    c = Companion(cfg, cfg.drones[0].id)
    c.globals_heard = -math.inf
    for dropped in (ANOTHER_FIELD, STALE, ANOTHER_FIELD, STALE):
        c.on_drop(Kind.GLOBALS, dropped)
        assert c.globals_refused(time.monotonic()) is Refusal.FIELD
    # a drop of another kind (a tile, a neighbour's state) never is the station's globals refused
    other = Companion(cfg, cfg.drones[0].id)
    other.on_drop(Kind.STATE, ANOTHER_FIELD)
    other.on_drop(Kind.TILE, STALE)
    assert other.globals_refused(time.monotonic()) is None
