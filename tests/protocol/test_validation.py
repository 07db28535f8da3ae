import math
import time

import msgspec
import numpy as np
import pytest

from gammawatch.config import Deployment
from gammawatch.protocol import (
    Certificate,
    DroneState,
    Dropped,
    DropReason,
    Inbox,
    Keys,
    Kind,
    PhiPatch,
    Quant,
    Roster,
    Tile,
    Tiling,
    Validator,
    encode,
    encode_phi,
)
from gammawatch.protocol.tiling import CROSSING_M
from helpers.hostile import batch, drone_state

CFG = Deployment()
FIELD = CFG.field.grid()
KEYS = Keys(CFG.mission)
TILING = Tiling(FIELD, CFG.ground.tile_cells)
ORIGIN_D1 = TILING.state_key(KEYS, "d1", (0.0, 0.0))  # where drone_state puts d1
ROSTER = CFG.limits().roster  # d1, d2, d3


def validator() -> Validator:
    return Validator(KEYS, TILING, CFG.limits(), max_age=1.0)


def _tile(**change) -> Tile:
    """Tile (1, 2) of a uniform φ = 0.25, with ``change`` applied."""
    w = TILING.window(1, 2)
    fields = dict(
        field=FIELD.fingerprint(), t=time.time(), epoch=1, tx=1, ty=2, ix0=w.ix0, iy0=w.iy0,
        nx=w.shape[1], ny=w.shape[0], quant=Quant.U16, data=encode_phi(np.full(w.shape, 0.25), Quant.U16),
    )
    return Tile(**(fields | change))


def test_a_good_state_passes():
    m = validator().check(Kind.STATE, ORIGIN_D1, encode(drone_state(CFG)))
    assert isinstance(m, DroneState) and m.pos == (0.0, 0.0)


def test_a_state_is_believed_only_in_the_region_it_lies_in_and_an_old_one_only_as_the_stations_history():
    state = drone_state(CFG, pos=(1.2, 0.9))
    elsewhere = validator().check(Kind.STATE, ORIGIN_D1, encode(state))
    assert isinstance(elsewhere, Dropped) and elsewhere.reason is DropReason.SENDER
    assert isinstance(validator().check(Kind.STATE, TILING.state_key(KEYS, "d1", state.pos), encode(state)), DroneState)
    old = drone_state(CFG, t=time.time() - 120.0)  # a drone silent for two minutes
    assert validator().check(Kind.STATE, ORIGIN_D1, encode(old)).reason is DropReason.STALE
    assert isinstance(validator().check(Kind.STATE, ORIGIN_D1, encode(old), history=True), DroneState)
    ahead = drone_state(CFG, t=time.time() + 30.0)  # the station's reply is no way round the clock
    assert validator().check(Kind.STATE, ORIGIN_D1, encode(ahead), history=True).reason is DropReason.FUTURE


def test_a_state_just_past_its_keys_region_is_the_crossing_one_and_no_farther():
    """A drone's first state past a region's edge goes under the region it left (companion.hearing):
    believed within CROSSING_M of that region, never farther, nor in a region not beside it."""
    side = CFG.ground.tile_cells * FIELD.res
    edge = FIELD.x_min + 2 * side  # between regions (1, y) and (2, y)
    inside = (edge - 0.01, 0.0)
    left = TILING.state_key(KEYS, "d1", inside)
    for dx, believed in ((0.01, True), (CROSSING_M - 0.001, True), (CROSSING_M + 0.001, False), (0.5, False)):
        crossing = drone_state(CFG, pos=(edge + dx, 0.0))
        assert TILING.region_of(crossing.pos) != TILING.region_of(inside)
        m = validator().check(Kind.STATE, left, encode(crossing))
        assert isinstance(m, DroneState) is believed, (dx, m)
        if not believed:
            assert m.reason is DropReason.SENDER
    # Q's own edge: the edge tiles reach beyond Q as region_of's clamp does, whatever the distance
    outside = drone_state(CFG, pos=(FIELD.x_max + 0.2, 0.0))
    assert isinstance(validator().check(Kind.STATE, TILING.state_key(KEYS, "d1", outside.pos), encode(outside)), DroneState)


