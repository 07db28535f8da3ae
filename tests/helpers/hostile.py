"""Drone states for the tests, and a batch of bad messages with the drop reason each must get.

Each would move φ if it were accepted: the states put an airborne drone inside Q.
"""

from __future__ import annotations

import time

import msgspec

from gammawatch.protocol import (
    SCHEMA_VERSION,
    Certificate,
    Command,
    Detection,
    DroneState,
    DropReason,
    Fsm,
    Keys,
    Verb,
    encode,
    search_spec,
)

from .states import state_key


def drone_state(cfg, **change) -> DroneState:
    """A good state of an airborne d1 at the origin, now, with ``change`` applied."""
    fields = dict(
        field=cfg.field.grid().fingerprint(), t=time.time(), id="d1", seq=1, pos=(0.0, 0.0),
        alt=1.2, vel=(0.0, 0.0), E=3000.0, fsm=Fsm.AIRBORNE, delta=0,
        cert=Certificate(h_J_share=0.0), loop_period=0.05, search=search_spec(cfg.search.params()),
    )
    return DroneState(**(fields | change))


def batch(cfg) -> list[tuple[str, bytes, DropReason]]:
    keys, now = Keys(cfg.mission), time.time()
    d1 = state_key(cfg, "d1")  # at the origin, where drone_state puts it
    huge = msgspec.msgpack.encode({"v": 1, "pos": [0.5] * 100_000})
    other_R = search_spec(cfg.search.params())
    other_R = msgspec.structs.replace(other_R, R=other_R.R + 0.1)
    return [
        (d1, encode(drone_state(cfg, v=1)), DropReason.SCHEMA),
        # integers beyond int63 (SQLite's INTEGER): refused before any code sees them
        (d1, encode(drone_state(cfg, seq=2**64 - 1)), DropReason.MALFORMED),
        (d1, encode(drone_state(cfg, seq=-1)), DropReason.MALFORMED),
        (d1, encode(drone_state(cfg, delta=2)), DropReason.MALFORMED),  # Δ_i is 0 (searching) or 1 (surveilling)
        # values no vehicle or field produces
        (d1, encode(drone_state(cfg, vel=(40.0, 0.0))), DropReason.IMPLAUSIBLE),
        (d1, encode(drone_state(cfg, xi=1e300)), DropReason.IMPLAUSIBLE),
        (d1, encode(drone_state(cfg, a2=-1.0)), DropReason.IMPLAUSIBLE),
        (d1, encode(drone_state(cfg, E=1e9)), DropReason.IMPLAUSIBLE),
        (d1, encode(drone_state(cfg, tau=1e3)), DropReason.IMPLAUSIBLE),  # its stopping point would be a km off
        (d1, encode(drone_state(cfg, cmd=(40.0, 0.0))), DropReason.IMPLAUSIBLE),  # others' avoidance counts it
        (d1, encode(drone_state(cfg, cert=Certificate(h_J_share=0.0, h_chg=1e300))), DropReason.IMPLAUSIBLE),  # ranks heirs
        (d1, encode(drone_state(cfg, search=other_R)), DropReason.MISMATCH),
        (d1, encode(drone_state(cfg, pos=(float("nan"), 0.0))), DropReason.NON_FINITE),
        (d1, encode(drone_state(cfg, cert=Certificate(h_J_share=float("inf")))), DropReason.NON_FINITE),
        (d1, huge, DropReason.SIZE),
        (d1, encode(drone_state(cfg, field="0123456789abcdef")), DropReason.FIELD),
        (d1, encode(drone_state(cfg, t=now - 30.0)), DropReason.STALE),
        (d1, encode(drone_state(cfg, t=now + 30.0)), DropReason.FUTURE),
        (d1, encode(drone_state(cfg, id="d2")), DropReason.SENDER),
        (d1, encode(drone_state(cfg, pos=(1.5, 1.2))), DropReason.SENDER),  # put in a region it is not in
        (d1, encode(drone_state(cfg, pos=(50.0, 0.0))), DropReason.OUTSIDE),
        (state_key(cfg, "d99"), encode(drone_state(cfg, id="d99")), DropReason.UNKNOWN),
        (d1, b"\xc1 not msgpack", DropReason.MALFORMED),
        (d1, msgspec.msgpack.encode({"v": SCHEMA_VERSION, "field": "x", "t": now}), DropReason.MALFORMED),
        (d1, msgspec.msgpack.encode([1, 2, 3]), DropReason.MALFORMED),
        (
            keys.detection("d1"),
            encode(Detection(field=cfg.field.grid().fingerprint(), t=now, drone="d1", object="car",
                             pos=(0.0, 0.0), confidence=float("nan"))),
            DropReason.NON_FINITE,
        ),
        (
            keys.command("pause"),
            encode(Command(field=cfg.field.grid().fingerprint(), t=now, verb=Verb.SET_GAMMA,
                           operator="mallory", gamma=-0.001)),
            DropReason.SENDER,
        ),
    ]
