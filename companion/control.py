"""One control step of a drone: its cell, its rows of eq. 17, the QP, the certificate values.

A pure function of what the companion knows at that instant (its own pose and battery, the
neighbours it hears within 2R, φ around it, the ground station's globals), so that it can
be tested without a vehicle or a network and behaves the same in the simulation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from gammawatch.cells import cell_integrals
from gammawatch.certificate import energy_binds_within, fence_distances, h_avd, h_sur
from gammawatch.controller import CbfQp, QpInputs, QpParams, QpSolution, TaskRow, search_row, surveillance_row, team_share
from gammawatch.field import Field, Window
from gammawatch.params import SearchParams
from gammawatch.protocol import Certificate
from gammawatch.response import Response


@dataclass(frozen=True, slots=True)
class SearchGlobals:
    """The globals a drone's search row needs (broadcast by the ground station)."""

    n: int  # airborne drones in the partition
    phi_total: float  # ∫_Q φ
    gamma: float  # the level in force
    # Σ_j ξ_j over the covering team plus Σ (∂J/∂p_j)ᵀu_j of those not searching, and
    # Σ_j ‖∂J/∂p_j‖² over the searching ones (ground_station.certificate_watch.team_sums)
    sum_xi: float | None = None
    sum_a2: float | None = None


@dataclass(frozen=True, slots=True)
class Situation:
    """Everything about this drone and its surroundings at one instant."""

    p: np.ndarray  # own position in the field frame (2,)
    E: float  # battery, in the units of E_min
    K_chg: float  # drain rate estimate (E per second)
    pad: np.ndarray
    avoid: np.ndarray  # (k, 2): the flying drones within 2R and the still points kept clear (eq. 15, one row each)
    cut: np.ndarray  # (m, 2): the covering drones within 2R (they cut the Voronoi cell)
    ties: np.ndarray  # (m,) bool: their id < own id, so cells equidistant to both are theirs
    phi: tuple[Window, np.ndarray] | None  # φ around p (LocalPhi.window); None without tiles
    target: np.ndarray | None = None  # p_o while surveilling (Δ = 1), the pad while returning
    # what this drone put into the broadcast sums, as the station counted it: as searching (ξ
    # and ‖a‖²), as covering but not searching (ξ and aᵀu), or not at all (just up)
    counted: Literal["searching", "covering", "none"] = "none"
    previous_xi: float = 0.0
    previous_a2: float = 0.0
    previous_au: float = 0.0
    v: np.ndarray | None = None  # own measured velocity (2,); None: taken as still
    response: Response = Response(0.0)  # own vehicle's, identified (τ = 0: ṗ = u)
    avoid_stops: np.ndarray | None = None  # (k, 2): where those drones come to rest, same order
    # (k, 2): those drones' velocities, and the velocities their companions commanded, as their
    # states give them, same order; 0 for one whose velocity no identified response explains
    # (Near.stops). None: all taken as still
    avoid_vel: np.ndarray | None = None
    avoid_cmd: np.ndarray | None = None
    # (k,) bool, same order: nobody flies it (a pilot, a failsafe), so what its velocity closes
    # counts as well as what it opens (Near.uncommanded); None: none such
    avoid_closing: np.ndarray | None = None
    # m/s: the fastest such a neighbour is taken to close, its autopilot's own speed limit as the
    # companions set it (u_max + companion.response.max_bias_correction); None: u_max
    closing_speed: float | None = None
    # (k, 2, 2): the ways home, (from, pad), of the flying neighbours whose energy certificate
    # fails (h_chg < 0): a drone not itself pulled home leaves them clear (clear_of)
    ways_home: np.ndarray | None = None
    giving_way: bool = False  # the last step gave way: the corridor is wider until it is out


@dataclass(frozen=True, slots=True)
class Step:
    solution: QpSolution
    certificate: Certificate
    xi: float  # this drone's ξ_i (paper split), for the team sums
    a2: float  # ‖∂J/∂p_i‖², for the team sums
    a: np.ndarray | None  # ∂J/∂p_i (its search row's gradient), for (∂J/∂p_i)ᵀu of what it flies
    gave_way: bool = False  # it left a neighbour's way home instead of its task (clear_of)