@pytest.mark.parametrize("case", range(len(batch(CFG))))
def test_each_hostile_message_is_dropped_for_its_reason(case):
    key, payload, reason = batch(CFG)[case]
    kind = KEYS.parse(key)[0]
    result = validator().check(kind, key, payload)
    assert isinstance(result, Dropped) and result.reason is reason, result


def _float_paths(value, path=()):
    """The path to every float in a message: struct fields, then tuple items."""
    if isinstance(value, float):
        yield path
    elif isinstance(value, msgspec.Struct):
        for name in value.__struct_fields__:
            yield from _float_paths(getattr(value, name), (*path, name))
    elif isinstance(value, tuple):
        for i, item in enumerate(value):
            yield from _float_paths(item, (*path, i))


def _with(value, path, new):
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(value, tuple):
        return (*value[:head], _with(value[head], rest, new), *value[head + 1 :])
    return msgspec.structs.replace(value, **{head: _with(getattr(value, head), rest, new)})


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_state_with_any_float_not_finite_is_dropped_as_such(bad):
    # every float, nested in the certificate, the search parameters and the tuples too
    good = drone_state(CFG, xi=1.0, a2=2.0, tau=0.3, cmd=(0.1, 0.0), cert=Certificate(h_J_share=0.5, h_avd=0.2, h_chg=10.0))
    paths = list(_float_paths(good))
    assert len(paths) > 20 and ("cert", "h_avd") in paths and ("vel", 1) in paths
    for path in paths:
        dropped = validator().check(Kind.STATE, ORIGIN_D1, encode(_with(good, path, bad)))
        assert isinstance(dropped, Dropped) and dropped.reason is DropReason.NON_FINITE, path


def test_a_state_whose_solver_status_is_longer_than_a_name_is_dropped_as_malformed():
    # the status reaches the page's drone row: a sender cannot put a page of text there
    for solver, dropped in (("solved_unequilibrated", False), ("x" * 64, False), ("x" * 65, True)):
        state = drone_state(CFG, cert=Certificate(h_J_share=0.5, solver=solver, solver_ok=False))
        result = validator().check(Kind.STATE, ORIGIN_D1, encode(state))
        assert isinstance(result, Dropped) == dropped, (solver, result)
        assert not dropped or result.reason is DropReason.MALFORMED


def test_a_key_of_another_kind_or_mission_is_dropped():
    payload = encode(drone_state(CFG))
    assert validator().check(Kind.STATE, "pss/other/drone/d1/state", payload).reason is DropReason.KEY
    assert validator().check(Kind.STATE, KEYS.detection("d1"), payload).reason is DropReason.KEY


def test_a_good_tile_decodes_to_its_window():
    patch = validator().check(Kind.TILE, KEYS.tile(1, 2), encode(_tile()))
    assert isinstance(patch, PhiPatch)
    assert patch.window == TILING.window(1, 2)
    assert np.allclose(patch.phi, 0.25, atol=1e-5)


@pytest.mark.parametrize(
    "key, change, reason",
    [
        (KEYS.tile(1, 3), {}, DropReason.SENDER),
        (KEYS.tile(1, 2), {"nx": 64}, DropReason.SIZE),
        (KEYS.tile(99, 2), {"tx": 99}, DropReason.SIZE),
        (KEYS.tile(1, 2), {"data": b"\0" * 100}, DropReason.CODEC),
        (KEYS.tile(1, 2), {"data": encode_phi(np.zeros((8, 8)), Quant.U16)}, DropReason.CODEC),
        (KEYS.tile(1, 2), {"data": b"\0" * 1_000_000}, DropReason.SIZE),
        (KEYS.tile(1, 2), {"t": math.nan}, DropReason.NON_FINITE),
    ],
    ids=["moved", "shape", "outside", "garbage", "short", "huge", "nan"],
)
def test_bad_tiles_are_dropped(key, change, reason):
    result = validator().check(Kind.TILE, key, encode(_tile(**change)))
    assert isinstance(result, Dropped) and result.reason is reason, result


