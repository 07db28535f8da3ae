"""Custody of an object among Watchers on real Zenoh sessions, each with its own simulated camera.

A peer session stands in for the ground station (it routes); each drone is a client of it, as a
companion is. The test plays the control loop: every 50 ms each drone's ``target`` is asked for
p_o at the drone's pose, and its state (Δ included) is published as the companion would.
"""

from __future__ import annotations

import contextlib
import time
import types
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import msgspec
import numpy as np
import pytest

from gammawatch.companion.custody import Hold, Ledger
from gammawatch.companion.surveillance import Surveillance
from gammawatch.config import Deployment, DroneSection, SimObject, SimSection, ZenohSection
from gammawatch.protocol import Certificate, Custody, CustodyAction, Detection, DroneState, DropReason, Fsm, Keys, Kind, encode, search_spec
from gammawatch.protocol.session import companion_session, ground_session
from gammawatch.sitl.ports import free_port
from helpers.states import drone_state, state_key

pytestmark = pytest.mark.timeout(45)

OBJECT, MARKER = "aruco-5", (0.8, 0.5)
TICK = 0.05


def deployment() -> Deployment:
    return Deployment(
        mission=f"custody{free_port()}",
        drones=tuple(
            DroneSection(id=f"d{k}", pad=(-0.5 + (k - 1) * 0.9, -1.0), mavlink=f"udpin://127.0.0.1:{14540 + k}", camera="sim")
            for k in (1, 2, 3)
        ),
        zenoh=ZenohSection(listen=(f"tcp/127.0.0.1:{free_port()}",)),
        sim=SimSection(objects=(SimObject(x=MARKER[0], y=MARKER[1], id=5),)),
    )


@dataclass
class Drone:
    id: str
    watcher: Surveillance
    session: object
    p: tuple[float, float]
    fsm: Fsm = Fsm.AIRBORNE
    p_o: np.ndarray | None = None
    seq: int = 0
    h_chg: float | None = None  # its energy row (eq. 10), in its state and to its watcher


@dataclass
class Team:
    cfg: Deployment
    drones: dict[str, Drone]
    router: object  # the ground station's place: it routes between the clients
    log: list[dict[str, str | None]] = field(default_factory=list)  # who holds OBJECT, per tick

    def tick(self) -> None:
        now, wall = time.monotonic(), time.time()
        for d in self.drones.values():
            d.p_o = d.watcher.target(now, np.array(d.p), 1.2, d.fsm, h_chg=d.h_chg)
            d.seq += 1
            d.session.put(state_key(self.cfg, d.id, d.p), encode(DroneState(
                field=self.cfg.field.grid().fingerprint(), t=wall, id=d.id, seq=d.seq, pos=d.p, alt=1.2,
                vel=(0.0, 0.0), E=3000.0, fsm=d.fsm, delta=int(d.p_o is not None), cert=Certificate(h_J_share=0.0, h_chg=d.h_chg),
                loop_period=TICK, search=search_spec(self.cfg.search.params()),
            )))
        self.log.append({k: self.holder(d.watcher) for k, d in self.drones.items()})

    def run(self, seconds: float, until: Callable[[], bool] = lambda: False) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.tick()
            if until():
                return True
            time.sleep(TICK)
        return False

    @staticmethod
    def holder(w: Surveillance) -> str | None:
        hold = w.ledger.live(OBJECT, time.monotonic())
        return hold.holder if hold else None

    def surveilling(self) -> list[str]:
        return [k for k, d in self.drones.items() if d.p_o is not None]

    def agreed(self) -> str | None:
        """The holder every drone's ledger names, if they all name the same one."""
        views = {self.holder(d.watcher) for d in self.drones.values()}
        return views.pop() if len(views) == 1 else None


@contextlib.contextmanager
def team(positions: dict[str, tuple[float, float]]) -> Iterator[Team]:
    cfg = deployment()
    router = ground_session(cfg.zenoh)
    drones = {}
    try:
        for k, p in positions.items():
            w = Surveillance(cfg, k)
            session = companion_session(cfg.zenoh)
            w.start(session)
            drones[k] = Drone(k, w, session, p)
        t = Team(cfg, drones, router)
        # everyone hears everyone before the test starts
        assert t.run(5.0, lambda: all(d.watcher.inbox.counter.accepted >= 2 * (len(drones) - 1) for d in drones.values()))
        yield t
    finally:
        for d in drones.values():
            d.watcher.close()
            d.session.close()
        router.close()


def test_of_two_drones_seeing_the_object_exactly_one_holds_it() -> None:
    with team({"d1": (0.75, 0.45), "d2": (0.85, 0.55), "d3": (-1.2, -0.8)}) as t:
        assert t.run(5.0, lambda: t.agreed() is not None and t.surveilling())
        agreed = len(t.log)
        t.run(1.5)  # heartbeats and detections keep flowing: nothing changes
        holder = t.agreed()
        assert holder in ("d1", "d2") and t.surveilling() == [holder]
        assert {tuple(v.values()) for v in t.log[agreed - 1:]} == {(holder,) * 3}  # every tick since
        p_o = t.drones[holder].p_o
        assert np.hypot(p_o[0] - MARKER[0], p_o[1] - MARKER[1]) < 0.01
        assert all(d.watcher.inbox.counter.dropped == 0 for d in t.drones.values())


