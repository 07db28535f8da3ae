"""Algorithm 1 with the failsafes around it, as a pure transition function.

``advance(state, seen, rules)`` takes what the companion saw this tick and returns the next
state and the one-shot ``Action`` to send (take off, start offboard, land), if any. What to
fly while in a state is the caller's: the QP while searching, the way home while returning,
zero while holding, nothing at all while someone else flies the vehicle.

Failsafes: no ground station (globals, or the φ tiles around the drone) for
``ground_timeout`` → hover, then after ``hold_timeout`` return to the pad and land; the
vehicle left the commanded mode (a pilot or the autopilot's own failsafe took over) → stop
commanding and report it, never fight it; MAVLink silent for ``link_timeout`` → report, and
pick up again when it is back, where it was: a drone someone else flew or landed (OVERRIDDEN,
IDLE) stays theirs; a battery gauge that went silent (``Seen.E`` NaN) → return and land; a
command the autopilot refused (``Seen.failed``) → tried again up to ``max_attempts`` times,
then the state that is safe without it, with the reason saying what failed.

The operator's commands (``obey``) become standing orders that ``advance`` reads
(``Seen.orders``): home (LAND, RETURN_ALL) flies the drone to its pad, lands it and keeps it
IDLE until a TAKE_OFF; a pause hovers it (HOLDING) and keeps it on its pad. Neither outranks
energy: a low battery goes home whatever the orders, and a paused drone without a ground
station still goes home after ``hold_timeout``. A drone a pilot flies is never taken back.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from gammawatch.config import Deployment
from gammawatch.protocol import Fsm, Refusal, Verb


class Action(enum.Enum):
    """A one-shot autopilot action Algorithm 1 asks for (MAVSDK's Action and Offboard plugins)."""

    TAKE_OFF = "take_off"
    START_OFFBOARD = "start_offboard"
    LAND = "land"


@dataclass(frozen=True, slots=True)
class Rules:
    """Algorithm 1's thresholds and the failsafes' timings, all from the deployment (``of``)."""

    E_min: float
    E_max: float
    d_chg: float  # a drone within this of its pad's centre is on the pad (charges there)
    altitude: float
    ground_timeout: float  # without globals or φ tiles this long: hover
    hold_timeout: float  # hovering this long without the ground station: go home
    takeoff_timeout: float  # still on the ground this long after a take-off: try again
    override_grace: float  # a mode change shorter than this is MAVSDK catching up
    altitude_tolerance: float
    max_attempts: int  # a refused action is sent this many times in all
    retry_after: float  # s on the pad after a take-off failed max_attempts times
    E_go: float  # the charge from which a drone the rota calls up early takes off
    # a landing in the commanded mode hands the vehicle to the autopilot's landing this high (m),
    # or once this long (s) has passed: an altitude estimate that drifts up (PX4 SIH's, after
    # its barometer timed out) must not keep a drone descending on the ground
    touchdown_altitude: float
    descent_timeout: float
    charge_stall_s: float = 300.0  # s on the ground with E not rising that is not charging

    @property
    def home_radius(self) -> float:
        """The way home (and a take-off in the commanded mode) converges within this of the pad's
        centre, so that it crosses ``d_chg / 2``, where the landing starts: the autopilot's landing
        drifts on (PX4 SITL: 0.2–0.3 m), and one begun at d_chg by a pad 0.4 m from Q's edge
        came down outside Q."""
        return self.d_chg / 4.0

    def over_pad(self, pad_distance: float) -> bool:
        """Within d_chg / 2 of the pad's centre: where a landing starts at any speed."""
        return pad_distance <= self.d_chg / 2.0

    def lands_here(self, seen: Seen) -> bool:
        """Over the pad for a landing: within d_chg / 2, or within d_chg and settled there."""
        return self.over_pad(seen.pad_distance) or (seen.pad_distance <= self.d_chg and seen.speed <= SETTLED_SPEED)

    @classmethod
    def of(cls, cfg: Deployment) -> Rules:
        c, q = cfg.companion, cfg.controller
        return cls(
            E_min=q.E_min, E_max=q.E_max, d_chg=q.d_chg, altitude=c.altitude, ground_timeout=c.ground_timeout,
            hold_timeout=c.hold_timeout, takeoff_timeout=c.takeoff_timeout, override_grace=c.override_grace,
            altitude_tolerance=c.altitude_tolerance, max_attempts=c.max_attempts, retry_after=c.retry_after,
            E_go=cfg.rota.go_from(q.E_min, q.E_max), charge_stall_s=c.charge_stall_s,
            touchdown_altitude=c.touchdown,
            # twice the descent at the commanded rate, and the grace for MAVSDK to catch up
            descent_timeout=2.0 * (c.altitude - c.touchdown) / c.max_climb + c.override_grace,
        )


@dataclass(frozen=True, slots=True)
class Orders:
    """The operator's standing orders for this drone (``obey``)."""

    home: bool = False  # LAND or RETURN_ALL: to the pad, land and stay IDLE until TAKE_OFF
    paused: bool = False  # PAUSE until RESUME: hover where it is; no take-off


@dataclass(frozen=True, slots=True)
class Seen:
    """One tick's observations."""

    t: float  # monotonic
    link_ok: bool
    on_ground: bool
    armed: bool
    commanded: bool  # in the mode that follows our setpoints
    alt: float
    E: float
    pad_distance: float
    ground_age: float  # seconds since the last globals of the followed ground station
    pad_clear: bool = True  # no flying drone within the avoidance distance of the drone on its pad
    tiles_age: float = 0.0  # seconds since φ around the drone was last complete and fresh
    failed: tuple[Action, str] | None = None  # an action the autopilot refused since last tick
    busy: bool = False  # an action is under way (the vehicle may be between modes for it)
    # the autopilot climbs in the mode that follows our setpoints (ArduPilot's GUIDED take-off,
    # PX4's offboard one): out of it in the air during a take-off, someone else has the vehicle
    takeoff_commanded: bool = False
    # the station's charging rota, if one is heard: None (Algorithm 1 alone), or whether it
    # calls this drone up (take off) and home (return early)
    rota: tuple[bool, bool] | None = None
    orders: Orders = Orders()
    speed: float = math.inf  # measured horizontal speed (m/s); unknown: not settled
    # why the ground station's globals are being refused, when they are: for this clock (stale or
    # future) or as another deployment's (its roster, field or search differ). The station is
    # there, and this, not its absence, is the fault to name
    refused: Refusal | None = None
    # E a landing drains beyond what the config's K_chg says (the measured drain's excess over a
    # landing's time), kept above E_min: a pack draining faster than the deployment says still
    # lands with the reserve the autopilot's failsafe is set below (the fault tests: a pack at
    # twice the config's drain landed at 1200, 75 below that failsafe, from E_min over its pad)
    landing_reserve: float = 0.0
    # in the autopilot's landing mode, the one our LAND action puts it in
    landing: bool = False
    # the vehicle's position is known and inside Q: a PX4 SITL instance not yet settled put its
    # pad 0.47 m outside the field, took off from there and was lost to a failsafe
    position_ok: bool = True
    # a landing descends in the commanded mode, over the pad under the QP, down to
    # ``Rules.touchdown_altitude``; then the autopilot's landing touches down (docs/design.md §5)
    commanded_landing: bool = False

    @property
    def descends(self) -> bool:
        """A landing now descends in the commanded mode: configured so, and the vehicle in it."""
        return self.commanded_landing and self.commanded


# states someone else put the vehicle in: no link gap hands it back to Algorithm 1
_NOT_OURS = (Fsm.OVERRIDDEN, Fsm.IDLE)
# m/s: a drone within d_chg of its pad this slow has come as near as its rows let it (a
# neighbour over the pad, a fence beside it): it lands there rather than wait
SETTLED_SPEED = 0.05


@dataclass(frozen=True, slots=True)
class State:
    """A companion starts as LINK_LOST: it learns on the first telemetry what the vehicle does.

    IDLE (after someone else landed the vehicle) is left only by an operator's command.
    """

    fsm: Fsm = Fsm.LINK_LOST
    since: float = 0.0  # when this state was entered
    not_commanded_since: float | None = None  # first tick out of the commanded mode
    reason: str = "connecting"
    before: Fsm | None = None  # LINK_LOST: the state the link was lost in (None: never linked)
    attempts: int = 0  # of the action this state sent, refused so far
    charged: tuple[float, float] | None = None  # CHARGING: (t, E) when E last rose
    touchdown: bool = True  # LANDING: the autopilot's landing was asked for (False: still descending in ours)

    def to(self, fsm: Fsm, t: float, reason: str, *, attempts: int = 0) -> State:
        return State(fsm=fsm, since=t, reason=reason, attempts=attempts)


def advance(state: State, seen: Seen, rules: Rules) -> tuple[State, Action | None]:
    t, f = seen.t, state.fsm
    if not seen.link_ok:
        if f is Fsm.LINK_LOST:
            return state, None
        return replace(state.to(Fsm.LINK_LOST, t, "no MAVLink telemetry"), before=f), None
    if f is Fsm.LINK_LOST:
        # pick up from what the vehicle is doing now, where the link was lost
        if state.before in _NOT_OURS:
            return state.to(state.before, t, f"MAVLink back: still {state.before.value}"), None
        if seen.on_ground:
            return state.to(Fsm.CHARGING, t, "MAVLink back, on the ground"), None
        if state.before is Fsm.LANDING and seen.landing:
            # our landing goes on: a telemetry gap during it had read as a take-over, and the
            # drone then sat IDLE on its pad for good (a 600 s five-drone demo under load)
            return state.to(Fsm.LANDING, t, "MAVLink back: still landing"), None
        if state.before is Fsm.LANDING and seen.descends:
            # our descent goes on, from where the gap left it (HOLDING would climb it back)
            return land(state, t, "MAVLink back", descend=True)
        return state.to(Fsm.HOLDING if seen.commanded else Fsm.OVERRIDDEN, t, "MAVLink back, in the air"), None
    landed = seen.on_ground and not seen.armed
    if seen.failed is not None and not (seen.failed[0] is Action.LAND and landed):  # a LAND refused once down is moot
        return _refused(state, *seen.failed, t, rules)

    flying_ours = f in (Fsm.AIRBORNE, Fsm.RETURNING, Fsm.HOLDING) or (
        f is Fsm.TAKING_OFF and seen.takeoff_commanded and not seen.on_ground
    ) or (f is Fsm.LANDING and not state.touchdown)
    if flying_ours:
        if seen.commanded or seen.busy:
            # out of the commanded mode while our own command runs is not a take-over
            state = replace(state, not_commanded_since=None)
        elif state.not_commanded_since is None:
            state = replace(state, not_commanded_since=t)
        elif t - state.not_commanded_since >= rules.override_grace:
            return state.to(Fsm.OVERRIDDEN, t, "the vehicle left the commanded mode: not fighting it"), None

    ground_ok = seen.ground_age <= rules.ground_timeout
    tiles_ok = seen.tiles_age <= rules.ground_timeout
    # NaN when the gauge is silent: an unknown battery is treated as an empty one
    battery_low = not seen.E > rules.E_min + seen.landing_reserve
    low = "E_min" + (f" + {seen.landing_reserve:.0f} for a landing at the drain measured" if seen.landing_reserve > 0 else "")
    match f:
        case Fsm.CHARGING | Fsm.IDLE if not seen.on_ground:
            return state.to(Fsm.OVERRIDDEN, t, "airborne without our take-off"), None
        case Fsm.CHARGING:
            # a take-off climbs through the mission altitude's traffic: only into clear air;
            # after take-offs that failed, only once the pad has waited retry_after
            waited = state.attempts == 0 or t - state.since >= rules.retry_after
            # Algorithm 1 takes off at E_max; a rota, when heard, may call a drone up early (from E_go)
            called = seen.rota is not None and seen.rota[0] and seen.E >= rules.E_go
            charged = seen.E >= rules.E_max or called
            if seen.orders.home:
                return state.to(Fsm.IDLE, t, "the operator's land: staying on the pad"), None
            if charged and ground_ok and seen.position_ok and seen.pad_clear and waited and not seen.orders.paused:
                why = f"charged (E = {seen.E:.0f})" + (", called up early by the rota" if called else "")
                return state.to(Fsm.TAKING_OFF, t, why), Action.TAKE_OFF
            if charged and not ground_ok and state.reason != (why := f"charged, not taking off: {_no_station(seen)}"):
                return replace(state, reason=why), None  # say why it waits
            if charged and not seen.position_ok and state.reason != (
                why := "charged, not taking off: the autopilot gives no position inside the field yet"
            ):
                return replace(state, reason=why), None
            stalled = state.reason.startswith("not charging")
            if not math.isfinite(seen.E):  # a silent gauge says nothing of the charge: start again
                return replace(state, charged=None), None
            if state.charged is None or seen.E > state.charged[1]:
                rose = stalled and state.charged is not None
                return replace(state, charged=(t, seen.E), reason="charging again" if rose else state.reason), None
            if seen.E < rules.E_max and t - state.charged[0] >= rules.charge_stall_s and not stalled:
                # a drone that landed off its pad, or whose charger is down, waited for good in
                # silence (issue 13's soak): it still waits, as nothing but charge makes a flight
                # safe, and says why for the operator
                return replace(state, reason=(
                    f"not charging: E = {seen.E:.0f} for {t - state.charged[0]:.0f} s, {seen.pad_distance:.2f} m from "
                    f"its pad's centre (d_chg {rules.d_chg:g} m)"
                )), None
        case Fsm.TAKING_OFF:
            if seen.orders.home:
                return land(state, t, "the operator's land, during the take-off", descend=seen.descends)
            # in the air, not merely at the altitude: a PX4 SITL instance whose home was not yet
            # set read 1.2 m on its pad, started offboard there and was taken for overridden
            if not seen.on_ground and seen.alt >= rules.altitude - rules.altitude_tolerance:
                return state.to(Fsm.AIRBORNE, t, "at mission altitude"), Action.START_OFFBOARD
            if seen.on_ground and not seen.armed and t - state.since >= rules.takeoff_timeout:
                # the autopilot refused it all along: back to the pad's rules, which retry
                return state.to(Fsm.CHARGING, t, "the take-off never happened"), None
        case Fsm.AIRBORNE:
            if battery_low and rules.lands_here(seen):
                return land(state, t, f"E = {seen.E:.0f} ≤ {low} over the pad", descend=seen.descends)
            if battery_low:
                # the energy row (soft, ε_ν) did not bring it home in time: go there now
                return state.to(Fsm.RETURNING, t, f"E = {seen.E:.0f} ≤ {low} away from the pad"), None
            if seen.orders.home:
                return state.to(Fsm.RETURNING, t, f"the operator's land (E = {seen.E:.0f})"), None
            if seen.rota is not None and seen.rota[1]:
                # early only: a drone the energy rules send home goes home whatever the rota says
                return state.to(Fsm.RETURNING, t, f"the rota calls it home early (E = {seen.E:.0f})"), None
            if not ground_ok:
                return state.to(Fsm.HOLDING, t, _no_station(seen, since=True)), None
            if not tiles_ok:
                return state.to(Fsm.HOLDING, t, f"no φ tiles around the drone for {seen.tiles_age:.1f} s"), None
            if seen.orders.paused:
                return state.to(Fsm.HOLDING, t, "paused by the operator"), None
        case Fsm.RETURNING:
            # low battery or no ground station: either way the pad is where this ends
            if rules.lands_here(seen):
                return land(state, t, "over the pad", descend=seen.descends)
        case Fsm.HOLDING:
            if battery_low:
                return state.to(Fsm.RETURNING, t, f"E = {seen.E:.0f} ≤ {low} while holding"), None
            if seen.orders.home:
                return state.to(Fsm.RETURNING, t, "the operator's land"), None
            if seen.orders.paused and ground_ok:
                return state, None  # the pause holds while the station is there; without it, home
            if ground_ok and tiles_ok:
                return state.to(Fsm.AIRBORNE, t, "ground station back"), None
            if t - state.since >= rules.hold_timeout:
                return state.to(Fsm.RETURNING, t, "no ground station: going home"), None
        case Fsm.LANDING:
            # the hand-over only to a vehicle in our mode: one a pilot took is left to the grace,
            # then OVERRIDDEN (above), never given a LAND
            ours = (seen.commanded or seen.busy) and state.not_commanded_since is None
            if not state.touchdown and not landed and ours and (
                seen.on_ground or seen.alt <= rules.touchdown_altitude or t - state.since >= rules.descent_timeout
            ):
                why = f"{seen.alt:.2f} m: the autopilot lands" if seen.alt <= rules.touchdown_altitude else (
                    "on the ground: the autopilot lands" if seen.on_ground else
                    f"still at {seen.alt:.2f} m after {t - state.since:.0f} s of descent: the autopilot lands"
                )
                return replace(state, touchdown=True, reason=why), Action.LAND
            if seen.on_ground and not seen.armed:
                if seen.orders.home:
                    return state.to(Fsm.IDLE, t, "landed on the operator's order: waiting for a take-off"), None
                return state.to(Fsm.CHARGING, t, "landed"), None
        case Fsm.OVERRIDDEN:
            if seen.on_ground and not seen.armed:
                return state.to(Fsm.IDLE, t, "landed by another: waiting for the operator"), None
            if seen.commanded and not seen.on_ground:
                return state.to(Fsm.HOLDING, t, "command handed back"), None
    return state, None


def land(state: State, t: float, reason: str, *, descend: bool) -> tuple[State, Action | None]:
    """Into LANDING: the autopilot's landing now, or first a descent in the commanded mode
    (``descend``: ``Seen.commanded_landing`` and in that mode), which the LANDING state hands to
    it near the ground. The companion's own landing before exit comes in here too."""
    if descend:
        return replace(state.to(Fsm.LANDING, t, f"{reason}: descending"), touchdown=False), None
    return state.to(Fsm.LANDING, t, reason), Action.LAND


def _no_station(seen: Seen, since: bool = False) -> str:
    """Why the station is not heard: gone, or there and its globals refused (``Seen.refused``).
    Built only when a transition says it, not every control tick."""
    if seen.refused is None:
        return f"no ground station for {seen.ground_age:.1f} s" if since else "no ground station"
    return f"the station's globals are refused: {seen.refused.why}"


def _refused(state: State, command: Action, why: str, t: float, rules: Rules) -> tuple[State, Action | None]:
    """The autopilot refused ``command``: send it again, or after ``max_attempts`` do without it."""
    attempts = state.attempts + 1
    if command is Action.LAND or attempts < rules.max_attempts:
        # landing is the safe end of every path: it is asked for again, however often refused
        return replace(state, attempts=attempts, reason=f"{command.value} refused ({why}), attempt {attempts + 1}"), command
    if command is Action.TAKE_OFF:
        reason = f"take-off refused {attempts} times ({why}): on the pad for {rules.retry_after:g} s"
        return state.to(Fsm.CHARGING, t, reason, attempts=attempts), None
    # START_OFFBOARD: in the air, and the vehicle will not follow our setpoints
    return state.to(Fsm.LANDING, t, f"offboard refused {attempts} times ({why}): landing"), Action.LAND


@dataclass(frozen=True, slots=True)
class Obeyed:
    """What an operator's command did: the state and orders after it, and the answer (``Ack``)."""

    state: State
    orders: Orders
    ok: bool
    detail: str


def obey(state: State, orders: Orders, verb: Verb, t: float) -> Obeyed:
    """Take an operator's command for this drone (LAND and TAKE_OFF already checked to name it).

    Its effect on the flight is ``advance``'s, through the orders; only TAKE_OFF acts at once,
    handing an IDLE drone back to Algorithm 1 (on its pad: it takes off once charged).
    """
    f = state.fsm
    pilot = f is Fsm.OVERRIDDEN or (f is Fsm.LINK_LOST and state.before is Fsm.OVERRIDDEN)
    match verb:
        case Verb.LAND | Verb.RETURN_ALL:
            after = replace(orders, home=True)
            if pilot:
                return Obeyed(state, after, False, "a pilot flies it: not taken back; it stays down once landed")
            where = {Fsm.IDLE: "already on the ground", Fsm.CHARGING: "stays on its pad", Fsm.LANDING: "landing"}
            return Obeyed(state, after, True, where.get(f, "going home to land"))
        case Verb.TAKE_OFF:
            after = replace(orders, home=False)
            if pilot:
                return Obeyed(state, after, False, "a pilot flies it: land it first")
            if f is Fsm.IDLE:
                back = state.to(Fsm.CHARGING, t, "the operator's take-off: back in the mission")
                return Obeyed(back, after, True, "back in the mission: takes off once charged" + (
                    " (the search is paused: after the resume)" if orders.paused else ""
                ))
            return Obeyed(state, after, True, f"in the mission already ({f.value})")
        case Verb.PAUSE:
            return Obeyed(state, replace(orders, paused=True), True, "hovering" if f.covers else "no take-off until the resume")
        case Verb.RESUME:
            return Obeyed(state, replace(orders, paused=False), True, "searching again" if f.covers else "resumed")
    return Obeyed(state, orders, False, f"{verb.value} is the ground station's")
