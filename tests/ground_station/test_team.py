"""The certificate paid by the searching drones, and whether it is in force (issue 11, 1–2)."""

from __future__ import annotations

import numpy as np

from gammawatch.config import Deployment
from gammawatch.controller import TaskRow, team_share
from gammawatch.protocol import Certificate, Fsm
from ground_station.certificate_watch import CertificateWatch, team_sums
from helpers.hostile import drone_state

CFG = Deployment()


def _state(id: str, *, fsm: Fsm = Fsm.AIRBORNE, delta: int = 0, xi: float = 0.0, a2: float = 0.0,
           au: float = 0.0, share: float = 0.0):
    """``share``: the drone's (∂J/∂p_i)ᵀu + ξ_i', what its search row certifies (≥ 0: held)."""
    return drone_state(CFG, id=id, fsm=fsm, delta=delta, xi=xi, a2=a2, au=au,
                       cert=Certificate(h_J_share=share, slack_lambda=min(share, 0.0)))


def test_drones_that_do_not_search_pass_their_terms_to_those_that_do() -> None:
    """Today a surveilling drone took a share of ξ (−0.13/s) that nobody paid."""
    covering = [
        _state("d1", xi=0.5, a2=2.0),  # searching
        _state("d2", delta=1, xi=0.3, a2=1.0, au=-0.1),  # surveilling: its ξ and its motion
        _state("d3", fsm=Fsm.RETURNING, xi=0.2, a2=4.0, au=0.05),
    ]
    sum_xi, sum_a2, seekers = team_sums(covering)
    assert seekers == ["d1"]
    assert np.isclose(sum_xi, 0.5 + 0.3 + 0.2 - 0.1 + 0.05) and sum_a2 == 2.0


def test_the_searchers_rows_add_up_to_the_whole_certificate() -> None:
    """Σ over searchers of (aᵀu + shared c) = Σ_all [aᵀu + ξ]: eq. 12 certified by those who search."""
    rng = np.random.default_rng(3)
    a = rng.normal(size=(4, 2))
    xi, u = rng.normal(size=4), rng.normal(size=(4, 2))
    au = np.einsum("ij,ij->i", a, u)
    seek = [0, 2]  # d1, d3 search; d2 surveils, d4 returns
    covering = [
        _state(f"d{k + 1}", fsm=Fsm.AIRBORNE if k != 3 else Fsm.RETURNING, delta=int(k == 1),
               xi=float(xi[k]), a2=float(a[k] @ a[k]), au=float(au[k]))
        for k in range(4)
    ]
    sum_xi, sum_a2, seekers = team_sums(covering)
    assert seekers == ["d1", "d3"]
    rows = [team_share(TaskRow(a=a[k], c=float(xi[k])), sum_xi, sum_a2) for k in seek]
    certified = sum(float(r.a @ u[k]) + r.c for r, k in zip(rows, seek, strict=True))
    assert np.isclose(certified, float(np.sum(au + xi)))


def test_nobody_searching_means_no_certificate_in_force() -> None:
    watch = CertificateWatch(hold_s=1.0)
    for t in np.arange(0.0, 3.0, 0.05):
        watch.state(_state("d1", delta=1), recv=t)
        assert not watch.update(t, [], J=-1.0, gamma=-2.0)


def test_in_force_after_a_second_of_held_rows_from_inside_the_safe_set() -> None:
    watch = CertificateWatch(hold_s=1.0)
    forces = []
    for t in np.arange(0.0, 4.0, 0.05):
        # d2's row gives way once; the QP's usual −0.005 is within what counts as held
        share = -0.2 if 2.0 <= t < 2.1 else -0.005
        for d, s in (("d1", -0.005), ("d2", share)):
            watch.state(_state(d, share=s), recv=t)
        forces.append(watch.update(t, ["d1", "d2"], J=-1.0, gamma=-2.0))
    t = np.arange(0.0, 4.0, 0.05)
    assert not any(f for f, s in zip(forces, t, strict=True) if s < 0.95)  # not before a second held
    assert all(f for f, s in zip(forces, t, strict=True) if 1.05 <= s < 2.0)
    assert not any(f for f, s in zip(forces, t, strict=True) if 2.0 <= s < 3.05)  # a second after the slack
    assert forces[-1]


def test_it_does_not_come_into_force_below_gamma() -> None:
    watch = CertificateWatch(hold_s=1.0)
    forces = []
    for t, J in ((0.0, -3.0), (1.5, -3.0), (2.0, -2.5), (2.5, -1.9), (3.0, -2.1)):
        watch.state(_state("d1"), recv=t)
        forces.append(watch.update(t, ["d1"], J=J, gamma=-2.0))
    # rows held from 1 s on, but J below γ until 2.5 s: only then in force; a later dip to −2.1
    # while in force is a violation, kept (the last assertion alone passed with no γ test at all)
    assert forces == [False, False, False, True, True]


def test_a_failed_solve_breaks_the_certificate() -> None:
    """A row counts as held only with the solver fine: a QP that failed flew no certified velocity."""
    watch = CertificateWatch(hold_s=1.0)
    for t in (0.0, 0.5, 1.0, 1.5):
        watch.state(_state("d1", share=-0.005), recv=t)
    assert watch.update(1.5, ["d1"], J=-1.0, gamma=-2.0)
    failed = drone_state(CFG, id="d1", cert=Certificate(h_J_share=-0.005, solver_ok=False))
    watch.state(failed, recv=1.6)
    assert not watch.update(1.6, ["d1"], J=-1.0, gamma=-2.0)


def test_a_drone_that_rejoins_the_search_waits_hold_s_again() -> None:
    watch = CertificateWatch(hold_s=1.0)
    for t in (0.0, 0.5, 1.0, 1.5):
        watch.state(_state("d1", share=-0.005), recv=t)
    assert watch.update(1.5, ["d1"], J=-1.0, gamma=-2.0)
    watch.state(_state("d1", delta=1), recv=1.6)  # surveils: it leaves the search
    watch.state(_state("d1", share=-0.005), recv=1.7)  # and searches again
    assert not watch.update(1.8, ["d1"], J=-1.0, gamma=-2.0)
    for t in (2.2, 2.7):
        watch.state(_state("d1", share=-0.005), recv=t)
    assert watch.update(2.7, ["d1"], J=-1.0, gamma=-2.0)  # a second after it rejoined


def test_it_comes_into_force_only_above_the_certified_margin() -> None:
    """The rows certify γ + 0.2: between γ and γ + 0.2 the drone is outside the set they keep."""
    watch = CertificateWatch(hold_s=1.0, margin=0.2)
    for t, J, expected in ((0.0, -1.9, False), (1.5, -1.9, False), (2.0, -1.81, False), (2.5, -1.79, True), (3.0, -1.95, True)):
        watch.state(_state("d1"), recv=t)
        assert watch.update(t, ["d1"], J=J, gamma=-2.0) is expected, (t, J)
