"""Who holds which object (docs/design.md §8, surveillance arbitration), as one drone has heard it.

Every drone applies the same rules to the same messages, so their ledgers agree once the
messages are in:

* a claim ranks by ``(since, holder)``: the earliest claim wins, ties go to the smaller
  drone id; a drone claims only for itself;
* a holder repeats its claim (same ``since``) as a heartbeat; a hold not heard of for
  ``timeout`` is gone (the holder died or lost its link), and the object is free again;
* only the holder, as this ledger knows it, hands over (keeping ``since``: the new holder
  inherits the rank) or releases: a hand-over of an object nobody holds is refused;
* a holder's claim may name an ``heir``, another drone it has called to take over: the heir
  flies to the object and the holder hands over once it is near; the call stands while the
  holder's claims name it;
* one drone holds one object: a drone's claim on a new object while it holds another is refused
  (it holds nothing when it claims); a hand-over may give a holder a second, which it passes on,
  but never more than ``max_holds`` (two: a called heir is called by one holder only, docs/design.md
  §8). So a drone's holds, lapsed ones included, are at most ``max_holds`` whatever claims on new
  ids arrive, and a message costs what its sender's and holder's holds cost, not what came before.

A message that breaks these rules is answered with the ``Dropped`` reason to count; one that
merely lost a race is no fault and changes nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from gammawatch.protocol import Custody, CustodyAction, Detection, Dropped, DropReason


@dataclass(frozen=True, slots=True)
class Hold:
    holder: str
    since: float  # wall time of the claim it descends from
    pos: tuple[float, float]  # last known position of the object
    heard: float  # monotonic time of the holder's latest word
    heir: str | None = None  # the drone the holder has called to take over
    # handed over and not yet heartbeaten by its new holder, which may not know of it yet: its
    # claim on another object, made before it heard, is no flood (below)
    handed: bool = False


class Ledger:
    def __init__(self, me: str, timeout: float, max_jump: float, *, max_holds: int = 2) -> None:
        """``max_jump`` (m): how far a hand-over, or a holder's heartbeat, may place the object from
        where it was last known; ``max_holds``: the most objects one drone may hold, hand-overs
        included (its own and the one it is handed: a heir is called by one holder at a time)."""
        if max_holds < 1:
            raise ValueError(f"max_holds must be at least 1, not {max_holds}")
        self.me, self.timeout, self.max_jump, self.max_holds = me, timeout, max_jump, max_holds
        self._holds: dict[str, Hold] = {}
        self._of: dict[str, dict[str, None]] = {}  # holder → the objects it holds (lapsed or not), in order

    def _put(self, obj: str, hold: Hold) -> None:
        old = self._holds.get(obj)
        if old is not None and old.holder != hold.holder:
            self._unlist(old.holder, obj)
        self._holds[obj] = hold
        self._of.setdefault(hold.holder, {})[obj] = None

    def _unlist(self, holder: str, obj: str) -> None:
        objs = self._of.get(holder)
        if objs is not None:
            objs.pop(obj, None)
            if not objs:
                del self._of[holder]

    def _live_of(self, drone: str, now: float) -> list[str]:
        """The objects ``drone`` holds; its lapsed holds are forgotten (as ``calling`` forgets those
        it meets: every hold is listed under its holder, and each holder's list is kept short)."""
        objs = list(self._of.get(drone, ()))
        for obj in objs:
            if self.live(obj, now) is None:
                self.forget(obj)
        return [o for o in objs if o in self._holds]

    def live(self, obj: str, now: float) -> Hold | None:
        """The hold on ``obj``; this drone's own never lapses (it knows it is alive)."""
        hold = self._holds.get(obj)
        if hold is None or (hold.holder != self.me and now - hold.heard > self.timeout):
            return None
        return hold

    def own(self, obj: str) -> Hold:
        """This drone's own hold on ``obj`` (live at any time); KeyError when it holds no such object."""
        hold = self._holds.get(obj)
        if hold is None or hold.holder != self.me:
            raise KeyError(f"{self.me} does not hold {obj}")
        return hold

    def held_by(self, drone: str, now: float) -> list[str]:
        """The objects ``drone`` holds, earliest claim first."""
        mine = [(h.since, o) for o in list(self._of.get(drone, ())) if (h := self.live(o, now)) is not None]
        return [o for _, o in sorted(mine)]

    def holders(self, now: float) -> set[str]:
        return {d for d, objs in list(self._of.items()) if any(self.live(o, now) is not None for o in list(objs))}

    def calling(self, drone: str, now: float) -> tuple[str, Hold] | None:
        """The object another drone has called ``drone`` to take over (the earliest claim), if any.

        Lapsed holds it meets are forgotten: it runs for each candidate heir every tick a holder
        is leaving, and forged claims may have left one or two behind for every drone listed."""
        calls = []
        for o in list(self._holds):
            if (h := self.live(o, now)) is None:
                self.forget(o)
            elif h.heir == drone:
                calls.append((h.since, o, h))
        return min(calls, key=lambda c: c[:2])[1:] if calls else None

    def take(self, obj: str, holder: str, since: float, pos: tuple[float, float], now: float) -> Hold:
        """Record this drone's own decision: its claim, or its hand-over to ``holder``."""
        self._put(obj, Hold(holder, since, pos, now, handed=holder != self.me))
        return self._holds[obj]

    def call(self, obj: str, heir: str | None) -> None:
        """This drone, holding ``obj``, calls ``heir`` to take it over (None: calls nobody)."""
        self._holds[obj] = replace(self.own(obj), heir=heir)

    def move(self, obj: str, pos: tuple[float, float]) -> None:
        if obj in self._holds:
            self._holds[obj] = replace(self._holds[obj], pos=pos)

    def forget(self, obj: str) -> None:
        hold = self._holds.pop(obj, None)
        if hold is not None:
            self._unlist(hold.holder, obj)

    def detected(self, m: Detection) -> None:
        """The holder's camera says where its object is now: a hand-over will send the next one there."""
        hold = self._holds.get(m.object)
        if hold is not None and hold.holder == m.drone:
            self.move(m.object, m.pos)

    def receive(self, m: Custody, now: float) -> Dropped | None:
        """Apply another drone's custody message; the reason to drop it if it breaks the rules."""
        since = m.t if m.since is None else m.since
        if since > m.t:
            return Dropped(DropReason.MALFORMED, f"claimed at {since}, after its message")
        current = self.live(m.object, now)
        if m.heir is not None and (m.action is not CustodyAction.CLAIM or m.heir == m.sender):
            return Dropped(DropReason.MALFORMED, f"{m.sender}'s {m.action.value} calls {m.heir} as its heir")
        if m.action is CustodyAction.CLAIM:
            if m.holder != m.sender:
                return Dropped(DropReason.SENDER, f"{m.sender} claims {m.object} for {m.holder}")
            heartbeat = current is not None and (current.holder, current.since) == (m.sender, since)
            if heartbeat and current is not None and (jump := math.dist(m.pos, current.pos)) > self.max_jump:
                # a holder's heartbeat follows its object, which does not leap: one that did
                # would send its called heir anywhere in Q (a review's forged heartbeats)
                return Dropped(DropReason.IMPLAUSIBLE, f"{m.object} moved {jump:.2f} m in one heartbeat")
            if current is None or (since, m.sender) <= (current.since, current.holder):
                # one drone, one object: a drone claims only while it holds nothing, so a claim on
                # a second is a flood of new ids (each naming a real drone where it is) or came
                # before the release or hand-over of the first. That one was lost or overtaken,
                # and the holder stops heartbeating the first, so its hold lapses within
                # ``timeout``, and the next heartbeat of the second (the same claim) is believed:
                # a holder is refused one hold_timeout at most. An object handed to it that it has
                # not heartbeaten does not count: it may have claimed before it heard of that
                # hand-over, and refusing would leave the claimed object with nobody (a review's race)
                held = [o for o in self._live_of(m.sender, now) if o != m.object and not self._holds[o].handed]
                if not heartbeat and held:
                    return Dropped(DropReason.IMPLAUSIBLE, f"{m.sender} claims {m.object} while it holds {held[0]}")
                self._put(m.object, Hold(m.sender, since, m.pos, now, m.heir))
            return None
        if m.holder is not None and m.action is CustodyAction.RELEASE:
            return Dropped(DropReason.MALFORMED, "a release names a holder")
        if m.holder is None and m.action is CustodyAction.HANDOVER:
            return Dropped(DropReason.MALFORMED, "a hand-over names no holder")
        # a hand-over or a release is believed only from the drone this ledger says holds it
        if current is None:
            return Dropped(DropReason.SENDER, f"{m.sender} does not hold {m.object} (nobody does)")
        if (current.holder, current.since) != (m.sender, since):
            return Dropped(DropReason.SENDER, f"{m.sender} does not hold {m.object} ({current.holder} does)")
        jump = math.dist(m.pos, current.pos)
        if m.holder is not None and jump > self.max_jump:
            # the heir flies to m.pos: it must be where the object was, not anywhere in Q
            return Dropped(DropReason.IMPLAUSIBLE, f"{m.object} handed over {jump:.2f} m from where it was")
        if m.holder is None:
            self.forget(m.object)
            return None
        if m.holder != m.sender and len(self._live_of(m.holder, now)) >= self.max_holds:
            # a holder handed a second passes it on; more is a sender claiming new ids and handing
            # each over, which would pile holds on the heir (an heir is called by one holder only)
            return Dropped(DropReason.IMPLAUSIBLE, f"{m.holder} is handed {m.object} on top of {self.max_holds} objects")
        self._put(m.object, Hold(m.holder, since, m.pos, now, handed=True))
        return None
