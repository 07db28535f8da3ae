"""The custody figures from a mission record the ground station wrote in-process (no flight):
a scripted hand-over, a gap and a holder that strays, against the object's true position."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from gammawatch.config import SimObject, SimSection
from gammawatch.ground_station.service import GroundStation
from gammawatch.protocol import Custody, CustodyAction, Detection
from gammawatch.sitl.demo import demo_deployment
from gammawatch.sitl.mission_figures import custody_figures, custody_text
from helpers.states import Clock, drone_state

pytestmark = pytest.mark.timeout(60)

OBJECT = SimObject(x=0.5, y=0.2, id=3)  # "aruco-3"


def test_custody_figures_follow_the_holders_and_the_truth(tmp_path) -> None:
    cfg = demo_deployment(2, tmp_path, 4.0)
    cfg = msgspec.structs.replace(cfg, sim=SimSection(objects=(OBJECT,)))
    clock = Clock()
    gs = GroundStation(cfg, clock=clock)
    fp = cfg.field.grid().fingerprint()
    start = clock.t
    seq = {"d1": 0, "d2": 0}

    at = {"d1": np.array([0.5, -0.3]), "d2": np.array([0.5, -0.3])}

    def tick(d1: tuple[float, float], d2: tuple[float, float]) -> None:
        for drone, goal in (("d1", d1), ("d2", d2)):
            seq[drone] += 1
            step = np.asarray(goal) - at[drone]  # flown at 1.8 m/s at most: the station believes no leap
            at[drone] = at[drone] + step * min(1.0, 0.09 / max(float(np.hypot(*step)), 1e-9))
            pos = (float(at[drone][0]), float(at[drone][1]))
            assert gs.on_state(drone_state(cfg, clock, id=drone, seq=seq[drone], pos=pos)) is None
        gs.step(clock())

    def custody(sender: str, action: CustodyAction, holder: str | None) -> None:
        gs.on_custody(Custody(field=fp, t=clock(), object="aruco-3", sender=sender, holder=holder, action=action, pos=(0.5, 0.2)))

    far, over = (0.5, -0.3), (0.52, 0.2)  # 0.5 m off (0.3 s away), and 2 cm from the object
    for k in range(400):  # 20 s at 20 Hz
        s = k / 20
        if k == 40:  # 2 s: d1 sees it 1 cm off, claims it
            gs.on_detection(Detection(field=fp, t=clock(), drone="d1", object="aruco-3", pos=(0.51, 0.2), confidence=0.9))
        if 40 <= k < 200 and k % 10 == 0:
            custody("d1", CustodyAction.CLAIM, "d1")  # heartbeats until 10 s
        if k == 200:
            custody("d1", CustodyAction.HANDOVER, "d2")  # 10 s: to d2, which is over it at once
        if 200 < k < 300 and k % 10 == 0:
            custody("d2", CustodyAction.CLAIM, "d2")
        if k == 300:
            custody("d2", CustodyAction.RELEASE, None)  # 15 s: released, nobody holds it to the end
        # d1 strays 0.5 m off from 6 to 8 s while holding
        tick(far if 6 <= s < 8 else over if s < 10 else far, over if 10 <= s else far)
        clock.t += 0.05
    gs.record.close()

    f = custody_figures(cfg)
    assert f["detection_time_s"]["aruco-3"] == pytest.approx(2.0, abs=0.1)
    assert f["localisation_error_m"]["aruco-3"] == {"median": 0.01, "p95": 0.01}
    # held and near: 2–6 s and 8–15 s of the 18 s from 2 s to the end, less d1's flights of 0.3 s
    assert f["custody_share"]["aruco-3"] == pytest.approx(11.0 / 18.0, abs=0.03)
    # the stray, d2's 0.3 s flight over to the object it was handed, and the release
    assert f["custody_gaps"]["aruco-3"] == {"count": 3, "longest_s": pytest.approx(5.0, abs=0.1)}
    assert f["handovers"]["aruco-3"] == 1 and f["double_custody_s"]["aruco-3"] == 0.0
    assert f["held_share"]["aruco-3"] == pytest.approx(13.0 / 18.0, abs=0.01)  # 2–15 s, wherever the holder was
    assert "aruco-3: found at 2" in custody_text(f)
    # told to land for good as it released it (a sample before, the clock's sums being inexact): what
    # follows is no gap, the share is of 2–15 s
    ended = custody_figures(cfg, until=start + 14.95)
    assert ended["custody_share"]["aruco-3"] == pytest.approx((11.0 - 0.5) / 13.0, abs=0.02)  # less the two flights
    assert ended["custody_gaps"]["aruco-3"]["count"] == 2
    # told to land before it was found: it was not found in the mission (a secure demo of 4 s
    # crashed on the share of no time)
    assert custody_figures(cfg, until=start + 1.0)["detection_time_s"]["aruco-3"] is None
    assert start < clock.t