class _Sample:
    """What the callback reads of a zenoh.Sample: ``key_expr`` and ``payload.to_bytes()``."""

    def __init__(self, key, payload):
        self.key_expr = key
        self.payload = type("ZBytes", (), {"to_bytes": lambda _: payload})()


_sample = _Sample


def test_the_inbox_counts_per_reason_and_never_raises():
    inbox, handled = Inbox(validator()), []
    on_state = inbox.callback(Kind.STATE, handled.append)
    for key, payload, _ in batch(CFG):
        on_state(_sample(key, payload))
    on_state(_sample(ORIGIN_D1, encode(drone_state(CFG))))
    expected = {}
    for key, _, reason in batch(CFG):
        r = reason if KEYS.parse(key)[0] is Kind.STATE else DropReason.KEY
        expected[r.value] = expected.get(r.value, 0) + 1
    assert inbox.counter.as_dict() == {"accepted": 1} | expected
    assert len(handled) == 1

    def broken(_):
        raise RuntimeError("bug in the handler")

    inbox.callback(Kind.STATE, broken)(_sample(ORIGIN_D1, encode(drone_state(CFG))))
    assert inbox.counter[DropReason.HANDLER] == 1


def _globals(**change):
    from gammawatch.ground_station.publisher import field_spec
    from gammawatch.protocol import Globals, search_spec

    fields = dict(
        field=FIELD.fingerprint(), t=time.time(), epoch=3, n=1, roster=ROSTER.digest, airborne=ROSTER.bits(["d1"]),
        searching=ROSTER.bits(["d1"]), phi_total=1.0,
        area=FIELD.area, J=-1.0, gamma=-2.0, J_ub=None, field_spec=field_spec(CFG),
        search=search_spec(CFG.search.params()), tile_cells=TILING.cells, paused=False,
        sum_xi=0.1, sum_a2=0.2,
    )
    return Globals(**(fields | change))


