"""Receipt time orders, the sender does not (docs/design.md §10): ``SenderOrder`` and ``StationFollow``."""

from __future__ import annotations

from gammawatch.protocol import DropReason, SenderOrder, StationFollow


def order() -> SenderOrder:
    return SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0)


def test_a_stream_moving_on_by_one_is_believed() -> None:
    o = order()
    for k in range(1, 40):
        assert o.check("d2", k, 100.0 + k / 20, (0.01 * k, 0.0), recv=k / 20) is None


def test_a_huge_seq_on_a_drones_key_is_refused_and_the_real_stream_goes_on() -> None:
    o = order()
    assert o.check("d2", 1, 100.0, (1.0, 0.0), recv=0.0) is None
    forged = o.check("d2", 10**12, 100.45, (0.4, 0.0), recv=0.03)
    assert forged is not None and forged.reason is DropReason.ORDER
    assert o.check("d2", 2, 100.05, (1.0, 0.0), recv=0.05) is None  # the real d2 is not hidden


def test_a_replayed_or_reordered_state_is_refused() -> None:
    o = order()
    assert o.check("d2", 5, 100.0, (1.0, 0.0), recv=0.0) is None
    for seq in (5, 4):
        refused = o.check("d2", seq, 100.0, (1.0, 0.0), recv=0.05)
        assert refused is not None and refused.reason is DropReason.ORDER


def test_a_position_faster_than_any_vehicle_is_refused() -> None:
    o = order()
    assert o.check("d2", 1, 100.0, (1.0, 0.0), recv=0.0) is None
    # 1 m in 50 ms is 20 m/s, even with a sender's t claiming half a second passed
    leap = o.check("d2", 2, 100.5, (0.0, 0.0), recv=0.05)
    assert leap is not None and leap.reason is DropReason.IMPLAUSIBLE
    assert o.check("d2", 2, 100.05, (1.02, 0.0), recv=0.05) is None


def test_a_seq_jump_just_past_the_plausible_step_is_refused() -> None:
    """The bound itself, not only a jump of 10¹²: a forged seq the bound let pass would have the
    real drone's next states refused as out of order for restart_after (a test audit found the
    bound could be 10¹¹ and every test still pass)."""
    o = SenderOrder(rate=20.0, max_speed=5.0, restart_after=2.0)
    assert o.check("d2", 1, 100.0, (1.0, 0.0), recv=0.0) is None
    # 30 ms later at most 4 + ceil(2 · 20 · 0.03) = 6 messages may have passed
    forged = o.check("d2", 1 + 7, 100.03, (1.0, 0.0), recv=0.03)
    assert forged is not None and forged.reason is DropReason.ORDER
    assert o.check("d2", 1 + 6, 100.03, (1.0, 0.0), recv=0.03) is None


def test_a_restarted_sender_is_picked_up_after_its_old_stream_stopped() -> None:
    o = order()
    assert o.check("d2", 900, 100.0, (1.0, 0.0), recv=0.0) is None
    early = o.check("d2", 1, 101.0, (1.0, 0.0), recv=1.0)  # seq from 1 again, 1 s later
    assert early is not None and early.reason is DropReason.ORDER
    assert o.check("d2", 2, 102.5, (1.0, 0.0), recv=2.5) is None  # 2.5 s after the old stream


def test_senders_are_ordered_each_on_its_own() -> None:
    o = order()
    assert o.check("d2", 100, 100.0, (1.0, 0.0), recv=0.0) is None
    assert o.check("d3", 1, 100.0, (-1.0, 0.0), recv=0.01) is None


def test_globals_of_another_epoch_are_refused_while_the_station_is_heard() -> None:
    s = StationFollow(switch_after=2.0, rate=20.0)
    assert s.globals(7, recv=0.0) is None and s.epoch == 7
    for k in range(1, 40):
        forged = s.globals(10**12, recv=k * 0.05 + 0.01)
        assert forged is not None and forged.reason is DropReason.MISMATCH
        assert s.globals(7, recv=k * 0.05) is None
    assert s.follows(10**12, "tile") is not None and s.follows(7, "tile") is None


def test_a_restarted_station_is_followed_within_a_few_seconds() -> None:
    s = StationFollow(switch_after=2.0, rate=20.0)
    assert s.globals(7, recv=0.0) is None
    assert s.globals(8, recv=1.0) is not None  # the old one may still be talking
    assert s.globals(8, recv=2.1) is None and s.epoch == 8
    assert s.globals(7, recv=2.2) is not None  # and now the old one is the stranger


def test_the_station_heard_first_does_not_keep_a_companion_from_the_one_heard_most() -> None:
    """Globals forged with another epoch at 1 Hz, heard before the station's own (a companion
    starting, or its link back after restart_after): the first heard was followed for as long as
    it was heard, and the station's at 20 Hz refused for good (the red team's). Now the epoch
    heard more than twice as often over switch_after is followed, within about a second here."""
    s = StationFollow(switch_after=2.0, rate=20.0)
    assert s.globals(77, recv=0.0) is None and s.epoch == 77  # the forger's, heard first
    switched = None
    for k in range(1, 81):  # 4 s of the station at 20 Hz, the forger on at 1 Hz
        now = k * 0.05
        if k % 20 == 0:
            forged = s.globals(77, recv=now + 0.001)
            if switched is not None:
                assert forged is not None and forged.reason is DropReason.MISMATCH
        if s.globals(5, recv=now) is None and switched is None:
            switched = now
    assert s.epoch == 5 and switched is not None and switched <= 1.0, switched
    assert s.follows(5, "tile") is None and s.follows(77, "tile") is not None


def test_a_rival_heard_as_often_as_the_station_is_not_followed_and_a_flood_is_bounded() -> None:
    s = StationFollow(switch_after=2.0, rate=20.0)
    assert s.globals(7, recv=0.0) is None
    for k in range(1, 200):  # a rival at the station's own rate, interleaved: the station is kept
        assert s.globals(8, recv=k * 0.05 + 0.01) is not None
        assert s.globals(7, recv=k * 0.05) is None
    # a flood of ever new epochs: each heard once, none followed, and what is counted stays bounded
    for k in range(10_000):
        assert s.globals(1000 + k, recv=10.0 + k * 1e-4) is not None
        if k % 50 == 0:
            assert s.globals(7, recv=10.0 + k * 1e-4) is None
    assert s.epoch == 7 and len(s._receipts) <= StationFollow.MAX_RIVALS + 1


def test_a_station_heard_at_its_rate_is_not_taken_over_by_a_flood() -> None:
    """A forged epoch put at 45 Hz over the station's 20 Hz: more than twice as often, yet the
    station heard at half its rate or more keeps its companions (a review found the first rule
    switched to the flood in 1.8 s, and with it a shard's band of tiles and the dashboard)."""
    s = StationFollow(switch_after=2.0, rate=20.0)
    assert s.globals(5, recv=0.0) is None
    for k in range(1, 9 * 45):  # 9 s of the flood
        s.globals(99, recv=k / 45.0)
        if k % 2 == 0:  # the station every 44 ms or so
            assert s.globals(5, recv=k / 45.0 + 1e-3) is None
    assert s.epoch == 5
    # and a station all but gone (at a quarter of its rate) gives way to one heard steadily
    s = StationFollow(switch_after=2.0, rate=20.0)
    assert s.globals(5, recv=0.0) is None
    for k in range(1, 80):
        if k % 8 == 0:
            s.globals(5, recv=k * 0.05 + 1e-3)
        s.globals(6, recv=k * 0.05)
    assert s.epoch == 6