def test_the_holder_going_to_charge_hands_over_to_the_nearest_searching_drone() -> None:
    # d2 is 0.8 m off the object (out of its camera's view), d3 1.6 m: d2 takes over
    with team({"d1": MARKER, "d2": (0.8, -0.3), "d3": (-0.8, 0.5)}) as t:
        assert t.run(5.0, lambda: t.agreed() == "d1")
        t.drones["d1"].fsm = Fsm.RETURNING
        assert t.run(3.0, lambda: t.agreed() == "d2")
        t.run(0.5)
        assert t.surveilling() == ["d2"]  # flying to where d1 last saw it
        assert np.hypot(*(t.drones["d2"].p_o - MARKER)) < 0.01
        t.drones["d2"].p = (0.81, 0.08)  # on its way (a state may not leap faster than a vehicle flies)
        t.run(0.2)
        t.drones["d2"].p = (0.82, 0.45)  # there: its own camera finds it
        t.run(1.5)
        assert t.agreed() == "d2" and t.surveilling() == ["d2"]
        assert np.hypot(*(t.drones["d2"].p_o - MARKER)) < 0.01
        # d2 leaves too; d1 is not searching (RETURNING), so d3 is the only heir
        t.drones["d2"].fsm = Fsm.RETURNING
        assert t.run(3.0, lambda: t.agreed() == "d3")
        assert all(d.watcher.inbox.counter.dropped == 0 for d in t.drones.values()), [
            d.watcher.inbox.counter.as_dict() for d in t.drones.values()]


def test_a_holder_its_energy_row_will_soon_call_home_calls_its_heir_and_hands_over_once_it_is_near() -> None:
    """Still AIRBORNE over the object: it calls the nearest searcher, which flies to the object
    while the holder watches on, and hands over once the heir is within relief_distance (custody
    was lost for the heir's whole flight when it handed over first)."""
    with team({"d1": MARKER, "d2": (0.8, -0.6), "d3": (-1.2, -0.8)}) as t:
        assert t.run(5.0, lambda: t.agreed() == "d1")
        t.drones["d1"].h_chg = 10.0  # its energy row binds within the lead
        assert t.run(3.0, lambda: t.surveilling() == ["d1", "d2"])  # d2 called: on its way (Δ = 1)
        # to wait 0.65 m beyond the object from d1's pad (-0.5, -1), where d1's way home leads away from it
        away = (np.array(MARKER) - (-0.5, -1.0)) / np.hypot(*(np.array(MARKER) - (-0.5, -1.0)))
        assert np.allclose(t.drones["d2"].p_o, MARKER + 0.65 * away, atol=1e-6)
        t.run(1.0)  # 1.1 m off: d1 keeps it, and every ledger knows whom it called
        assert t.agreed() == "d1" and t.surveilling() == ["d1", "d2"]
        assert {d.watcher.ledger.live(OBJECT, time.monotonic()).heir for d in t.drones.values()} == {"d2"}
        walk(t, "d2", (0.8, -0.2))  # 0.7 m off: near enough
        assert t.run(3.0, lambda: t.agreed() == "d2")
        t.run(1.0)  # d1 still sees the object below it, and leaves it to d2
        assert t.agreed() == "d2" and t.surveilling() == ["d2"]
        assert all(d.watcher.inbox.counter.dropped == 0 for d in t.drones.values())


def test_the_heir_is_the_searcher_with_most_energy_to_spare_in_reach() -> None:
    """The nearest searcher (1 m off, h_chg 300) would need relief itself soon; one 1.3 m off with
    h_chg 900 reaches the object within half the lead too and holds it longer."""
    with team({"d1": MARKER, "d2": (MARKER[0], MARKER[1] - 1.0), "d3": (MARKER[0] - 1.3, MARKER[1])}) as t:
        t.drones["d2"].h_chg, t.drones["d3"].h_chg = 300.0, 900.0
        assert t.run(5.0, lambda: t.agreed() == "d1")
        t.drones["d1"].h_chg = 10.0  # its energy row binds within the lead
        assert t.run(3.0, lambda: t.surveilling() == ["d1", "d3"])
        walk(t, "d3", (MARKER[0] - 0.7, MARKER[1]))
        assert t.run(3.0, lambda: t.agreed() == "d3")


