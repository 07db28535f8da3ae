"""The charging rota: who may take off now, and who goes home early, so that charging spreads out.

Algorithm 1 alone takes off at E_max, and a team that starts charged lands, charges and takes
off again nearly together (the demo: nobody airborne for 20 s, J down to −7.5). The duty cycle
of one drone is ``t_flight / (t_flight + t_charge + t_turnaround)``; ``N`` drones can keep about
``m = N · duty`` airborne on average (docs/design.md §7). The rule, each tick:

* **Early take-offs fill gaps.** Algorithm 1's take-off at E_max is kept: no charged drone is
  ever held on its pad. While fewer than ``max(1, ⌊m⌋)`` drones search or climb (the team is
  below what it always sustains), the rota calls up the most charged drone on a pad from
  ``E_go`` < E_max: a shorter flight now instead of a gap, which also puts that drone's cycle
  out of step with the others'. A surveilling or returning drone does not count: it has left
  the search to the others.
* **Early returns.** Two searching drones whose batteries would reach E_min within ``min_gap`` (the
  cycle over N) of each other would charge together. When the first of them is a quarter of a
  flight from E_min, it is sent home: the landings come apart at the cost of at most a quarter
  of one flight. A drone is only ever sent home early, never kept out late: the energy row and
  the E_min rule of Algorithm 1 stay the higher priority.

A companion that hears no rota (no station, or a station without one) falls back to Algorithm 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise

from gammawatch.config import Deployment
from gammawatch.protocol import DroneState, Fsm
from gammawatch.protocol.messages import searching


@dataclass(frozen=True, slots=True)
class Duty:
    """The fleet's cycle: how long a flight, a charge and a turnaround take."""

    drones: int
    t_flight: float  # s from E_max to E_min at K_chg
    t_charge: float  # s from E_min to E_max on a pad
    t_turnaround: float  # s of landing and taking off

    @classmethod
    def of(cls, cfg: Deployment) -> Duty:
        """The deployment's cycle: flight from E_max to E_min at K_chg, charge back at the pads' rate."""
        q, r = cfg.controller, cfg.rota
        return cls(
            drones=len(cfg.drones), t_flight=(q.E_max - q.E_min) / q.K_chg,
            t_charge=(q.E_max - q.E_min) / r.charge_rate, t_turnaround=r.turnaround_s,
        )

    @property
    def duty(self) -> float:
        """One drone's share of time in flight."""
        return self.t_flight / self.cycle

    @property
    def cycle(self) -> float:
        return self.t_flight + self.t_charge + self.t_turnaround

    @property
    def airborne(self) -> float:
        """``N · t_flight / (t_flight + t_charge + t_turnaround)``: the number up, on average."""
        return self.drones * self.t_flight / self.cycle

    @property
    def min_gap(self) -> float:
        """s between two take-offs (or two landings) of a team spread evenly over the cycle."""
        return self.cycle / self.drones


@dataclass(frozen=True, slots=True)
class Calls:
    take_off: list[str]
    go_home: list[str]


class RotaPlanner:
    """Its state: the take-off calls standing (a call is repeated, so that one lost message loses nothing)."""

    CALL_HOLD = 5.0  # s a take-off call stands while its drone is still on its pad

    @classmethod
    def of(cls, cfg: Deployment) -> RotaPlanner:
        q = cfg.controller
        return cls(Duty.of(cfg), E_min=q.E_min, E_go=cfg.rota.go_from(q.E_min, q.E_max), K_chg=q.K_chg)

    def __init__(self, duty: Duty, *, E_min: float, E_go: float, K_chg: float) -> None:
        self.duty, self.E_min, self.E_go, self.K_chg = duty, E_min, E_go, K_chg
        self._called: dict[str, float] = {}  # drone → when it was called up

    def calls(self, now: float, team: Sequence[DroneState]) -> Calls:
        """Who takes off early and who goes home early, from the latest fresh state of every drone."""
        charging = {m.id: m for m in team if m.fsm is Fsm.CHARGING}
        self._called = {d: t for d, t in self._called.items() if d in charging and now - t < self.CALL_HOLD}
        # who searches or soon will: a drone surveilling or going home leaves the search to others
        up = sum(1 for m in team if searching(m) or m.fsm in (Fsm.TAKING_OFF, Fsm.HOLDING)) + len(self._called)
        ready = sorted((m for m in charging.values() if m.E >= self.E_go and m.id not in self._called), key=lambda m: -m.E)
        if ready and up < max(1, math.floor(self.duty.airborne)):
            self._called[ready[0].id] = now
        # when each searching drone's battery reaches E_min at the drain rate, soonest first
        empty = sorted(((m.E - self.E_min) / self.K_chg, m.id) for m in team if searching(m))
        quarter = self.duty.t_flight / 4.0
        go_home = [
            first for (t1, first), (t2, _) in pairwise(empty) if t1 <= quarter and t2 - t1 < self.duty.min_gap
        ][:1]  # one at a time: the gap it opens changes the next pair's
        return Calls(take_off=sorted(self._called), go_home=go_home)
