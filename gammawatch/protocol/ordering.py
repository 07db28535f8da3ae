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
  within a few seconds). Whoever is heard first does not keep it: an epoch heard more than
  twice as often as the followed one over the last ``switch_after`` is followed instead, so
  that globals forged at 1 Hz and heard before the station's own (a companion starting, a link
  back) hold it no longer than that, where the station's own at 20 Hz had been refused for good.

Every rule is on the receiver's monotonic clock; a rule that refuses says why in ``Dropped``.
Without authentication this raises the bar and no more: a sender that copies a listed drone's
next seq and a plausible position is believed (docs/design.md §10, "What holds without credentials").
"""

from __future__ import annotations

import logging
import math
import threading
from collections import Counter, deque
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

    # globals received in the last switch_after that are counted; beyond, the oldest go first (a
    # flood's, at 20 Hz the station's own are 40 of them)
    MAX_COUNTED = 4096

    def __init__(self, switch_after: float) -> None:
        self.switch_after = switch_after
        self._lock = threading.Lock()
        self.epoch: int | None = None
        self.heard = -math.inf  # monotonic time of the followed epoch's latest globals
        self._recent: deque[tuple[float, int]] = deque()  # (recv, epoch) of the last switch_after
        self._count: Counter[int] = Counter()  # of _recent, per epoch

    def globals(self, epoch: int, recv: float) -> Dropped | None:
        """None if these globals are the followed station's (or of a station to follow now).

        Within an epoch the latest received wins: the validator's age limit already refuses
        replays, and a sender's ``t`` must not hold back the station's next globals. Another
        epoch is followed once the followed one has been silent for ``switch_after``, or when it
        was heard more than twice as often as the followed one over that time: a station and a
        rival heard alike keep the one followed, with no flapping between the two.
        """
        with self._lock:
            self._counted(epoch, recv)
            if epoch != self.epoch and recv - self.heard < self.switch_after:
                followed = 0 if self.epoch is None else self._count[self.epoch]
                if self._count[epoch] <= 2 * followed:
                    return Dropped(DropReason.MISMATCH, f"epoch {epoch} while epoch {self.epoch} is heard")
                _log.warning(
                    "epoch %d heard %d times in %g s, epoch %s followed until now %d times: following %d",
                    epoch, self._count[epoch], self.switch_after, self.epoch, followed, epoch,
                )
            self.epoch, self.heard = epoch, recv  # the same station, or the followed one is gone or drowned
            return None

    def _counted(self, epoch: int, recv: float) -> None:
        self._recent.append((recv, epoch))
        self._count[epoch] += 1
        while self._recent and (recv - self._recent[0][0] > self.switch_after or len(self._recent) > self.MAX_COUNTED):
            _, old = self._recent.popleft()
            self._count[old] -= 1
            if not self._count[old]:
                del self._count[old]

    def follows(self, epoch: int, what: str) -> Dropped | None:
        """None if ``what`` (a tile, the rota) is of the followed station's epoch."""
        if epoch != self.epoch:
            return Dropped(DropReason.MISMATCH, f"{what} of epoch {epoch}, following {self.epoch}")
        return None