def test_a_holder_whose_heir_is_near_hands_over_only_once_its_energy_row_binds() -> None:
    """Called within the lead (h_chg 100 ≤ K(1/β₃ + 10 s)), the heir waits near the object while
    the holder keeps it; once the row binds (h_chg ≤ K/β₃) it hands over."""
    with team({"d1": MARKER, "d2": (MARKER[0], MARKER[1] - 0.7), "d3": (-1.2, -0.8)}) as t:
        assert t.run(5.0, lambda: t.agreed() == "d1")
        t.drones["d1"].h_chg = 100.0
        assert t.run(3.0, lambda: t.surveilling() == ["d1", "d2"])
        t.run(1.5)  # 0.7 m off: near enough, and d1 need not go yet
        assert t.agreed() == "d1" and t.surveilling() == ["d1", "d2"]
        t.drones["d1"].h_chg = 20.0
        assert t.run(3.0, lambda: t.agreed() == "d2")


def test_a_holder_goes_once_its_heir_has_waited_half_of_lost_after_even_before_its_row_binds() -> None:
    """An heir obeys a call for lost_after at most; a holder draining slower than the prior would
    keep it waiting past that, and hand over to a drone that had gone back to searching."""
    w = Surveillance(deployment(), "d1")
    now = time.monotonic()
    w._h_chg, w._called_at = 100.0, now - 1.0  # called 1 s ago, its row not binding
    assert not w._must_go(now)
    w._called_at = now - 0.5 * w.timing.lost_after
    assert w._must_go(now)
    w._h_chg, w._called_at = 20.0, now  # its row binds (≤ K/β₃ = 25)
    assert w._must_go(now)


def test_no_drone_whose_energy_row_calls_it_home_soon_is_an_heir() -> None:
    """Two such drones handed the object to and fro at 20 Hz while both went home."""
    with team({"d1": MARKER, "d2": (0.8, -0.3), "d3": (-0.8, 0.5)}) as t:
        assert t.run(5.0, lambda: t.agreed() == "d1")
        t.drones["d2"].h_chg = 10.0  # nearer, but its row binds within the lead
        t.run(0.5)
        t.drones["d1"].h_chg = 10.0  # its energy row binds within the lead
        assert t.run(3.0, lambda: t.surveilling() == ["d1", "d3"])
        walk(t, "d3", (0.1, 0.5))
        assert t.run(3.0, lambda: t.agreed() == "d3")
        t.run(1.0)
        assert t.agreed() == "d3"


def test_a_called_heir_that_cannot_come_is_replaced_and_a_holder_no_longer_leaving_calls_nobody() -> None:
    with team({"d1": MARKER, "d2": (0.8, -0.6), "d3": (-0.8, 0.5)}) as t:
        assert t.run(5.0, lambda: t.agreed() == "d1")
        t.drones["d1"].h_chg = 10.0
        assert t.run(3.0, lambda: t.surveilling() == ["d1", "d2"])
        t.drones["d2"].fsm = Fsm.RETURNING  # the heir must go home itself
        assert t.run(3.0, lambda: t.surveilling() == ["d1", "d3"])
        t.drones["d1"].h_chg = 3000.0  # its row no longer binds soon (a charge reading came up)
        t.run(1.0)  # the call stands for hold_timeout (2 s): a reading at the threshold does not flap it
        assert t.surveilling() == ["d1", "d3"]
        assert t.run(5.0, lambda: t.surveilling() == ["d1"])
        assert t.agreed() == "d1" and t.drones["d1"].watcher.ledger.own(OBJECT).heir is None


def walk(t: Team, drone: str, to: tuple[float, float], step: float = 0.04) -> None:
    """Move ``drone`` to ``to`` one tick at a time, no faster than a vehicle (its states must pass)."""
    start = np.array(t.drones[drone].p)
    n = max(1, int(np.ceil(np.hypot(*(np.array(to) - start)) / step)))
    for k in range(1, n + 1):
        t.drones[drone].p = tuple(float(x) for x in start + (np.array(to) - start) * k / n)
        t.run(TICK)


def test_a_holder_with_nobody_to_take_over_releases_the_object() -> None:
    with team({"d1": MARKER, "d2": (-1.0, -0.8)}) as t:
        assert t.run(5.0, lambda: t.agreed() == "d1")
        t.drones["d2"].fsm = Fsm.CHARGING
        t.run(0.3)
        t.drones["d1"].fsm = Fsm.LANDING
        assert t.run(3.0, lambda: all(Team.holder(d.watcher) is None for d in t.drones.values()))
        assert t.surveilling() == []


