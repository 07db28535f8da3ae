"""The typed, versioned payloads of docs/design.md §9 (msgspec Structs, encoded as msgpack).

Every message starts with the schema version ``v``, the hash of the field it is about and
the wall-clock time ``t`` (UNIX seconds) it was made, so that a receiver can refuse another
mission's, another schema's or a stale message before it looks at anything else. Positions
are in the field's local ENU frame (metres).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from enum import StrEnum
from typing import Annotated

import msgspec

from ..params import SearchParams

# 2: integers bounded to int63, states carry their drops per reason and their search spec
# 3: states carry their vehicle's response time constant (tau); globals name the drones outside Q
# 4: commands LAND and TAKE_OFF name their drone, companions acknowledge commands (Ack)
# 5: a holder's claim names the heir it has called (an older drone would never come)
# 6: tiles and snapshots in Zstandard, not zlib (an older reader would drop every one)
# 7: globals give the airborne and searching drones as bits over the roster (Roster), not names
# 8: states say why their companion refuses the station's globals (Refusal), if it does
SCHEMA_VERSION = 8

# Every counter on the wire fits SQLite's INTEGER and numpy's int64: a larger one is refused
# at decoding (as malformed), before any code can choke on it.
Count = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
Index = Annotated[int, msgspec.Meta(ge=0, le=2**31 - 1)]  # cells and tiles of a grid
Name = Annotated[str, msgspec.Meta(max_length=64)]  # ids, operators, reasons


# a roster's bits fit 1 kB; the globals' and the rota's lists of drones are bounded by it too:
# every drone of a deployment may be silent, skewed or outside at once (a site's access point
# down), and a bound below the deployment's size made the station's own globals malformed
MAX_DRONES = 8192
# the reasons a drops count may name: a companion's are its inbox's (DropReason), its autopilot
# telemetry's and its detector's, 31 today. A state naming more would be malformed at every
# receiver, and its drone gone from their avoidance: a new reason must not be what does that
MAX_DROP_KEYS = 64


class Roster:
    """The deployment's drones in one order, their ids sorted: a set of them goes on the wire as
    one bit each (``Globals.airborne``, ``Globals.searching``). As names, the globals every
    companion hears at 20 Hz weighed 8.3 kB with 1000 drones: 165 kB/s, more than its tiles and
    its neighbours' states together (``bench scale``)."""

    __slots__ = ("digest", "ids", "index")

    def __init__(self, ids: Iterable[str]) -> None:
        self.ids = tuple(sorted(set(ids)))
        self.index = {d: k for k, d in enumerate(self.ids)}
        # a receiver whose deployment lists other drones would read the bits as other drones
        self.digest = hashlib.blake2s("\n".join(self.ids).encode(), digest_size=8).hexdigest()

    @property
    def size(self) -> int:
        """Bytes of a set of them."""
        return (len(self.ids) + 7) // 8

    def bits(self, members: Iterable[str]) -> bytes:
        """``members`` (each on the roster): bit k % 8 of byte k // 8 is ``ids[k]``."""
        word = 0
        for d in members:
            word |= 1 << self.index[d]
        return word.to_bytes(self.size, "little")

    def members(self, bits: bytes) -> list[str]:
        """The drones whose bits are set, in roster order."""
        word = int.from_bytes(bits, "little")
        return [d for k, d in enumerate(self.ids) if word >> k & 1]

    def has(self, bits: bytes, drone: str) -> bool:
        k = self.index.get(drone)
        return k is not None and k // 8 < len(bits) and bool(bits[k // 8] >> k % 8 & 1)


