"""The demo's figures from a mission record the ground station wrote in-process (no flight)."""

from __future__ import annotations

from gammawatch.ground_station.service import GroundStation
from gammawatch.protocol import DropReason, Kind, encode
from gammawatch.sitl.demo import demo_deployment
from gammawatch.sitl.mission_figures import figures_from_record, status_line
from helpers.states import Clock, drone_state, state_key


def test_demo_reports_drops_per_reason(tmp_path):
    cfg = demo_deployment(2, tmp_path, 4.0)
    clock = Clock()
    gs = GroundStation(cfg, clock=clock)
    gs.step(clock())
    # the companions' own counts since they started, as their states carry them
    d1 = [{}, {"stale": 1}, {"stale": 2, "future": 1}]
    for seq, drops in enumerate(d1, start=1):
        assert gs.on_state(drone_state(cfg, clock, id="d1", seq=seq, pos=(-1.0, 0.0), drops=drops)) is None
        assert gs.on_state(drone_state(cfg, clock, id="d2", seq=seq, pos=(1.0, 0.0), drops={"mismatch": seq})) is None
        clock.t += 0.05
    # d1's companion restarted (the station believes seq 1 again after restart_after) and counts afresh
    restarted = drone_state(cfg, clock, id="d1", seq=1, pos=(-1.0, 0.0), drops={"order": 1})
    gs.record.state(restarted, encode(restarted), clock())
    # a forged d2 next to d1 is refused: the closest pair stays the real one
    assert gs.on_state(drone_state(cfg, clock, id="d2", seq=10**12, pos=(-0.8, 0.0))) is not None
    # the station's drops: an unlisted drone twice, one undecodable message
    stranger = encode(drone_state(cfg, clock, id="d9"))
    for key, payload in [(state_key(cfg, "d9"), stranger), (state_key(cfg, "d9"), stranger), (state_key(cfg, "d1"), b"\xc1")]:
        assert gs.inbox.receive(Kind.STATE, key, payload) is None
    gs.record_counts()
    gs.record.close()

    figures = figures_from_record(cfg, 10.0)
    assert figures["drops_team"] == {"stale": 2, "future": 1, "order": 1, "mismatch": 3}
    assert figures["drops_station"] == {DropReason.UNKNOWN.value: 2, DropReason.MALFORMED.value: 1}
    assert figures["messages_dropped"] == 7 + 3 and figures["record_errors"] == 0
    assert figures["min_pair_distance_m"] == 2.0
    # the live line: each companion's latest counts (d1's since its restart)
    assert status_line(cfg).endswith("| dropped: team 4 (mismatch 3, order 1), station 3 (malformed 1, unknown 2)")