def test_hostile_custody_and_detections_are_counted_and_change_nothing() -> None:
    with team({"d1": MARKER, "d2": (-0.8, 0.5), "d3": (-1.0, -0.8)}) as t:
        assert t.run(5.0, lambda: t.agreed() == "d1")
        cfg, keys, now = t.cfg, Keys(t.cfg.mission), time.time()
        fp = cfg.field.grid().fingerprint()

        def custody(**change) -> bytes:
            fields = dict(field=fp, t=now, object=OBJECT, sender="d2", holder="d2", action=CustodyAction.CLAIM,
                          pos=(-0.8, 0.5), since=now - 100.0)
            return encode(Custody(**(fields | change)))

        def detection(**change) -> bytes:
            fields = dict(field=fp, t=now, drone="d2", object=OBJECT, pos=(-0.8, 0.5), confidence=1.0)
            return encode(Detection(**(fields | change)))

        # caught by every drone's Inbox (schema, key, finite, inside Q, fresh, known drones)
        protocol = [
            (keys.custody("aruco-6"), custody(), DropReason.SENDER),  # the key names another object
            (keys.custody(OBJECT), custody(pos=(float("nan"), 0.5)), DropReason.NON_FINITE),
            (keys.custody(OBJECT), custody(since=float("-inf")), DropReason.NON_FINITE),
            (keys.custody(OBJECT), custody(pos=(9.0, 0.5)), DropReason.OUTSIDE),
            (keys.custody(OBJECT), custody(sender="d9", holder="d9"), DropReason.UNKNOWN),
            (keys.custody(OBJECT), custody(t=now - 30.0, since=now - 130.0), DropReason.STALE),
            (keys.detection("d2"), detection(drone="d1"), DropReason.SENDER),  # d2 speaking for d1
            (keys.detection("d1"), detection(drone="d1", pos=(float("nan"), 0.0)), DropReason.NON_FINITE),
            (keys.detection("d1"), detection(drone="d1", pos=(0.0, -7.0)), DropReason.OUTSIDE),
        ]
        # caught by the custody rules; d2 takes what says it is from d2 for its own echo and ignores it
        rules = [
            (keys.custody(OBJECT), custody(holder="d3"), DropReason.SENDER),  # d2 claims it for d3
            (keys.custody(OBJECT), custody(action=CustodyAction.HANDOVER, holder="d2"), DropReason.SENDER),  # d1's
            (keys.custody(OBJECT), custody(action=CustodyAction.RELEASE, holder=None), DropReason.SENDER),
            (keys.custody(OBJECT), custody(since=now + 5.0), DropReason.MALFORMED),  # claimed after it was sent
        ]
        before = {k: {r: d.watcher.inbox.counter[r] for r in DropReason} for k, d in t.drones.items()}
        for key, payload, _ in protocol + rules:
            t.router.put(key, payload)  # anyone on the network
        expected = {
            k: {r: sum(reason is r for *_, reason in (protocol if k == "d2" else protocol + rules)) for r in DropReason}
            for k in t.drones
        }

        def drops(k: str) -> dict[DropReason, int]:
            return {r: t.drones[k].watcher.inbox.counter[r] - before[k][r] for r in DropReason}

        assert t.run(3.0, lambda: all(drops(k) == expected[k] for k in t.drones))
        t.run(1.0)
        assert t.agreed() == "d1" and t.surveilling() == ["d1"]
        assert np.hypot(*(t.drones["d1"].p_o - MARKER)) < 0.01
        assert all(drops(k) == expected[k] for k in t.drones)


def _claim(sender: str, since: float, action: CustodyAction = CustodyAction.CLAIM, holder: str | None = "") -> Custody:
    return Custody(
        field="f", t=since + 0.2, object=OBJECT, sender=sender, holder=sender if holder == "" else holder,
        action=action, pos=MARKER, since=since,
    )


@pytest.mark.parametrize("order", [(0, 1, 2), (2, 1, 0), (1, 2, 0)])
def test_racing_claims_go_to_the_earliest_then_the_smaller_id_whatever_order_they_arrive_in(order) -> None:
    claims = [_claim("d3", 10.0), _claim("d2", 10.0), _claim("d1", 10.5)]
    ledger = Ledger("d9", timeout=2.0, max_jump=1.0)
    for k in order:
        assert ledger.receive(claims[k], now=0.0) is None  # losing a race is no fault
    assert ledger.live(OBJECT, 0.0).holder == "d2"


def test_a_hand_over_keeps_the_rank_of_the_first_claim_and_a_silent_holder_lapses() -> None:
    ledger = Ledger("d9", timeout=2.0, max_jump=1.0)
    ledger.receive(_claim("d1", 10.0), now=0.0)
    assert ledger.receive(_claim("d1", 10.0, CustodyAction.HANDOVER, holder="d3"), now=0.5) is None
    ledger.receive(_claim("d2", 10.2), now=1.0)  # a later claim than the one d3 inherited
    assert ledger.held_by("d3", 1.0) == [OBJECT]
    assert ledger.live(OBJECT, 2.4) is not None and ledger.live(OBJECT, 2.6) is None  # d3 never confirmed
    ledger.receive(_claim("d2", 12.0), now=3.0)
    assert ledger.held_by("d2", 3.0) == [OBJECT]