def test_globals_and_a_rota_naming_every_drone_of_the_largest_deployment_pass():
    """Every drone of a deployment may be silent, skewed and outside at once (a site's access
    point down, its time server down): the station's globals then name each, and every receiver
    must still take them. The lists were bounded at 1024 names, so 1025 silent drones made the
    station's own globals malformed everywhere, and every companion held, then went home, for
    want of a station. The bytes allowed grow with the deployment's names, and bound them still."""
    from gammawatch.protocol import Globals
    from gammawatch.protocol.messages import MAX_DRONES, Rota
    from gammawatch.protocol.validation import Limits, _named_bytes

    ids = [f"drone-{k:058d}" for k in range(MAX_DRONES)]  # the longest names a deployment may give
    lim = Limits.of(
        CFG.search.params(), FIELD.area, drones=ids, max_speed=CFG.ground.max_speed, E_max=CFG.limits().E_max,
        outside_slack=CFG.field.outside_slack,
    )
    big = Validator(KEYS, TILING, lim, max_age=1.0)
    g = _globals(
        roster=lim.roster.digest, airborne=lim.roster.bits(ids[:1]), searching=lim.roster.bits(ids[:1]),
        silent=ids[1:], skew=dict.fromkeys(ids, -0.7), outside=dict.fromkeys(ids, CFG.field.outside_slack),
    )
    assert isinstance(big.check(Kind.GLOBALS, KEYS.globals, encode(g)), Globals)
    rota = Rota(field=FIELD.fingerprint(), t=time.time(), epoch=3, take_off=ids[: MAX_DRONES // 2], go_home=ids[MAX_DRONES // 2 :])
    assert isinstance(big.check(Kind.ROTA, KEYS.rota, encode(rota)), Rota)
    # a bound still: the same bytes are too many for the three drones of the defaults
    refused = validator().check(Kind.GLOBALS, KEYS.globals, encode(g))
    assert isinstance(refused, Dropped) and refused.reason is DropReason.SIZE
    assert len(encode(g)) <= _named_bytes(ids)
    too_many = big.check(Kind.GLOBALS, KEYS.globals, b"\x00" * (_named_bytes(ids) + 1))
    assert isinstance(too_many, Dropped) and too_many.reason is DropReason.SIZE


def test_good_globals_pass():
    from gammawatch.protocol import Globals

    assert isinstance(validator().check(Kind.GLOBALS, KEYS.globals, encode(_globals())), Globals)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (dict(epoch=2**64 - 1), DropReason.MALFORMED),
        (dict(gamma=-1e9), DropReason.IMPLAUSIBLE),  # a level no J on this field reaches
        (dict(sum_xi=1e300), DropReason.IMPLAUSIBLE),
        (dict(sum_a2=-1.0), DropReason.IMPLAUSIBLE),
        (dict(J=0.5), DropReason.IMPLAUSIBLE),
        (dict(phi_total=1e6), DropReason.IMPLAUSIBLE),
        (dict(airborne=bytes([0b1001]), n=2), DropReason.IMPLAUSIBLE),  # a fourth drone: three are listed
        (dict(airborne=ROSTER.bits(["d1"]) + b"\0"), DropReason.IMPLAUSIBLE),  # bits for more drones than listed
        (dict(roster=Roster(["d1", "d2", "d9"]).digest), DropReason.MISMATCH),  # a deployment of other drones
        (dict(outside={"d9": 0.1}), DropReason.IMPLAUSIBLE),  # nor here
        (dict(outside={"d1": 7.0}), DropReason.IMPLAUSIBLE),  # beyond the outside slack: it would have been refused
        (dict(outside={"d1": float("nan")}), DropReason.NON_FINITE),
        (dict(silent=["d9"]), DropReason.IMPLAUSIBLE),  # the silent a companion asks after are listed drones
        (dict(silent=["d2", "d2"]), DropReason.IMPLAUSIBLE),
        (dict(searching=ROSTER.bits(["d2"])), DropReason.IMPLAUSIBLE),  # d2 searches without covering
        (dict(searching=ROSTER.bits(["d1"]) + b"\0"), DropReason.IMPLAUSIBLE),  # bits for more drones than listed
        (dict(searching=b""), DropReason.IMPLAUSIBLE),  # nor fewer
        (dict(n=3), DropReason.IMPLAUSIBLE),
        (dict(tile_cells=TILING.cells + 1), DropReason.MISMATCH),
    ],
)
def test_implausible_globals_are_dropped(change, reason):
    result = validator().check(Kind.GLOBALS, KEYS.globals, encode(_globals(**change)))
    assert isinstance(result, Dropped) and result.reason is reason, result


def test_a_refusal_for_another_deployment_is_named_in_the_receivers_words() -> None:
    # the detail may quote the sender: a forger could vary it every message, or make it 64 kB
    from gammawatch.ground_station.publisher import field_spec
    from gammawatch.protocol import Refusal, search_spec

    v = validator()
    cases = [
        (dict(roster=Roster(["d1", "d2", "d9"]).digest), DropReason.MISMATCH, Refusal.DRONES),
        (dict(tile_cells=TILING.cells + 1), DropReason.MISMATCH, Refusal.FIELD),
        (dict(field="0" * 16), DropReason.FIELD, Refusal.FIELD),
        (dict(search=msgspec.structs.replace(search_spec(CFG.search.params()), b=-3.0)), DropReason.MISMATCH, Refusal.SEARCH),
        (dict(epoch=4), None, None),  # another station's epoch is for the station's follower to judge: not a refusal here
    ]
    for change, reason, refusal in cases:
        result = v.check(Kind.GLOBALS, KEYS.globals, encode(_globals(**change)))
        if reason is None:
            assert not isinstance(result, Dropped), result
        else:
            assert isinstance(result, Dropped) and (result.reason, result.refusal) == (reason, refusal), result
    # and the field's hash is a name: no room for a long text
    long = msgspec.structs.replace(field_spec(CFG), hash="0" * 65)
    result = v.check(Kind.GLOBALS, KEYS.globals, encode(_globals(field_spec=long)))
    assert isinstance(result, Dropped) and result.reason is DropReason.MALFORMED


