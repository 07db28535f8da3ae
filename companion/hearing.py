"""Drone states by region (docs/design.md §9): whom this drone hears, and where it is heard.

A drone puts its state under the region (the tile) its position lies in (``StatePublisher``),
the first past a region's edge under the region it left (``Tiling.holds``),
and hears the regions meeting the disk of 2R, the paper's communication range, plus
``ground.tile_margin`` of travel around itself (``Hearing``). What a companion receives then
depends on how many drones fly near it, not on the fleet's size. Zenoh keeps nothing put
before a subscriber existed, so a region newly heard is asked after at the station, which
answers with the latest state of each drone last heard there: a drone that fell silent there
(a dead companion over a hovering vehicle) is an obstacle from the first tick it matters. So
is each drone the station's globals name silent (``Globals.silent``), wherever it fell silent:
its way home may cross this drone's (``companion.neighbours``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import zenoh

from gammawatch.protocol import DroneState, Dropped, Inbox, Keys, Kind, Tiling, encode

from .neighbours import Neighbours


class StatePublisher:
    """This drone's states, each under its position's region: one declared publisher, declared
    anew when the drone crosses into another region."""

    def __init__(self, session: zenoh.Session, keys: Keys, tiling: Tiling, drone: str) -> None:
        self.session, self.keys, self.tiling, self.drone = session, keys, tiling, drone
        self.region: tuple[int, int] | None = None
        self._publisher: Any = None

    def put(self, state: DroneState) -> None:
        region = self.tiling.region_of(state.pos)
        if self._publisher is None or self.region is None or (region != self.region and not self.tiling.holds(self.region, state.pos)):
            self._declare(region)
        self._publisher.put(encode(state))
        if region != self.region:
            # that first state past the edge went under the region it left: who hears only that
            # one sees where the drone went, and forgets it rather than take it for silent, its
            # way home for an obstacle (a searcher's failed solve under CI's flood); the next
            # state goes under its own region
            self._declare(region)

    def _declare(self, region: tuple[int, int]) -> None:
        self.undeclare()
        self._publisher, self.region = self.session.declare_publisher(self.keys.state(self.drone, region)), region

    def undeclare(self) -> None:
        if self._publisher is not None:
            self._publisher.undeclare()
            self._publisher = None


class Hearing:
    """The regions whose states this drone subscribes to, followed as it moves, and the station
    asked after each region newly heard and each neighbour fallen silent (``Neighbours.to_ask``)."""

    def __init__(
        self, keys: Keys, tiling: Tiling, inbox: Inbox, neighbours: Neighbours, radius: float,
        on_state: Callable[[DroneState], Dropped | None], on_history: Callable[[DroneState], Dropped | None],
    ) -> None:
        self.keys, self.tiling, self.neighbours, self.radius = keys, tiling, neighbours, radius
        # a region heard reaches up to its diagonal past the disk: so far a drone may leave it
        self.reach = radius + math.sqrt(2.0) * tiling.cells * tiling.field.res
        self._live = inbox.callback(Kind.STATE, on_state)
        self._history = inbox.replies(Kind.STATE, on_history, history=True)
        self._subs: dict[tuple[int, int], Any] = {}

    def follow(self, session: zenoh.Session, p: np.ndarray, now: float, silent: Iterable[str] = ()) -> None:
        """Hear the regions within ``radius`` of ``p`` (``now``: monotonic); drop the others.
        ``silent``: the drones the followed station's globals name silent (``Globals.silent``)."""
        wanted = set(self.tiling.near(p, self.radius))
        for region in set(self._subs) - wanted:
            self._subs.pop(region).undeclare()
        for region in sorted(wanted - set(self._subs)):
            self._subs[region] = session.declare_subscriber(self.keys.states_in(region), self._live)
            session.get(self.keys.states_in(region), self._history)
        self.neighbours.hear(wanted)
        for drone in self.neighbours.to_ask(now, silent, hearing=(p, self.reach)):
            session.get(self.keys.drone_states(drone), self._history)

    def close(self) -> None:
        for sub in self._subs.values():
            sub.undeclare()
        self._subs.clear()