def test_a_drone_s_own_hold_never_lapses_and_is_only_its_own() -> None:
    ledger = Ledger("d1", timeout=2.0, max_jump=1.0)
    held = ledger.take(OBJECT, "d1", 10.0, MARKER, now=0.0)
    assert ledger.own(OBJECT) is held and ledger.live(OBJECT, 100.0) is held
    ledger.take(OBJECT, "d2", 10.0, MARKER, now=0.0)  # handed over
    with pytest.raises(KeyError):
        ledger.own(OBJECT)
    with pytest.raises(KeyError):
        ledger.own("aruco-0")


def test_only_a_holder_s_claim_calls_an_heir_and_the_call_lasts_while_its_claims_name_it() -> None:
    ledger = Ledger("d3", timeout=2.0, max_jump=1.0)
    calling = msgspec.structs.replace(_claim("d1", 10.0), heir="d3")
    assert ledger.receive(calling, now=0.0) is None and ledger.calling("d3", 0.0) == (OBJECT, ledger.live(OBJECT, 0.0))
    assert ledger.calling("d2", 0.0) is None
    for bad in (
        msgspec.structs.replace(calling, heir="d1"),  # itself
        msgspec.structs.replace(_claim("d1", 10.0, CustodyAction.HANDOVER, holder="d2"), heir="d3"),
        msgspec.structs.replace(_claim("d1", 10.0, CustodyAction.RELEASE, holder=None), heir="d3"),
    ):
        verdict = ledger.receive(bad, now=0.5)
        assert verdict is not None and verdict.reason is DropReason.MALFORMED, bad
    # a later claim by another drone loses the race and calls nobody
    assert ledger.receive(msgspec.structs.replace(_claim("d2", 11.0), heir="d3"), now=0.6) is None
    assert ledger.live(OBJECT, 0.6).holder == "d1" and ledger.calling("d3", 0.6)[0] == OBJECT
    assert ledger.receive(_claim("d1", 10.0), now=1.0) is None  # the holder's claim names nobody now
    assert ledger.calling("d3", 1.0) is None
    assert ledger.receive(calling, now=1.5) is None
    assert ledger.calling("d3", 3.4) is not None and ledger.calling("d3", 3.6) is None  # the hold lapsed


class Caller:
    """d3's watcher, hearing d1's states and custody straight from the test (no Zenoh): d1 holds
    an object near it and calls d3, or an attacker speaks for it."""

    def __init__(self, lost_after: float = 20.0) -> None:
        base = deployment()
        cfg = msgspec.structs.replace(base, surveillance=msgspec.structs.replace(base.surveillance, lost_after=lost_after))
        self.cfg, self.w, self.seq, self.since = cfg, Surveillance(cfg, "d3"), 0, time.time() - 1.0

    def state(self, delta: int = 1, h_chg: float | None = 10.0, pos: tuple[float, float] = (0.0, 0.0)) -> None:
        self.seq += 1
        cert = Certificate(h_J_share=0.0, h_chg=h_chg)
        assert self.w.on_state(drone_state(self.cfg, time.time, seq=self.seq, pos=pos, delta=delta, cert=cert)) is None

    def claim(self, pos: tuple[float, float], heir: str | None = "d3"):
        return self.w.on_custody(Custody(
            field="f", t=time.time(), object=OBJECT, sender="d1", holder="d1", action=CustodyAction.CLAIM, pos=pos,
            since=self.since, heir=heir,
        ))

    def target(self) -> np.ndarray | None:
        return self.w.target(time.monotonic(), np.array([1.0, -0.5]), 1.2, Fsm.AIRBORNE)

    def waiting(self, pos: tuple[float, float]) -> np.ndarray:
        """Where the called d3 waits: 0.65 m beyond the object from d1's pad (−0.5, −1)."""
        away = np.array(pos) - (-0.5, -1.0)
        return pos + 0.65 * away / np.hypot(*away)


def test_a_heartbeat_that_moves_the_object_further_than_a_hand_over_may_is_refused_with_its_call() -> None:
    """A forged heartbeat had sent d3 to (−1.3, 1.0), 1.8 m from the object, and kept it there."""
    c = Caller()
    c.state()
    assert c.claim((0.1, 0.1), heir=None) is None
    verdict = c.claim((-1.3, 1.0))
    assert verdict is not None and verdict.reason is DropReason.IMPLAUSIBLE
    assert c.target() is None and c.w.ledger.live(OBJECT, time.monotonic()).pos == (0.1, 0.1)
    assert c.claim((0.1, 0.1)) is None  # the holder's own call, over its object
    assert np.allclose(c.target(), c.waiting((0.1, 0.1)))


@pytest.mark.parametrize(
    "caller", [dict(h_chg=3000.0), dict(delta=0)], ids=["not leaving", "not surveilling"],
)
def test_a_call_is_obeyed_only_from_a_holder_that_leaves_while_surveilling(caller: dict) -> None:
    c = Caller()
    c.state(**caller)
    assert c.claim((0.1, 0.1)) is None  # believed by the ledger: d1 holds it and names d3
    assert c.w.ledger.calling("d3", time.monotonic()) is not None
    assert c.target() is None  # but d3 keeps searching
    c.state()
    assert np.allclose(c.target(), c.waiting((0.1, 0.1)))