def control_step(
    qp: CbfQp, field: Field, search: SearchParams, team: SearchGlobals, s: Situation, margin: float,
    *, home_radius: float | None = None, over_pad: bool = False,
) -> Step:
    """The velocity to fly now (eq. 17) and what each constraint says about it.

    ``home_radius``: flying home, ``s.target`` is the pad and the row converges within it.
    ``over_pad``: a take-off or a landing held over the pad, by the rows alone (no pull home).
    """
    prm: QpParams = qp.params
    row: TaskRow | None = None
    xi = a2 = 0.0
    if s.phi is not None:
        cell = cell_integrals(field, *s.phi, s.p, s.cut, search.R, ties=s.ties)
        row = search_row(cell, search, max(team.n, 1), team.phi_total, field.area, team.gamma + margin)
        xi, a2 = row.c, float(row.a @ row.a)
        if team.sum_xi is not None and team.sum_a2 is not None:
            # the broadcast sums hold last step's own terms, as the station counted us: swap in
            # this step's, as a searching drone's
            sum_xi = team.sum_xi + xi - {"searching": s.previous_xi, "covering": s.previous_xi + s.previous_au}.get(s.counted, 0.0)
            sum_a2 = team.sum_a2 + a2 - (s.previous_a2 if s.counted == "searching" else 0.0)
            row = team_share(row, sum_xi, sum_a2)
    task = row
    hs = None
    u_nom = None
    if s.target is not None:
        # surveillance of p_o (eq. 14), or the way home: the same row with the pad as target
        radius = prm.d_sur if home_radius is None else home_radius
        task = surveillance_row(s.p, s.target, radius, prm.beta_sur)
        hs = h_sur(s.p, s.target, radius)
        # toward the object or the pad, not to the disc's edge asymptotically
        # (controller.surveillance_gain, controller.home_gain)
        gain = prm.surveillance_gain if home_radius is None else 0.0 if over_pad else prm.home_gain
        if gain > 0.0 and prm.u_max is not None:
            offset = np.asarray(s.target, dtype=float) - s.p
            u_nom = gain * offset * min(1.0, prm.u_max / max(gain * float(np.hypot(*offset)), 1e-12))
    elif row is not None and prm.search_share > 0.0 and prm.u_max is not None:
        # search up the gradient of J at search_share of u_max (docs/design.md §3): the row still
        # certifies J ≥ γ, the speed builds the reserve that carries J over a searcher's absence
        norm = float(np.linalg.norm(row.a))
        u_nom = prm.search_share * prm.u_max / norm * np.asarray(row.a) if norm > 1e-12 else None
    if task is None:
        raise ValueError("nothing to do: no φ around the drone and no target")
    reach = prm.d_avd + prm.avoid_margin
    hc = prm.h_chg(s.p, s.pad, s.E, s.K_chg)
    # the ISS bound of the fence rows (eq. 17 with ṗ = u + e, ‖e‖ ≤ δ) lies δ/β₄ out of the set
    # they hold: they hold one that much smaller (docs/design.md §6)
    fence = prm.fence_margin + (s.response.velocity_error / prm.beta_fence if prm.fence_error_margin else 0.0)
    away = None
    if home_radius is None and prm.give_way and prm.u_max is not None and s.ways_home is not None and len(s.ways_home) \
            and not energy_binds_within(hc, s.K_chg, prm.beta_chg, 0.0):
        # once giving way, out by twice the margin: at the edge it went in and out every tick
        width = reach + prm.give_way_beyond * (2.0 if s.giving_way else 1.0)
        away = clear_of(s.p, s.ways_home, width, prm.give_way_ahead)
        if away is not None and _room(fence_distances(s.p, field, fence), away) < GIVE_WAY_ROOM:
            away = None  # pinned at the fence that way: it would drop its task and stay in the way
    if away is not None:
        # give way (docs/design.md §4): the task yields for now, the safety rows stay as they are
        task, u_nom = _YIELD, prm.u_max * away
    # avoidance and the fence hold on positions, and on where the vehicles come to rest, which
    # moves as commanded however a vehicle lags; its overshoot widens the latter (response.py)
    stop = s.p if s.v is None else s.response.stopping_point(s.p, s.v)
    wider = s.response.margin(prm.u_max) if prm.u_max is not None else 0.0
    hv = h_avd(s.p, s.avoid, reach)
    stops = s.avoid if s.avoid_stops is None else s.avoid_stops
    hv_stop = h_avd(stop, stops, reach + wider)
    # what each neighbour's own motion opens: its positions move at its velocity, its stopping
    # point at what it commanded (ṡ = v + τv̇ = u for a first-order response)
    receding = None if s.avoid_vel is None or prm.u_max is None else opening(
        s.p, s.avoid, s.avoid_vel, prm.u_max, s.avoid_closing, s.closing_speed,
    )
    receding_stop = None if s.avoid_cmd is None or prm.u_max is None else opening(stop, stops, s.avoid_cmd, prm.u_max)
    sol = qp.solve(
        task,
        QpInputs(
            p=s.p, neighbours=s.avoid, h_avd=hv, pad=s.pad, h_chg=hc, K_chg=s.K_chg,
            fence=fence_distances(s.p, field, fence),
            s=stop, stops=stops, h_avd_stop=hv_stop, fence_stop=fence_distances(stop, field, fence + wider),
            receding=receding, receding_stop=receding_stop,
            # a vehicle that overshoots flies faster than told: tell it less, so that what it
            # flies stays within u_max
            u_max=prm.u_max / (1.0 + s.response.overshoot) if prm.u_max is not None else None,
            u_nom=u_nom, velocity_error=s.response.velocity_error,
        ),
    )
    cert = Certificate(
        h_J_share=float(row.a @ sol.u + row.c) if row is not None else 0.0,
        h_avd=float(min(hv.min(), hv_stop.min())) if len(hv) else None,
        h_chg=float(hc),
        h_sur=hs,
        slack_lambda=_finite_or_zero(sol.slack_lambda),
        slack_mu=_finite_or_zero(sol.slack_mu),
        slack_nu=_finite_or_zero(sol.slack_nu),
        solver=sol.status,
        solver_ok=sol.ok,
    )
    return Step(solution=sol, certificate=cert, xi=xi, a2=a2, a=row.a if row is not None else None, gave_way=away is not None)