Bits = Annotated[bytes, msgspec.Meta(max_length=MAX_DRONES // 8)]


class Message(msgspec.Struct, frozen=True, kw_only=True):
    v: int = SCHEMA_VERSION
    field: Name  # Field.fingerprint() of the sender's field
    t: float  # wall-clock time the message describes (s since the UNIX epoch)


class Envelope(msgspec.Struct, frozen=True):
    """Just the schema version: decoded first, so a future schema is refused as such."""

    v: int


# --- companion → all: drone/<id>/state


class Refusal(StrEnum):
    """Why a companion refuses its station's globals (``DroneState.refused``): the station is
    there, and the drone holds as with none. Words of the receiver's, never the sender's text."""

    CLOCK = "clock"  # stale or from the future for this drone's clock
    DRONES = "drones"  # the deployments list other drones (the roster)
    FIELD = "field"  # another field or tiling
    SEARCH = "search"  # other search parameters

    @property
    def why(self) -> str:
        """What it means, as the drone's reason, its log and the operator's page say it: in these
        words only, never a number or text of the sender's, which a forger could vary every message."""
        return _REFUSAL_WHY[self]


_REFUSAL_WHY = {
    Refusal.CLOCK: "the drone's clock is off the station's by more than a message may be (time sync)",
    Refusal.DRONES: "the two deployments list other drones",
    Refusal.FIELD: "the two deployments have another field or tiling",
    Refusal.SEARCH: "the two deployments have other search parameters",
}


class Fsm(StrEnum):
    """Algorithm 1's states of a drone; only ``AIRBORNE`` drones cover ground and count in n."""

    CHARGING = "charging"  # on its pad, E < E_max
    TAKING_OFF = "taking_off"
    AIRBORNE = "airborne"  # at mission altitude, searching or surveilling (Δ)
    RETURNING = "returning"  # E low or no ground station, flying to its pad; still covering
    HOLDING = "holding"  # no ground station: hovering, waiting for it before going home
    LANDING = "landing"
    OVERRIDDEN = "overridden"  # a pilot or the autopilot's failsafe flies it: not commanded
    LINK_LOST = "link_lost"  # no MAVLink telemetry (also while first connecting)
    IDLE = "idle"  # on the ground, not charging (stopped, fault, end of mission)

    @property
    def covers(self) -> bool:
        return self in (Fsm.AIRBORNE, Fsm.RETURNING, Fsm.HOLDING)


class Certificate(msgspec.Struct, frozen=True, kw_only=True):
    """Which constraint of eq. 17 held and by how much (docs/design.md §4); None where it does not apply."""

    h_J_share: float  # (∂J/∂p_i)ᵀu + ξ_i: this drone's share of ḣ_J + k h_J
    h_avd: float | None = None  # min over neighbours of ‖p_i − p_j‖² − d_avd²
    h_chg: float | None = None
    h_sur: float | None = None
    slack_lambda: float = 0.0
    slack_mu: float = 0.0
    slack_nu: float = 0.0
    solver: Name = "solved"  # the QP's status (gammawatch.controller.qp), "solved" when it succeeded
    solver_ok: bool = True


class SearchSpec(msgspec.Struct, frozen=True, kw_only=True):
    """The search parameters a process runs with; every process must run the same (but γ)."""

    R: float
    b: float
    gamma: float  # the level in force (an operator may change it): not compared
    k: float
    decay: float
    growth: float

    def differences(self, other: SearchSpec) -> list[str]:
        """``"R: 0.6 here, 0.5 there"`` for each parameter but γ that differs."""
        return [
            f"{name}: {getattr(self, name)!r} here, {getattr(other, name)!r} there"
            for name in ("R", "b", "k", "decay", "growth") if getattr(self, name) != getattr(other, name)
        ]


def search_spec(p: SearchParams, gamma: float | None = None) -> SearchSpec:
    """The wire form of ``p``, with ``gamma`` as the level in force if given."""
    return SearchSpec(
        R=p.R, b=p.b, gamma=p.gamma if gamma is None else gamma, k=p.k,
        decay=p.rates.decay, growth=p.rates.growth,
    )


class DroneState(Message, frozen=True, kw_only=True):
    id: Name
    seq: Count  # 1, 2, … from the companion's start: ordered by the receiver within a plausible step
    pos: tuple[float, float]
    alt: float
    vel: tuple[float, float]
    E: float  # battery energy, in the units of E_min / E_max
    fsm: Fsm
    delta: Annotated[int, msgspec.Meta(ge=0, le=1)]  # Δ_i: 0 searching, 1 surveilling; nothing else is one
    cert: Certificate
    loop_period: float  # measured period of the control loop (s)
    # this drone's terms of ḣ_J + k h_J, which the ground station sums over the airborne team
    # so that every drone can take its share of ξ (controller.team_share)
    xi: float = 0.0  # ξ_i as the paper splits it (1/n of the global terms)
    a2: float = 0.0  # ‖∂J/∂p_i‖²
    # (∂J/∂p_i)ᵀu_i of the velocity flown: a drone covering ground without searching moves J
    # by it, and the searching drones pay for it (controller.team_share)
    au: float = 0.0
    search: SearchSpec  # what this companion runs with (γ: the level it certifies)
    # s: the time constant of its vehicle's velocity response, as its companion identifies it;
    # the others avoid its stopping point pos + tau·vel (gammawatch.response)
    tau: float = 0.0
    # m/s: the velocity its companion commanded this tick, (0, 0) when it commanded none: where
    # its stopping point moves (gammawatch.response), which the others' avoidance counts
    cmd: tuple[float, float] = (0.0, 0.0)
    # messages this companion dropped since it started, per DropReason value
    drops: Annotated[dict[Name, Count], msgspec.Meta(max_length=MAX_DROP_KEYS)] = {}
    # why its companion refuses the station's globals, while it does: the station accepts the
    # states of a drone that refuses its globals, and only this tells its operator
    refused: Refusal | None = None


def searching(state: DroneState) -> bool:
    """A drone that searches: airborne and not surveilling (Δ_i = 0). Only these pay ξ."""
    return state.fsm is Fsm.AIRBORNE and state.delta == 0


# --- companion → ground: drone/<id>/detection; claims and hand-overs: object/<oid>/custody


class Detection(Message, frozen=True, kw_only=True):
    drone: Name
    object: Name
    pos: tuple[float, float]
    confidence: float


class CustodyAction(StrEnum):
    CLAIM = "claim"  # the first detecting drone takes the object
    HANDOVER = "handover"  # the holder must charge: ``holder`` is the new one
    RELEASE = "release"  # nobody holds it any more


class Custody(Message, frozen=True, kw_only=True):
    object: Name
    sender: Name  # the drone that published this
    holder: Name | None  # None after a release
    action: CustodyAction
    pos: tuple[float, float]  # last known position of the object
    # wall time of the claim this custody descends from: a holder's repeated claims and its
    # hand-overs keep it, so every drone ranks racing claims alike (earliest, then drone id)
    since: float | None = None  # None: the message's own t (senders of schema 1 before it)
    # a holder's claim only: the drone it has called to take the object over, which flies to
    # it now and is handed it once near (docs/design.md §8); None: nobody is called
    heir: Name | None = None


# --- dashboard → ground / companions: cmd/<verb>


class Verb(StrEnum):
    SET_GAMMA = "set_gamma"  # the ground station's
    PAUSE = "pause"  # every airborne drone hovers where it is (still avoiding, still going home)
    RESUME = "resume"
    LAND = "land"  # one drone (``drone``): home to its pad and land, then IDLE
    RETURN_ALL = "return_all"  # every drone: home and land, then IDLE
    TAKE_OFF = "take_off"  # one drone (``drone``) out of IDLE: back into Algorithm 1's cycle

    @property
    def one_drone(self) -> bool:
        return self in (Verb.LAND, Verb.TAKE_OFF)


class Command(Message, frozen=True, kw_only=True):
    verb: Verb
    operator: Name
    gamma: float | None = None  # SET_GAMMA
    force: bool = False  # SET_GAMMA above what the searching team can hold: set it all the same
    drone: Name | None = None  # LAND, TAKE_OFF


# --- companion → dashboard, ground: drone/<id>/ack


class Ack(Message, frozen=True, kw_only=True):
    """A companion's answer to a command it was sent: carried out (``ok``) or refused, and why."""

    drone: Name
    verb: Verb
    command_t: float  # the command's own t: which command this answers
    operator: Name
    ok: bool
    detail: Annotated[str, msgspec.Meta(max_length=200)] = ""


# --- ground → all: globals


class FieldSpec(msgspec.Struct, frozen=True, kw_only=True):
    x_min: float
    x_max: float
    y_min: float
    y_max: float
    res: float
    lat: float  # geodetic origin of the local frame
    lon: float
    alt: float
    hash: Name  # Field.fingerprint()


class Globals(Message, frozen=True, kw_only=True):
    epoch: Count  # bumped at every (re)start of the ground station
    n: Count  # airborne drones taking part in the partition
    roster: Name  # Roster.digest of the drones the bits below are of
    airborne: Bits  # the drones taking part in the partition, as bits over the roster
    phi_total: float  # ∫_Q φ
    area: float  # |Q|
    J: float
    gamma: float  # the level in force (an operator may have changed it)
    J_ub: float | None  # sweep bound for the searching team at u_max (None with nobody searching)
    field_spec: FieldSpec
    search: SearchSpec
    tile_cells: Index
    paused: bool
    drops: Annotated[dict[Name, Count], msgspec.Meta(max_length=MAX_DROP_KEYS)] = {}  # the station's, per reason
    record_errors: Count = 0  # record writes that failed since the station started (rows lost)
    # drones whose states the station refuses as stale or future: receipt − t (s), the offset
    # of their clock behind the station's (negative: ahead)
    skew: Annotated[dict[Name, float], msgspec.Meta(max_length=MAX_DRONES)] = {}
    # Σ ξ_j over the covering team plus Σ (∂J/∂p_j)ᵀu_j over those of it not searching, and
    # Σ ‖∂J/∂p_j‖² over the searching drones: what they share (controller.team_share)
    sum_xi: float | None = None
    sum_a2: float | None = None
    searching: Bits  # the drones that search, bits over the roster, a subset of ``airborne``
    # every searching drone's search row held without slack for the last second, from J ≥ γ on
    in_force: bool = False
    over_subscribed: bool = False  # γ above J_ub: more than the searching team can hold
    # drones whose latest state (heard within ground.drone_timeout) lies outside Q, and how far
    # (m): believed up to field.outside_slack, counted as breaches (ground_station.breaches)
    outside: Annotated[dict[Name, float], msgspec.Meta(max_length=MAX_DRONES)] = {}
    # drones last heard in the air and silent for ground.drone_timeout since: every companion asks
    # the station after each (companion.hearing), so that its way home stays an obstacle to all,
    # not only to those that heard it fall silent (docs/design.md §9)
    silent: Annotated[list[Name], msgspec.Meta(max_length=MAX_DRONES)] = []


class Rota(Message, frozen=True, kw_only=True):
    """The charging rota (ground_station.rota): who takes off now, who goes home early."""

    epoch: Count  # of the station that made it: believed only from the station a companion follows
    take_off: Annotated[list[Name], msgspec.Meta(max_length=MAX_DRONES)] = []
    go_home: Annotated[list[Name], msgspec.Meta(max_length=MAX_DRONES)] = []


# --- a ground-station shard → the elected one (shard 0): shard/<k>/partial


class Partial(Message, frozen=True, kw_only=True):
    """Shard ``shard`` of ``shards``'s part of the global terms: eq. 5's J and ∫φ over its band
    of Q (``ground_station.shard``), at ``t``. Shard 0 sums them into the globals."""

    epoch: Count  # the elected shard's, which this one follows (its tiles carry it too)
    shard: Index
    shards: Index
    J: float
    phi_total: float
    area: float  # |Q_k|, its band's
    # when this shard's φ started (wall time), and whether from its band's snapshot: a shard
    # that restarts without one starts its band at φ₀, and shard 0 says so in the mission record
    since: float = 0.0
    resumed: bool = False


# --- ground → companions: phi/tile/<tx>/<ty>; phi/snapshot (queryable)


class Quant(StrEnum):
    U8 = "u8"
    U16 = "u16"


class PhiBlock(Message, frozen=True, kw_only=True):
    """A rectangle of φ, cells ``[iy0, iy0 + ny) × [ix0, ix0 + nx)``, quantised and compressed."""

    epoch: Count
    ix0: Index
    iy0: Index
    nx: Index
    ny: Index
    quant: Quant
    data: bytes


class Tile(PhiBlock, frozen=True, kw_only=True):
    tx: Index
    ty: Index


class Snapshot(PhiBlock, frozen=True, kw_only=True):
    """The whole map, answering ``phi/snapshot`` for late joiners."""


_encoder = msgspec.msgpack.Encoder()


def encode(message: Message) -> bytes:
    return _encoder.encode(message)