def test_a_call_to_an_object_walked_away_from_its_holder_is_not_obeyed() -> None:
    c = Caller()
    c.state()
    assert c.claim((0.1, 0.1)) is None
    for pos in ((0.7, 0.6), (1.3, 1.0)):  # each under a hand-over's jump, 1.6 m from d1 in all
        time.sleep(0.05)
        assert c.claim(pos) is None
    assert c.target() is None


def test_a_call_is_obeyed_no_longer_than_lost_after() -> None:
    c = Caller(lost_after=1.0)
    c.state()
    assert c.claim((0.1, 0.1)) is None
    assert np.allclose(c.target(), c.waiting((0.1, 0.1)))
    end = time.monotonic() + 1.3
    while time.monotonic() < end:  # the holder calls on, heard all along
        time.sleep(0.25)
        c.state()
        assert c.claim((0.1, 0.1)) is None
    assert c.target() is None


def test_a_hand_over_of_an_object_nobody_holds_is_refused() -> None:
    """Today: "d2 hands aruco-42 to d3 at (−1.3, 1.0)" from anyone sent d3 there."""
    ledger = Ledger("d3", timeout=2.0, max_jump=1.0)
    forged = Custody(
        field="f", t=10.2, object="aruco-42", sender="d2", holder="d3", action=CustodyAction.HANDOVER,
        pos=(-1.3, 1.0), since=10.0,
    )
    verdict = ledger.receive(forged, now=0.0)
    assert verdict is not None and verdict.reason is DropReason.SENDER
    assert ledger.held_by("d3", 0.0) == []


def test_a_hand_over_far_from_where_the_object_was_is_refused() -> None:
    ledger = Ledger("d3", timeout=2.0, max_jump=1.0)
    assert ledger.receive(_claim("d1", 10.0), now=0.0) is None  # at MARKER
    far = Custody(
        field="f", t=10.4, object=OBJECT, sender="d1", holder="d3", action=CustodyAction.HANDOVER,
        pos=(-1.3, 1.0), since=10.0,
    )
    verdict = ledger.receive(far, now=0.1)
    assert verdict is not None and verdict.reason is DropReason.IMPLAUSIBLE
    assert ledger.live(OBJECT, 0.1).holder == "d1"


def test_a_claim_or_sighting_far_from_its_drone_is_refused() -> None:
    cfg = deployment()
    w = Surveillance(cfg, "d3")
    try:
        state = DroneState(
            field=cfg.field.grid().fingerprint(), t=time.time(), id="d2", seq=1, pos=(-1.0, -1.0), alt=1.2,
            vel=(0.0, 0.0), E=3000.0, fsm=Fsm.AIRBORNE, delta=0, cert=Certificate(h_J_share=0.0),
            loop_period=TICK, search=search_spec(cfg.search.params()),
        )
        now = time.time()
        claim = Custody(
            field="f", t=now, object=OBJECT, sender="d2", holder="d2", action=CustodyAction.CLAIM,
            pos=MARKER, since=now,
        )
        unheard = w.on_custody(claim)  # d2's state not heard yet: nothing says where its camera is
        assert unheard is not None and unheard.reason is DropReason.IMPLAUSIBLE
        assert w.on_state(state) is None
        far = w.on_custody(claim)  # MARKER is 2.3 m from d2
        assert far is not None and far.reason is DropReason.IMPLAUSIBLE
        sighting = Detection(field="f", t=time.time(), drone="d2", object=OBJECT, pos=MARKER, confidence=1.0)
        assert w.on_detection(sighting) is not None
        near = Custody(**{**{f: getattr(claim, f) for f in Custody.__struct_fields__}, "pos": (-0.8, -0.9)})
        assert w.on_custody(near) is None and w.ledger.live(OBJECT, time.monotonic()).holder == "d2"
    finally:
        w.close()


def test_a_called_heir_waits_beyond_the_object_from_its_holders_pad_and_inside_the_field() -> None:
    w = Surveillance(deployment(), "d3")
    hold = lambda pos: Hold(holder="d1", since=0.0, pos=pos, heard=0.0)
    assert np.allclose(w._waiting_point(hold((-0.5, 0.0))), (-0.5, 0.65))  # d1's pad (−0.5, −1) due south
    # an object near the north-east corner: the far side lies beyond the fence, so the heir waits
    # as far out as its target disc (d_sur) stays inside the set the fence rows hold, Q shrunk by
    # the fence margin and δ/β₄ at δ's ceiling (0.15 m: with the margin alone it waited where a
    # vehicle's velocity error keeps the rows from letting it)
    f, cfg = w.field, deployment()
    corner = w._waiting_point(hold((f.x_max - 0.1, f.y_max - 0.1)))
    inset = cfg.fence_inset() + cfg.controller.d_sur
    assert inset == pytest.approx(0.05 + 0.1 + 0.1)
    assert np.allclose(corner, (f.x_max - inset, f.y_max - inset))
    assert np.allclose(w._waiting_point(hold((-0.5, -1.0))), (-0.5, -1.0))  # over the pad: no side is better