_YIELD = TaskRow(np.zeros(2), 0.0)  # 0 ≥ ε_λ λ: a task row that asks nothing
GIVE_WAY_ROOM = 0.1  # m a drone must have towards the fence to give way that way


def _room(fence: np.ndarray, direction: np.ndarray) -> float:
    """How far ``direction`` (a unit vector) runs before the fence (``fence_distances``: west,
    east, south, north)."""
    west, east, south, north = (float(x) for x in fence)
    runs = [
        (east if direction[0] > 0 else west) / abs(float(direction[0])) if abs(direction[0]) > 1e-9 else np.inf,
        (north if direction[1] > 0 else south) / abs(float(direction[1])) if abs(direction[1]) > 1e-9 else np.inf,
    ]
    return float(min(runs))


def opening(
    p: np.ndarray, others: np.ndarray, vel: np.ndarray, u_max: float, closing: np.ndarray | None = None,
    closing_speed: float | None = None,
) -> np.ndarray:
    """``2 max(0, (p_j − p)ᵀv_j)`` per neighbour: the rate its own velocity opens the pair's
    ‖p − p_j‖² (eq. 15's ḣ without our part), its speed along the pair taken at most u_max: a
    state may claim any speed, a companion flies none above u_max. Where ``closing``, what it
    closes counts too, negative, at most ``closing_speed`` (u_max when None): no row of its own
    keeps it from us, and its autopilot, not a companion, limits it."""
    e = others - p
    dist = np.hypot(e[:, 0], e[:, 1])
    along = np.sum(e * vel, axis=1) / np.maximum(dist, 1e-12)
    low = 0.0 if closing is None else np.where(closing, -(u_max if closing_speed is None else closing_speed), 0.0)
    return 2.0 * dist * np.clip(along, low, u_max)


def nearest_on_segments(p: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The point of each segment (k, 2) → (k, 2) nearest ``p``, and where it lies along it (0..1)."""
    d = ends - starts
    span = np.maximum(np.sum(d * d, axis=1), 1e-12)
    t = np.clip(np.sum((p - starts) * d, axis=1) / span, 0.0, 1.0)
    return starts + d * t[:, None], t


def clear_of(p: np.ndarray, ways: np.ndarray, width: float, ahead: float) -> np.ndarray | None:
    """The unit vector out of the corridors ``p`` stands in, or None when it stands in none.

    ``ways`` (k, 2, 2): each neighbour's straight way home, (from, pad). ``p`` is in one's
    corridor when it lies within ``width`` of that segment, ahead of the neighbour (not behind
    it) and within its first ``ahead`` metres. Out of each, away from the segment's nearest
    point; squarely on a segment, to its right as the neighbour flies (the same side for both
    drones of a pair, so they part), and on its end (the pad) straight on.
    """
    d = ways[:, 1] - ways[:, 0]
    span = np.maximum(np.sum(d * d, axis=1), 1e-12)
    nearest, t = nearest_on_segments(p, ways[:, 0], ways[:, 1])
    off = p - nearest
    dist = np.hypot(off[:, 0], off[:, 1])
    inside = (t > 0.0) & (dist < width) & (t * np.sqrt(span) <= ahead)
    if not inside.any():
        return None
    right = np.stack([d[:, 1], -d[:, 0]], axis=1) / np.sqrt(span)[:, None]
    on = np.where((t >= 1.0)[:, None], d / np.sqrt(span)[:, None], right)
    unit = np.where((dist > 1e-6)[:, None], off / np.maximum(dist, 1e-12)[:, None], on)
    total = np.sum(unit[inside], axis=0)
    norm = float(np.hypot(*total))
    return total / norm if norm > 1e-9 else on[np.flatnonzero(inside)[0]]


def _finite_or_zero(x: float) -> float:
    """Slacks are NaN after a failed solve; the wire carries finite numbers only."""
    return x if np.isfinite(x) else 0.0
