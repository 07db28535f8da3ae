"""The companion's Watcher: its camera's sightings, and custody of objects among the team.

The detector thread reports what the camera sees; each control tick ``target`` decides, from
the ledger (``custody``), whether this drone surveils an object:

* it claims a confident sighting of an object nobody holds, if it holds nothing yet;
* while it holds one and is AIRBORNE it repeats its claim as a heartbeat, follows the
  object with its own sightings, and returns the object's position (Δ = 1);
* when its energy row will soon call it home (``surveillance.handover_lead_s`` ahead,
  ``_leaving``), it calls an heir, the nearest drone it hears searching (AIRBORNE, Δ = 0,
  holding nothing), in its claims; the heir flies to the object's far side from the holder's
  pad (``_waiting_point``), and once it is within ``surveillance.relief_distance`` the holder
  hands over, still watching: custody waits for no flight across the field. With nobody to
  call it watches on;
* when it leaves AIRBORNE (going to charge, holding, a pilot took over) it hands the object
  to its heir, or the nearest drone searching, or releases it when there is none; the new holder
  flies to the last known position until its own camera finds the object there, and releases
  it if it does not within ``surveillance.lost_after``.

Every received message passes the protocol's ``Inbox`` (schema, field, finite, inside Q,
fresh, sender matching the key, drones the deployment lists, plausible values); states pass
their sender's order (``SenderOrder``); a claim is believed only near its claimer's last
state (a camera sees below the drone), and custody messages then pass the ledger's rules.
What breaks them is counted with the other drops.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from gammawatch.camera import CameraModel, Pose, PoseHistory
from gammawatch.certificate import energy_binds_within
from gammawatch.config import Deployment
from gammawatch.protocol import (
    Custody,
    CustodyAction,
    Detection,
    DroneState,
    Dropped,
    DropReason,
    Fsm,
    Inbox,
    Keys,
    Kind,
    Tiling,
    Validator,
    encode,
)

from .camera import open_camera
from .custody import Hold, Ledger
from .debounce import Debounce
from .detector import DetectorThread, Sighting
from .detectors import make_detector

_log = logging.getLogger(__name__)



class Surveillance:
    def __init__(self, cfg: Deployment, drone_id: str, *, wall: Callable[[], float] = time.time) -> None:
        drones = {d.id: d for d in cfg.drones}
        if drone_id not in drones:
            raise KeyError(f"drone {drone_id!r} is not in the config (drones: {', '.join(drones)})")
        self.me, self.wall = drone_id, wall
        self.keys = Keys(cfg.mission)
        self.field = cfg.field.grid()
        self.fingerprint = self.field.fingerprint()
        self.drone_timeout = cfg.ground.drone_timeout
        self.inbox = Inbox(Validator(
            self.keys, Tiling(self.field, cfg.ground.tile_cells), cfg.limits(), max_age=cfg.ground.max_age, clock=wall,
        ))
        self.order = cfg.sender_order()
        self.timing = t = cfg.surveillance  # thresholds and timings, documented in the config
        self.relief_distance = cfg.relief_distance()
        # a called heir waits a quarter of the way from the avoidance reach to relief_distance,
        # on the object's far side from the holder's pad, its target disc (d_sur) inside the set
        # the fence rows hold
        self.pads = {d.id: np.asarray(d.pad, dtype=float) for d in cfg.drones}
        reach = cfg.controller.d_avd + cfg.controller.avoid_margin
        self._wait_radius = reach + 0.25 * (self.relief_distance - reach)
        inset = cfg.fence_inset() + cfg.controller.d_sur
        self._inside = (
            np.array([self.field.x_min + inset, self.field.y_min + inset]),
            np.array([self.field.x_max - inset, self.field.y_max - inset]),
        )
        # (K_chg, β₃, lead) of the one rule by which this drone hands over early and by which a
        # neighbour is no heir, read from h_chg alike (the config's K_chg: each drone's own
        # estimate is its companion's, and both sides must reach the same verdict)
        self._leaving_rule = (cfg.controller.K_chg, cfg.controller.beta_chg, t.handover_lead_s)
        self.ledger = Ledger(drone_id, t.hold_timeout, max_jump=t.handover_jump)
        self._lock = threading.Lock()
        self.poses = PoseHistory(rate=cfg.companion.control_rate)  # where each frame was taken
        self._sightings: dict[str, tuple[Sighting, float]] = {}  # object → latest confident one, when in view
        self._team: dict[str, tuple[DroneState, float]] = {}  # drone → latest state, when heard
        self._beat = -float("inf")  # monotonic time of the last heartbeat
        self._h_chg: float | None = None  # the last h_chg of this flight (eq. 16)
        self._left = -float("inf")  # monotonic time this drone was last leaving
        # the call obeyed: (object, caller, since), when it first came, when its caller last left
        self._call: tuple[tuple[str, str, float], float, float] | None = None
        self._called_at = -float("inf")  # monotonic time this holder called its current heir
        # a searcher this near the object reaches it within half the lead: the heir is the one
        # with the most energy to spare among those, so that it holds longest
        self._reach = 0.5 * t.handover_lead_s * (cfg.controller.u_max or 1.0)
        me, section = drones[drone_id], drones[drone_id].detector
        self.min_confidence = t.min_confidence if section.min_confidence is None else section.min_confidence
        self.debounce = Debounce(section.confirm_k, section.confirm_m)
        self.detector = None
        if me.camera != "none":
            model = CameraModel(me.camera_model.model())
            detector = make_detector(section, model)
            source = open_camera(me.camera, cfg, self.poses.latest, model.config, pose_at=self.poses.at, latency=me.camera_model.latency_s)
            self.detector = None if source is None else DetectorThread(source, detector, model, self.on_sightings)
        self._session: zenoh.Session | None = None
        self._subs: list[zenoh.Subscriber] = []
        self._detections: zenoh.Publisher | None = None

    # --- the Watcher protocol

    def start(self, session: zenoh.Session) -> None:
        self._session = session
        self._subs = [
            session.declare_subscriber(self.keys.custodies, self.inbox.callback(Kind.CUSTODY, self.on_custody)),
            session.declare_subscriber(self.keys.detections, self.inbox.callback(Kind.DETECTION, self.on_detection)),
            session.declare_subscriber(self.keys.states, self.inbox.callback(Kind.STATE, self.on_state)),
        ]
        self._detections = session.declare_publisher(self.keys.detection(self.me))
        if self.detector is not None:
            self.detector.start()

    def target(
        self, now: float, p: np.ndarray, alt: float, fsm: Fsm, heading: float = 0.0, *, h_chg: float | None = None,
    ) -> np.ndarray | None:
        self.poses.add(now, (float(p[0]), float(p[1]), float(alt), float(heading)))  # the camera turns with the drone
        watching = fsm is Fsm.AIRBORNE
        # a tick without a step (tiles or globals missing) has no h_chg: the last one stands, or
        # a call flipped on and off with the tiles; a drone not in the air has none
        self._h_chg = (h_chg if h_chg is not None else self._h_chg) if watching else None
        # a holder hovering over its object was pulled off it by the energy row while still
        # AIRBORNE, and custody had gaps until it handed over on leaving (held 34–71 % of the time)
        leaving = self._leaving(self._h_chg)
        if leaving:
            self._left = now
        with self._lock:
            held = self.ledger.held_by(self.me, now)
            if not held and watching and not leaving:
                held = self._claim_in_view(now)
            keep = held[0] if held and watching else None
            # a call stands until the holder has not been leaving for hold_timeout: an energy
            # estimate at the threshold must not call and call off at the tick rate
            calling = now - self._left <= self.timing.hold_timeout
            if keep is not None and self._relieved(keep, calling, now):
                keep = None  # the heir it called is near: it takes over while we still watch
            for obj in held:
                if obj != keep:  # charging, relieved, or handed a second object: one drone, one object
                    self._pass_on(obj, now)
            if keep is not None:
                return self._follow(keep, now)
            called = self._call_to_obey(now) if watching and not held and not leaving else None
            # called to take an object over: fly to it (Δ = 1), to be handed it there
            return None if called is None else self._waiting_point(called)

    def drops(self) -> dict[str, int]:
        """The messages dropped, and what the detector said that was refused (``detector_<reason>``)."""
        refused = {} if self.detector is None else {f"detector_{k}": n for k, n in self.detector.refused.items() if n}
        return self.inbox.counter.per_reason() | refused

    def close(self) -> None:
        if self.detector is not None:
            self.detector.close()
            _log.info("%s: detector ran at %.1f Hz", self.me, self.detector.rate)
        for sub in self._subs:
            sub.undeclare()
        if self._detections is not None:
            self._detections.undeclare()
        self._subs, self._detections = [], None

    # --- what the camera and the others say (other threads)

    def pose(self) -> Pose | None:
        return self.poses.latest()

    def on_sightings(self, sightings: list[Sighting]) -> None:
        """One frame's sightings: the confident ones count towards the debounce; an object in view
        keeps its last position through the frames that missed it, and is reported when seen."""
        now, wall = time.monotonic(), self.wall()
        confident = {s.object: s for s in sightings if s.confidence >= self.min_confidence and self.field.contains(s.pos)}
        with self._lock:
            in_view = self.debounce.frame(set(confident))
            for obj in in_view:
                seen = confident.get(obj) or self._sightings.get(obj, (None, now))[0]
                if seen is not None:
                    self._sightings[obj] = (seen, now)
        publisher = self._detections
        if publisher is None:
            return
        for s in (confident[obj] for obj in in_view if obj in confident):
            publisher.put(encode(Detection(
                field=self.fingerprint, t=wall, drone=self.me, object=s.object, pos=s.pos, confidence=s.confidence,
            )))

    def on_custody(self, m: Custody) -> Dropped | None:
        if m.sender == self.me:
            return None  # our own, heard back: the ledger has it already
        now = time.monotonic()
        with self._lock:
            held = self.ledger.live(m.object, now)
            # a new claim is of the claimer's own camera; a holder's heartbeat may come from
            # an heir still flying to where the object was handed over
            new = m.action is CustodyAction.CLAIM and (held is None or held.holder != m.sender)
            verdict = (self._far_from(m.sender, m.pos, now) if new else None) or self.ledger.receive(m, now)
        if verdict is not None:
            _log.warning("%s: custody of %s from %s dropped: %s", self.me, m.object, m.sender, verdict.detail)
        return verdict

    def _far_from(self, drone: str, pos: tuple[float, float], now: float) -> Dropped | None:
        """Why a sighting at ``pos`` cannot be ``drone``'s camera's, if it cannot."""
        heard = self._team.get(drone)
        if heard is None or now - heard[1] > self.drone_timeout:
            return Dropped(DropReason.IMPLAUSIBLE, f"a sighting by {drone}, whose state is not heard")
        gap = float(np.hypot(heard[0].pos[0] - pos[0], heard[0].pos[1] - pos[1]))
        if gap > self.timing.claim_range:
            return Dropped(DropReason.IMPLAUSIBLE, f"{drone} sees an object {gap:.2f} m from itself")
        return None

    def on_detection(self, m: Detection) -> Dropped | None:
        if m.drone == self.me:
            return None
        with self._lock:
            refused = self._far_from(m.drone, m.pos, time.monotonic())
            if refused is None:
                self.ledger.detected(m)
        return refused

    def on_state(self, s: DroneState) -> Dropped | None:
        if s.id == self.me:
            return None
        now = time.monotonic()
        refused = self.order.check(s.id, s.seq, s.t, s.pos, now)
        if refused is None:
            with self._lock:
                self._team[s.id] = (s, now)
        return refused

    # --- decisions (under the lock, on the control loop's thread)

    def _claim_in_view(self, now: float) -> list[str]:
        in_view = sorted(
            (s for s, seen in self._sightings.values() if now - seen <= self.timing.sighting_age), key=lambda s: -s.confidence,
        )
        for s in in_view:
            if self.ledger.live(s.object, now) is None:
                hold = self.ledger.take(s.object, self.me, self.wall(), s.pos, now)
                self._send(s.object, CustodyAction.CLAIM, self.me, hold.pos, hold.since)
                self._beat = now
                _log.info("%s: claims %s at (%.2f, %.2f)", self.me, s.object, *s.pos)
                return [s.object]
        return []

    def _follow(self, obj: str, now: float) -> np.ndarray | None:
        """Surveil ``obj``: track it with our own sightings, keep the claim alive; p_o or None."""
        seen = self._sightings.get(obj)
        if seen is not None and now - seen[1] <= self.timing.sighting_age:
            self.ledger.move(obj, seen[0].pos)
        hold = self.ledger.own(obj)
        # our own hold's ``heard`` is when we got it: a drone handed an object starts looking then
        if now - max(hold.heard, seen[1] if seen else -float("inf")) > self.timing.lost_after:
            _log.info("%s: has not seen %s for %.0f s, releasing it", self.me, obj, self.timing.lost_after)
            self._release(obj, now)
            return None
        if now - self._beat >= self.timing.heartbeat:
            self._send(obj, CustodyAction.CLAIM, self.me, hold.pos, hold.since, heir=hold.heir)
            self._beat = now
        return np.array(hold.pos)

    def _relieved(self, obj: str, calling: bool, now: float) -> bool:
        """Whether this holder hands ``obj`` over now: when its energy row will soon call it home
        it calls an heir, and hands over once the heir is within ``relief_distance`` of the object
        and its row binds (it must go: handing over on the heir's arrival cut each hold by up to
        the lead, and custody is lost at every hand-over); with nobody to call it watches on. A
        holder not ``calling`` calls nobody."""
        hold = self.ledger.own(obj)
        heir = self._heir(obj, hold, now) if calling else None
        if heir != hold.heir:
            self._called_at = now
            self.ledger.call(obj, heir)
            self._send(obj, CustodyAction.CLAIM, self.me, hold.pos, hold.since, heir=heir)
            self._beat = now
            _log.info("%s: calls %s to take %s over", self.me, heir or "nobody", obj)
        return heir is not None and self._near(heir, hold.pos, now) and self._must_go(now)

    def _pass_on(self, obj: str, now: float) -> None:
        hold = self.ledger.own(obj)
        heir = self._heir(obj, hold, now)
        if heir is None:
            _log.info("%s: nobody is searching to take %s over, releasing it", self.me, obj)
            self._release(obj, now)
            return
        self.ledger.take(obj, heir, hold.since, hold.pos, now)
        self._send(obj, CustodyAction.HANDOVER, heir, hold.pos, hold.since)
        _log.info("%s: hands %s over to %s", self.me, obj, heir)

    def _heir(self, obj: str, hold: Hold, now: float) -> str | None:
        """Who takes ``hold``'s object over: the heir it has called while that one can, else of
        the drones searching (AIRBORNE, Δ = 0, holding nothing) the one with the highest h_chg
        among those that reach the object in half the hand-over lead, or the nearest when none
        does. A drone another holder's earlier call has (every ledger ranks calls alike,
        ``Ledger.calling``) is nobody else's."""
        busy = self.ledger.holders(now)
        able = {
            s.id: s for s, heard in self._team.values()
            if now - heard <= self.drone_timeout and s.fsm is Fsm.AIRBORNE and s.id not in busy
            # not one its energy row calls home soon too: the two handed the object to and fro
            # at 20 Hz (162 hand-overs in a demo) while both went home
            and not self._leaving(s.cert.h_chg)
            and ((called := self.ledger.calling(s.id, now)) is None or called[0] == obj)
        }
        if hold.heir in able:  # flying to the object for us (Δ = 1 on its way)
            return hold.heir
        searching = [(float(np.hypot(s.pos[0] - hold.pos[0], s.pos[1] - hold.pos[1])), k) for k, s in able.items() if s.delta == 0]
        # (a state without h_chg, of a tick without a step, has not said how long it can stay)
        spare = [(-_h_chg_or_least(able[k].cert.h_chg), k) for d, k in searching if d <= self._reach]
        return min(spare)[1] if spare else min(searching)[1] if searching else None

    def _call_to_obey(self, now: float) -> Hold | None:
        """The hold whose holder has called this drone, if the call is believable: the caller's own
        fresh state shows it AIRBORNE, surveilling (Δ = 1), within ``claim_range`` of the object
        and leaving by its h_chg (the rule it calls by), and the call is not older than
        ``lost_after`` (a relief flight crosses the field in less). Else a forged heartbeat
        could send this drone anywhere in Q and keep it there (found by review)."""
        call = self.ledger.calling(self.me, now)
        if call is None:
            self._call = None
            return None
        obj, hold = call
        key = (obj, hold.holder, hold.since)
        if self._call is None or self._call[0] != key:
            self._call = (key, now, -float("inf"))
        heard = self._team.get(hold.holder)
        if now - self._call[1] > self.timing.lost_after or heard is None or now - heard[1] > self.drone_timeout:
            return None
        s = heard[0]
        # (a state of a tick without a step carries no h_chg); the caller counts as leaving for
        # hold_timeout after its state last said so, as its call stands that long (target)
        if s.cert.h_chg is None or self._leaving(s.cert.h_chg):
            self._call = (key, self._call[1], now)
        leaving = now - self._call[2] <= self.timing.hold_timeout
        near = float(np.hypot(s.pos[0] - hold.pos[0], s.pos[1] - hold.pos[1])) <= self.timing.claim_range
        return hold if s.fsm is Fsm.AIRBORNE and s.delta == 1 and leaving and near else None

    def _waiting_point(self, hold: Hold) -> np.ndarray:
        """Where a called heir waits for ``hold``'s object: ``_wait_radius`` beyond it, away from
        its holder's pad. The holder hands over once its energy row binds and then flies home,
        straight away from the heir, which follows as the pair opens; waiting on the side it
        came from, the heir took 2.8–4 s to reach the object after a hand-over, the holder's way
        home often running across it (docs/design.md §8)."""
        obj = np.asarray(hold.pos, dtype=float)
        pad = self.pads.get(hold.holder)
        away = obj - pad if pad is not None else np.zeros(2)
        norm = float(np.hypot(*away))
        if norm < 1e-6:  # the object on the holder's pad (or no pad known): no side is better
            return obj
        return np.clip(obj + self._wait_radius * away / norm, *self._inside)

    def _near(self, drone: str, pos: tuple[float, float], now: float) -> bool:
        s, _ = self._team[drone]
        return float(np.hypot(s.pos[0] - pos[0], s.pos[1] - pos[1])) <= self.relief_distance

    def _must_go(self, now: float) -> bool:
        """This drone's energy row binds now (eq. 16, h_chg ≤ K_chg/β₃), or its h_chg is unknown,
        or its heir has waited half ``lost_after``: an heir obeys a call that long at most, and a
        drone draining slower than the prior takes longer from the call to the binding row."""
        K, beta, _ = self._leaving_rule
        waited = now - self._called_at >= 0.5 * self.timing.lost_after
        return waited or self._h_chg is None or energy_binds_within(self._h_chg, K, beta, 0.0)

    def _leaving(self, h_chg: float | None) -> bool:
        """The energy row of a drone with this h_chg calls it home within the hand-over lead."""
        return h_chg is not None and energy_binds_within(h_chg, *self._leaving_rule)

    def _release(self, obj: str, now: float) -> None:
        hold = self.ledger.own(obj)
        self.ledger.forget(obj)
        self._send(obj, CustodyAction.RELEASE, None, hold.pos, hold.since)

    def _send(
        self, obj: str, action: CustodyAction, holder: str | None, pos: tuple[float, float], since: float,
        *, heir: str | None = None,
    ) -> None:
        if self._session is None:
            return
        self._session.put(self.keys.custody(obj), encode(Custody(
            field=self.fingerprint, t=self.wall(), object=obj, sender=self.me, holder=holder, action=action,
            pos=pos, since=since, heir=heir,
        )))


def _h_chg_or_least(h_chg: float | None) -> float:
    """h_chg, or −∞ for a state that carries none."""
    return -math.inf if h_chg is None else h_chg