def test_globals_with_other_search_parameters_name_the_parameter_and_both_values():
    import msgspec

    from gammawatch.protocol import search_spec

    other = msgspec.structs.replace(search_spec(CFG.search.params()), k=0.5, decay=2.0)
    result = validator().check(Kind.GLOBALS, KEYS.globals, encode(_globals(search=other)))
    assert isinstance(result, Dropped) and result.reason is DropReason.MISMATCH
    assert "k: 0.3 here, 0.5 there" in result.detail and "decay: 1.0 here, 2.0 there" in result.detail


def test_a_stale_or_future_state_reports_its_sender_and_the_offset():
    for shift in (-3.0, 3.0):
        state = drone_state(CFG, id="d2", t=time.time() + shift)
        result = validator().check(Kind.STATE, TILING.state_key(KEYS, "d2", state.pos), encode(state))
        assert isinstance(result, Dropped) and result.sender == "d2"
        assert result.age is not None and abs(result.age + shift) < 0.5
    # a forged t far off is reported as 10⁴ s: it would write 300 digits into every log line,
    # reason and the globals' skew that says the offset
    for t, reason in ((-1e308, DropReason.STALE), (1e308, DropReason.FUTURE)):
        state = drone_state(CFG, id="d2", t=t)
        result = validator().check(Kind.STATE, TILING.state_key(KEYS, "d2", state.pos), encode(state))
        assert isinstance(result, Dropped) and result.reason is reason and result.age == math.copysign(1e4, -t)
        assert len(result.detail) < 20, result.detail


def test_a_handler_refusal_is_counted_and_handed_to_on_drop():
    seen = []
    inbox = Inbox(validator(), on_drop=lambda kind, d: seen.append((kind, d.reason)))

    class Sample:
        key_expr = ORIGIN_D1

        class payload:  # the shape of zenoh's ZBytes
            @staticmethod
            def to_bytes() -> bytes:
                return encode(drone_state(CFG))

    inbox.callback(Kind.STATE, lambda m: Dropped(DropReason.ORDER, "test"))(Sample())
    inbox.callback(Kind.STATE, lambda m: None)(Sample())
    assert inbox.counter[DropReason.ORDER] == 1 and inbox.counter.accepted == 1
    assert seen == [(Kind.STATE, DropReason.ORDER)]


def test_a_roster_gives_each_listed_drone_one_bit_whatever_order_it_is_listed_in():
    roster = Roster(["d3", "d10", "d1", "d2", "d1"])
    assert roster.ids == ("d1", "d10", "d2", "d3") and roster.size == 1
    assert roster.digest == Roster(["d1", "d2", "d3", "d10"]).digest != Roster(["d1", "d2", "d3"]).digest
    bits = roster.bits(["d2", "d10"])
    assert bits == bytes([0b0110]) and roster.members(bits) == ["d10", "d2"]
    assert roster.has(bits, "d2") and not roster.has(bits, "d3") and not roster.has(bits, "d9") and not roster.has(b"", "d2")
    big = Roster(f"d{k}" for k in range(1000))
    every = big.bits(big.ids)
    assert len(every) == 125 and big.members(every) == list(big.ids) and big.members(big.bits(["d999"])) == ["d999"]
    with pytest.raises(KeyError):
        roster.bits(["d9"])  # the station sets bits of states it believed, of listed drones only


def test_globals_of_1000_drones_weigh_what_their_numbers_do_not_their_names():
    # as names, the airborne and searching lists of 1000 drones made the globals 8.3 kB (bench scale)
    from gammawatch.protocol import Globals

    big = Roster(f"d{k}" for k in range(1000))
    g = _globals(roster=big.digest, n=1000, airborne=big.bits(big.ids), searching=big.bits(big.ids))
    assert isinstance(g, Globals) and len(encode(g)) < len(encode(_globals())) + 2 * 125 + 16