def _sample(key: str, payload: bytes) -> types.SimpleNamespace:
    """A Zenoh sample as the Inbox's callback reads it."""
    return types.SimpleNamespace(key_expr=key, payload=types.SimpleNamespace(to_bytes=lambda: payload))


def test_a_flood_of_claims_on_new_objects_naming_one_holder_leaves_it_one_and_is_counted() -> None:
    """Red team (exp3b): claims on ever new ids, each naming d2 at d2's real position (so each
    passes the claim range), were all believed: the ledger grew with the flood, each claim costing
    more than the last (52 µs at none, 1760 µs at 8000 holds), stalling the control loop."""
    cfg = deployment()
    w = Surveillance(cfg, "d3")
    try:
        keys, fp, d2 = Keys(cfg.mission), cfg.field.grid().fingerprint(), (-0.8, 0.5)
        seq = 0

        def heard() -> None:  # d1 and d2 put their states as they fly (the flood lasts, if slowly)
            nonlocal seq
            seq += 1
            for drone, pos in (("d1", MARKER), ("d2", d2)):
                assert w.on_state(drone_state(cfg, time.time, id=drone, pos=pos, seq=seq)) is None

        heard()
        on_custody = w.inbox.callback(Kind.CUSTODY, w.on_custody)

        def put(obj: str, sender: str, holder: str | None, pos: tuple[float, float], since: float,
                action: CustodyAction = CustodyAction.CLAIM) -> float:
            payload = encode(Custody(
                field=fp, t=time.time(), object=obj, sender=sender, holder=holder, action=action, pos=pos, since=since,
            ))
            start = time.perf_counter()
            on_custody(_sample(keys.custody(obj), payload))
            return time.perf_counter() - start

        counter = w.inbox.counter
        before, accepted = counter[DropReason.IMPLAUSIBLE], counter.accepted
        cost = [put("aruco-100", "d1", "d1", MARKER, time.time())]  # a valid claim on an empty ledger
        put("aruco-100", "d1", None, MARKER, w.ledger.live("aruco-100", time.monotonic()).since, CustodyAction.RELEASE)
        flood = 5000
        for k in range(flood):
            if k % 100 == 0:
                heard()
            put(f"flood-{k}", "d2", "d2", d2, time.time())
        now = time.monotonic()
        assert w.ledger.held_by("d2", now) == ["flood-0"]  # one drone, one object
        assert len(w.ledger.holders(now)) <= len(cfg.drones)
        assert counter[DropReason.IMPLAUSIBLE] - before == flood - 1
        assert counter.accepted - accepted == 3  # d1's claim and release, d2's first claim
        heard()
        cost.append(put("aruco-101", "d1", "d1", MARKER, time.time()))  # a valid claim after the flood
        print(f"\nper valid claim: {1e6 * cost[0]:.0f} µs on an empty ledger, {1e6 * cost[1]:.0f} µs after the flood")
        put("aruco-101", "d1", None, MARKER, w.ledger.live("aruco-101", time.monotonic()).since, CustodyAction.RELEASE)
        # custody still works: d1 claims an object and hands it to d2, which passes its second on to us
        since = time.time()
        put(OBJECT, "d1", "d1", MARKER, since)
        assert w.ledger.live(OBJECT, time.monotonic()).holder == "d1"
        put(OBJECT, "d1", "d2", MARKER, since, CustodyAction.HANDOVER)
        assert sorted(w.ledger.held_by("d2", time.monotonic())) == sorted(["flood-0", OBJECT])
        put(OBJECT, "d2", "d3", MARKER, since, CustodyAction.HANDOVER)
        assert w.ledger.held_by("d3", time.monotonic()) == [OBJECT] and w.ledger.own(OBJECT).since == since
        assert counter[DropReason.IMPLAUSIBLE] - before == flood - 1  # nothing genuine was refused
    finally:
        w.close()


def _claim_of(obj: str, sender: str, since: float, action: CustodyAction = CustodyAction.CLAIM, holder: str | None = "") -> Custody:
    return msgspec.structs.replace(_claim(sender, since, action, holder), object=obj)


