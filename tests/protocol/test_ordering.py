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
    s = StationFollow(switch_after=2.0)
    assert s.globals(7, recv=0.0) is None and s.epoch == 7
    for k in range(1, 40):
        forged = s.globals(10**12, recv=k * 0.05 + 0.01)
        assert forged is not None and forged.reason is DropReason.MISMATCH
        assert s.globals(7, recv=k * 0.05) is None
    assert s.follows(10**12, "tile") is not None and s.follows(7, "tile") is None


def test_a_restarted_station_is_followed_within_a_few_seconds() -> None:
    s = StationFollow(switch_after=2.0)
    assert s.globals(7, recv=0.0) is None
    assert s.globals(8, recv=1.0) is not None  # the old one may still be talking
    assert s.globals(8, recv=2.1) is None and s.epoch == 8
    assert s.globals(7, recv=2.2) is not None  # and now the old one is the stranger
