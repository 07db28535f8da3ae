"""Order by the receiver: what a message's own counters may and may not make a receiver believe.

A sender chooses its ``seq``, ``epoch`` and ``t``; a receiver must not let them win over what it
has heard. So the order of messages is the receiver's:

* ``SenderOrder``: one stream per drone. A state is the next of its sender when its ``seq``
  moves forward by a plausible step (no more than the sender could have sent since the last
  one, by the receiver's clock) and its position by no more than the vehicle can fly in that
  time. A replay, a reordered message or a jump is refused as ``ORDER``, a leap in position as
  ``IMPLAUSIBLE``. A sender silent for ``restart_after`` starts afresh: a restarted
  companion (seq from 1 again) is picked up that long after its old stream stopped.
* ``StationFollow``: the ground station a companion follows. Globals and tiles of another epoch
  are refused as ``MISMATCH`` while the followed epoch is still heard; once it has been silent
  for ``switch_after``, the newest epoch heard is followed (a restarted station, picked up
  within a few seconds). Whoever is heard first does not keep it for good: while the followed
  epoch is heard at less than half the station's rate, an epoch heard more than twice as often
  over the last ``switch_after`` is followed instead, so that globals forged at 1 Hz and heard
  before the station's own (a companion starting, a link back) hold it for a second, where the
  station's own at 20 Hz had been refused for good; a station heard at half its rate or more is
  never taken over, whatever floods its key.

Every rule is on the receiver's monotonic clock; a rule that refuses says why in ``Dropped``.
Without authentication this raises the bar and no more: a sender that copies a listed drone's
next seq and a plausible position is believed (docs/design.md §10, "What holds without credentials").
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass

from .validation import Dropped, DropReason

_log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class _Heard:
    seq: int
    pos: tuple[float, float]
    t: float  # the sender's time of it (wall clock)
    recv: float  # the receiver's monotonic time of it


class SenderOrder:
    """Per-sender ``seq`` and position checks, safe to call from several callback threads."""

    def __init__(
        self, *, rate: float, max_speed: float, restart_after: float, position_slack: float = 0.25,
    ) -> None:
        """``rate``: the senders' publication rate (Hz), ``max_speed`` (m/s): the fastest vehicle."""
        self.rate, self.max_speed, self.restart_after = rate, max_speed, restart_after
        self.position_slack = position_slack  # m: GPS wander between two fixes
        self._lock = threading.Lock()
        self._last: dict[str, _Heard] = {}

    def check(self, sender: str, seq: int, t: float, pos: tuple[float, float], recv: float) -> Dropped | None:
        """None, and ``sender``'s stream moves on, if this is its plausible next message."""
        with self._lock:
            last = self._last.get(sender)
            if last is not None and recv - last.recv <= self.restart_after:
                elapsed = recv - last.recv
                # a few messages may pass in one callback burst; twice the rate covers jitter
                max_step = 4 + math.ceil(2.0 * self.rate * elapsed)
                if seq <= last.seq:
                    return Dropped(DropReason.ORDER, f"seq {seq} after {last.seq}", sender=sender)
                if seq - last.seq > max_step:
                    return Dropped(DropReason.ORDER, f"seq jumps by {seq - last.seq} in {elapsed:.3f} s", sender=sender)
                # the sender's own t may be up to the validator's skew and age apart from ours;
                # the least of the two spans is the one a forger cannot stretch
                span = max(0.0, min(t - last.t, elapsed)) + 1.0 / self.rate
                moved = math.hypot(pos[0] - last.pos[0], pos[1] - last.pos[1])
                if moved > self.max_speed * span + self.position_slack:
                    return Dropped(
                        DropReason.IMPLAUSIBLE, f"moved {moved:.2f} m in {span:.3f} s (> {self.max_speed:g} m/s)",
                        sender=sender,
                    )
            self._last[sender] = _Heard(seq, (float(pos[0]), float(pos[1])), t, recv)
            return None


class StationFollow:
    """The epoch of the ground station a companion follows, and when it was last heard."""

    MAX_RIVALS = 16  # epochs besides the followed one counted at once: the least recently heard goes first

    def __init__(self, switch_after: float, rate: float) -> None:
        """``rate`` (Hz): how often the station puts its globals (``ground.integration_rate``)."""
        self.switch_after, self.rate = switch_after, rate
        self._lock = threading.Lock()
        self.epoch: int | None = None
        # per epoch heard (the followed one and at most MAX_RIVALS others): its receipts of the
        # last switch_after, at most four times what the station puts in that time; the followed
        # one with none is silent, and the next epoch heard is followed
        self._receipts: dict[int, deque[float]] = {}
        self._kept = math.ceil(4.0 * rate * switch_after) + 4

    def globals(self, epoch: int, recv: float) -> Dropped | None:
        """None if these globals are the followed station's (or of a station to follow now).

        Within an epoch the latest received wins: the validator's age limit already refuses
        replays, and a sender's ``t`` must not hold back the station's next globals. Another
        epoch is followed once the followed one has been silent for ``switch_after``; or while
        the followed one is heard at less than half the station's rate (its globals forged, or
        a station all but gone) and this one more than twice as often: a forger heard first at
        1 Hz (a companion starting, a link back) kept a companion for good. A station heard at
        half its rate or more is never taken over, whatever else is put.
        """
        with self._lock:
            count = self._count(epoch, recv, add=True)
            followed = 0 if self.epoch is None or epoch == self.epoch else self._count(self.epoch, recv)
            if followed:  # another epoch, while the followed one is heard
                if followed >= 0.5 * self.rate * self.switch_after or count <= 2 * followed:
                    return Dropped(DropReason.MISMATCH, f"epoch {epoch} while epoch {self.epoch} is heard")
                _log.warning(
                    "epoch %d heard %d times in %g s, epoch %s followed until now %d times: following %d",
                    epoch, count, self.switch_after, self.epoch, followed, epoch,
                )
            self.epoch = epoch  # the same station, or the followed one is gone or forged
            return None

    def _count(self, epoch: int, recv: float, add: bool = False) -> int:
        """``epoch``'s receipts less than ``switch_after`` old, this one (``add``) included."""
        receipts = self._receipts.get(epoch)
        if receipts is None:
            if not add:
                return 0
            rivals = [e for e in self._receipts if e != self.epoch]
            if len(rivals) >= self.MAX_RIVALS:  # a flood of ever new epochs: the stalest rival goes
                del self._receipts[min(rivals, key=lambda e: self._receipts[e][-1] if self._receipts[e] else -math.inf)]
            receipts = self._receipts[epoch] = deque(maxlen=self._kept)
        if add:
            receipts.append(recv)
        while receipts and recv - receipts[0] >= self.switch_after:
            receipts.popleft()
        return len(receipts)

    def follows(self, epoch: int, what: str) -> Dropped | None:
        """None if ``what`` (a tile, the rota) is of the followed station's epoch."""
        if epoch != self.epoch:
            return Dropped(DropReason.MISMATCH, f"{what} of epoch {epoch}, following {self.epoch}")
        return None