def test_a_holder_s_claim_on_a_second_object_is_refused_until_its_first_hold_is_gone() -> None:
    ledger = Ledger("d9", timeout=2.0, max_jump=1.0)
    assert ledger.receive(_claim_of("aruco-1", "d1", 10.0), now=0.0) is None
    # d1 released aruco-1 and claims aruco-2, but the release was lost: refused while aruco-1's hold lives
    for now in (0.5, 1.0, 1.5):
        verdict = ledger.receive(_claim_of("aruco-2", "d1", 10.5), now=now)
        assert verdict is not None and verdict.reason is DropReason.IMPLAUSIBLE
        assert ledger.held_by("d1", now) == ["aruco-1"]
    # aruco-1 lapsed (not heard since 0.0): the next heartbeat of aruco-2 is believed
    assert ledger.receive(_claim_of("aruco-2", "d1", 10.5), now=2.1) is None
    assert ledger.held_by("d1", 2.1) == ["aruco-2"]
    # released, then another: believed at once; a heartbeat and a lost race are no fault
    assert ledger.receive(_claim_of("aruco-2", "d1", 10.5, CustodyAction.RELEASE, None), now=2.2) is None
    assert ledger.receive(_claim_of("aruco-3", "d1", 12.0), now=2.3) is None
    assert ledger.receive(_claim_of("aruco-3", "d1", 12.0), now=2.8) is None
    assert ledger.receive(_claim_of("aruco-4", "d2", 11.0), now=2.8) is None
    assert ledger.receive(_claim_of("aruco-4", "d1", 13.0), now=2.9) is None  # lost to d2's
    assert ledger.held_by("d1", 2.9) == ["aruco-3"] and ledger.held_by("d2", 2.9) == ["aruco-4"]
    # handed over, then another claim: believed (the hand-over moved the hold)
    assert ledger.receive(_claim_of("aruco-3", "d1", 12.0, CustodyAction.HANDOVER, "d3"), now=3.0) is None
    assert ledger.receive(_claim_of("aruco-5", "d1", 14.0), now=3.1) is None
    assert ledger.held_by("d1", 3.1) == ["aruco-5"] and ledger.held_by("d3", 3.1) == ["aruco-3"]


def test_a_claim_made_before_its_sender_heard_of_a_hand_over_to_it_is_believed() -> None:
    """d1 hands aruco-1 to d2 while d2, not yet told, claims aruco-2; this ledger hears the
    hand-over first. Refusing the claim left aruco-2 with nobody: d2 passed it on to d3, and that
    hand-over was refused as d2 holding nothing (a review's race). An object handed over and not
    yet heartbeaten by its new holder does not bar that holder's claims; a claimed one does."""
    ledger = Ledger("d9", timeout=2.0, max_jump=1.0)
    assert ledger.receive(_claim_of("aruco-1", "d1", 10.0), now=0.0) is None
    assert ledger.receive(_claim_of("aruco-1", "d1", 10.0, CustodyAction.HANDOVER, "d2"), now=0.1) is None
    assert ledger.receive(_claim_of("aruco-2", "d2", 11.0), now=0.15) is None
    assert ledger.held_by("d2", 0.15) == ["aruco-1", "aruco-2"]
    assert ledger.receive(_claim_of("aruco-2", "d2", 11.0, CustodyAction.HANDOVER, "d3"), now=0.2) is None
    assert ledger.held_by("d3", 0.2) == ["aruco-2"] and ledger.held_by("d2", 0.2) == ["aruco-1"]
    # once d2 heartbeats aruco-1 it holds it by its own word: a claim on another is refused again
    assert ledger.receive(_claim_of("aruco-1", "d2", 10.0), now=0.5) is None
    verdict = ledger.receive(_claim_of("aruco-3", "d2", 12.0), now=0.6)
    assert verdict is not None and verdict.reason is DropReason.IMPLAUSIBLE


def test_a_second_object_handed_over_is_taken_but_claims_and_hand_overs_cannot_pile_up_holds() -> None:
    ledger = Ledger("d9", timeout=2.0, max_jump=1.0, max_holds=3)
    # two holders hand over to the same searcher at once: it holds both (and passes the second on)
    for k, giver in enumerate(("d1", "d2")):
        assert ledger.receive(_claim_of(f"aruco-{k}", giver, 10.0 + k), now=0.0) is None
        assert ledger.receive(_claim_of(f"aruco-{k}", giver, 10.0 + k, CustodyAction.HANDOVER, "d3"), now=0.1) is None
    assert ledger.held_by("d3", 0.1) == ["aruco-0", "aruco-1"]
    # a sender that claims ever new objects and hands each to d3 at once
    refused = []
    for k in range(2, 500):
        for m in (_claim_of(f"flood-{k}", "d1", 20.0 + k), _claim_of(f"flood-{k}", "d1", 20.0 + k, CustodyAction.HANDOVER, "d3")):
            verdict = ledger.receive(m, now=0.2)
            refused.append(None if verdict is None else verdict.reason)
    assert len(ledger.held_by("d3", 0.2)) == 3 and ledger.held_by("d1", 0.2) == ["flood-3"]
    assert refused[:4] == [None, None, None, DropReason.IMPLAUSIBLE]  # d3 is handed a third, not a fourth
    assert refused[4:] == [DropReason.IMPLAUSIBLE, DropReason.SENDER] * (len(refused[4:]) // 2)
    assert len(ledger._holds) <= 4 + 1  # d3's three, d1's one, and d2's lapsed nothing
