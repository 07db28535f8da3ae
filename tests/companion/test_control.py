"""One control step's share of the team certificate, as the station counted the drone (issue 11)."""

from __future__ import annotations

import numpy as np
import pytest

from gammawatch.companion.control import SearchGlobals, Situation, control_step
from gammawatch.config import Deployment
from gammawatch.controller import CbfQp

CFG = Deployment()


def _step(counted: str, previous=(0.0, 0.0, 0.0)):
    field, search = CFG.field.grid(), CFG.search.params()
    phi = np.random.default_rng(1).uniform(0.2, 0.9, field.shape)
    p = np.array([0.2, -0.1])
    team = SearchGlobals(n=2, phi_total=float(phi.sum()) * field.res**2, gamma=search.gamma, sum_xi=1.0, sum_a2=0.5)
    w = field.window(p, search.R)
    situation = Situation(
        p=p, E=3000.0, K_chg=25.0, pad=np.array([-1.0, 0.0]), avoid=np.zeros((0, 2)), cut=np.zeros((0, 2)),
        ties=np.zeros(0, dtype=bool), phi=(w, phi[w.slices]), counted=counted,
        previous_xi=previous[0], previous_a2=previous[1], previous_au=previous[2],
    )
    return control_step(CbfQp(CFG.controller.qp()), field, search, team, situation, CFG.controller.certify_margin)


@pytest.mark.parametrize(
    ("counted", "previous", "own_xi", "own_a2"),
    [
        ("searching", (0.1, 0.2, 0.05), 0.1, 0.2),  # its last ξ and ‖a‖² are in the sums: swapped
        ("covering", (0.1, 0.2, 0.05), 0.15, 0.0),  # counted as not searching: its ξ and aᵀu, no ‖a‖²
        ("none", (0.1, 0.2, 0.05), 0.0, 0.0),  # just up: not in the sums at all
    ],
)
def test_a_searching_drone_swaps_in_its_own_terms_as_the_station_counted_them(counted, previous, own_xi, own_a2) -> None:
    step = _step(counted, previous)
    sum_xi = 1.0 - own_xi + step.xi
    sum_a2 = 0.5 - own_a2 + step.a2
    u = step.solution.u
    c = step.certificate.h_J_share - float(step.a @ u)  # the shared ξ its row certified with
    assert c == pytest.approx(step.a2 / sum_a2 * sum_xi, rel=1e-9)
