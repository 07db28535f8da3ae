"""Whether the team's certificate is in force, and what the searching drones share of ξ.

The team certificate is ``ḣ_J + k h_J = Σ_i [(∂J/∂p_i)ᵀu_i + ξ_i] ≥ 0`` (eq. 12) over the
drones covering ground. Only the searching ones (airborne, Δ_i = 0) enforce it; the others
(surveilling, returning, holding) still change J through the ground they cover and the way
they move, so their ``ξ_j + (∂J/∂p_j)ᵀu_j`` goes to the searchers, shared in proportion to
``‖∂J/∂p_i‖²`` (``controller.team_share``; docs/design.md §3). Summed over the searchers their
rows then give the whole certificate.

It is *in force* when somebody searches and every searching drone has searched with its search
row held (its share of ḣ_J + k h_J met, to within ``H_J_HELD``; solver fine) for the last
``hold_s``, from a tick with J ≥ γ + the certified margin on: only then
does the barrier function promise J ≥ γ. A break (a drone's row took slack, one left or joined
the search less than ``hold_s`` ago) ends it.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

from gammawatch.protocol import DroneState
from gammawatch.protocol.messages import searching

# A search row counts as held when its drone's share of ḣ_J + k h_J is met to within this
# (J per second): the QP's soft row always gives a little (λ slightly negative, about 0.01),
# and 0.01/s over a second is twenty times below the 0.2 the rows certify above γ.
H_J_HELD = -0.01


def team_sums(covering: Sequence[DroneState]) -> tuple[float | None, float | None, list[str]]:
    """``Σ ξ_j + Σ_{not searching} aᵀu_j`` and ``Σ_{searching} ‖a_j‖²``, and who searches."""
    if not covering:
        return None, None, []
    seekers = [m for m in covering if searching(m)]
    sum_xi = sum(m.xi for m in covering) + sum(m.au for m in covering if not searching(m))
    return sum_xi, sum(m.a2 for m in seekers), sorted(m.id for m in seekers)


class CertificateWatch:
    """Fed every accepted state (any thread); ``update`` once per tick says whether it is in force."""

    def __init__(self, hold_s: float = 1.0, margin: float = 0.0) -> None:
        """``margin``: the rows certify γ + margin (``controller.certify_margin``); the certificate
        comes into force only there, inside the set they keep."""
        self.hold_s, self.margin = hold_s, margin
        self._lock = threading.Lock()
        self._since: dict[str, float] = {}  # when each searching drone started searching
        self._bad: dict[str, float] = {}  # when its row last took slack or its solve failed
        self.in_force = False

    def state(self, m: DroneState, recv: float) -> None:
        with self._lock:
            if not searching(m):
                self._since.pop(m.id, None)
                return
            self._since.setdefault(m.id, recv)
            if m.cert.h_J_share < H_J_HELD or not m.cert.solver_ok:
                self._bad[m.id] = recv

    def update(self, now: float, seekers: Sequence[str], J: float, gamma: float) -> bool:
        with self._lock:
            held = bool(seekers) and all(
                now - self._since.get(d, math.inf) >= self.hold_s and now - self._bad.get(d, -math.inf) >= self.hold_s
                for d in seekers
            )
        # it comes into force only inside the safe set the rows keep, J ≥ γ + margin: from below
        # the barrier promises a return at rate k, not to stay above (entered at J = γ − 0.001 +
        # 0.002 in a demo, J was below γ on the next tick)
        self.in_force = held and (self.in_force or J >= gamma + self.margin)
        return self.in_force
