"""The station answers the questions a companion asks after drone states (docs/design.md §9), over
real Zenoh: by lookup, a bounded number a tick, from a queue that drops its oldest, never a wide one."""

from __future__ import annotations

import threading
import time

import zenoh

from gammawatch.protocol import Keys, Kind, encode
from gammawatch.protocol.session import companion_session, ground_session
from gammawatch.sitl.demo import demo_deployment
from ground_station.service import STATE_QUERIES_HELD, STATE_QUERIES_PER_TICK, GroundStation
from helpers.states import Clock, drone_state


class Replies:
    """What the asker heard back, per query label, from Zenoh's reply callbacks."""

    def __init__(self) -> None:
        self.lock, self.keys = threading.Lock(), {}

    def to(self, label: str):
        self.keys.setdefault(label, [])

        def heard(reply) -> None:
            if reply.ok is not None:
                with self.lock:
                    self.keys[label].append(str(reply.ok.key_expr))
        return heard

    def of(self, label: str) -> list[str]:
        with self.lock:
            return sorted(self.keys[label])


def _wait_for(queryable_count, n: int, timeout: float = 5.0) -> None:
    start = time.monotonic()
    while queryable_count() < n and time.monotonic() - start < timeout:
        time.sleep(0.02)


def test_state_queries_are_looked_up_bounded_per_tick_and_wide_ones_go_unanswered(tmp_path) -> None:
    cfg = demo_deployment(3, tmp_path, 1.0)
    clock = Clock()
    gs = GroundStation(cfg, clock=clock)
    keys = Keys(cfg.mission)
    places = {"d1": (-1.0, -0.9), "d2": (0.0, 0.0), "d3": (1.2, 0.9)}
    for d, pos in places.items():
        state = drone_state(cfg, clock, id=d, seq=1, pos=pos)
        assert gs.on_state(gs.inbox.receive(Kind.STATE, gs.tiling.state_key(keys, d, pos), encode(state))) is None
    station, asker = ground_session(cfg.zenoh), companion_session(cfg.zenoh)
    try:
        queryable = station.declare_queryable(keys.states, zenoh.handlers.RingChannel(STATE_QUERIES_HELD))
        time.sleep(0.5)  # the asker reaches the station
        replies = Replies()
        region = gs.tiling.region_of(places["d1"])
        asked = [
            # a region's index written with a leading zero: a reply on the region's own key would
            # not match it, Zenoh would refuse it, and the tick's other queries would wait (a review's)
            ("padded", f"{keys.prefix}drone/*/state/0{region[0]}/{region[1]}"),
            ("d2's", keys.drone_states("d2")), ("d1's region", keys.states_in(region)),
            ("everyone's", keys.states), ("a row", keys.states_in_row(region[1])), ("nobody's", keys.drone_states("d9")),
        ]
        for label, expr in asked:
            asker.get(expr, replies.to(label), timeout=2.0)
        time.sleep(0.3)
        gs._answer_states(queryable)
        time.sleep(0.5)
        assert replies.of("d2's") == [gs.tiling.state_key(keys, "d2", places["d2"])]
        assert replies.of("d1's region") == [gs.tiling.state_key(keys, "d1", places["d1"])]
        # every drone's states at once, or a row's, is no question a companion asks: unanswered
        assert replies.of("everyone's") == [] and replies.of("a row") == [] and replies.of("nobody's") == []
        assert replies.of("padded") == []

        # a flood of questions: a tick answers STATE_QUERIES_PER_TICK, the rest wait their turn
        flood = Replies()
        for k in range(STATE_QUERIES_PER_TICK + 40):
            asker.get(keys.drone_states("d3"), flood.to(f"q{k}"), timeout=10.0)
        time.sleep(0.5)
        gs._answer_states(queryable)
        time.sleep(0.5)
        answered = sum(bool(flood.of(f"q{k}")) for k in range(STATE_QUERIES_PER_TICK + 40))
        assert answered == STATE_QUERIES_PER_TICK
        gs._answer_states(queryable)
        time.sleep(0.5)
        assert all(flood.of(f"q{k}") for k in range(STATE_QUERIES_PER_TICK + 40))

        # more than the queue holds: the oldest go (their askers time out), and Zenoh is not blocked
        burst = Replies()
        n = STATE_QUERIES_HELD + 200
        for k in range(n):
            asker.get(keys.drone_states("d3"), burst.to(f"q{k}"), timeout=10.0)
        time.sleep(2.0)  # all of them in the station's ring (loopback: well under a second)
        for _ in range(n // STATE_QUERIES_PER_TICK + 2):
            gs._answer_states(queryable)
        time.sleep(0.5)
        got = [bool(burst.of(f"q{k}")) for k in range(n)]
        assert sum(got) == STATE_QUERIES_HELD and not any(got[:200]) and all(got[200:])
    finally:
        asker.close()
        station.close()
        gs.record.close()
