"""The prioritised CBF-QP of one drone (eq. 17), solved with PIQP.

Decision ``x = (u_x, u_y, λ, μ, ν)``; minimise ``‖u − u_nom‖² + λ² + μ² + ν²`` subject to

* the task row (search ``(∂J/∂p_i)ᵀu + ξ_i ≥ ε_λ λ`` or surveillance, eq. 17b–c),
* one avoidance row per neighbour within 2R (eq. 17d; ε_μ = 0 makes it hard; when the hard
  rows admit no velocity, its way back is eased to no closing: ``CbfQp.solve``),
* the energy row (eq. 17e),
* four geofence rows (hard), and the speed limit on u (hard): eight rows, the regular octagon
  inscribed in the disk ‖u‖ ≤ u_max, so that no command is faster than u_max in any direction
  (the paper's box lets a diagonal reach √2 u_max); a step may lower the limit for a vehicle
  that overshoots (docs/design.md §6).

``u_nom`` is the paper's 0 unless a step asks for a nominal velocity (the searching drones'
``search_share`` of u_max, docs/design.md §3): the rows certify whatever the objective prefers.

PIQP wants ``h_l ≤ G x ≤ h_u``; every row here is written ``G x ≤ h_u``. The problem is set
up once with a fixed number of rows and only updated each step: rows that do not apply
are ``0·x ≤ 1``. The simplified controller of the paper's simulation (eq. 18) is this same
code with every row but the search one switched off, the slack removed and no box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import piqp

from ..certificate import h_chg
from ..errors import ConfigError

_U, _LAMBDA, _MU, _NU = slice(0, 2), 2, 3, 4
_NVAR = 5
_FENCE_ROWS = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])  # west, east, south, north
# the outward normals of the octagon's sides, and how far they lie from the centre of the
# disk of radius 1 it is inscribed in
_OCTAGON = np.array([[math.cos(k * math.pi / 4.0), math.sin(k * math.pi / 4.0)] for k in range(8)])
_APOTHEM = math.cos(math.pi / 8.0)
# a hard row whose set the drone is outside of (outside Q, closer than the avoidance distance)
# asks for a way back at no more than this share of the speed limit: as written it would ask
# β·(how far outside), beyond what the limit allows when far enough, and an infeasible QP
# brakes the drone where it is, outside, for good (measured: two drones stuck 0.34 m apart
# beside a pad while a battery ran out)
_RETURN = 0.5
# When the hard rows admit no velocity, the ways back of the pairs inside the avoidance distance
# ask these shares of their speed in turn, the last none: such a pair must still not close
# (hard), while the fence and the speed limit stay as they were. On PX4 SITL every failed solve
# was a pair inside d_avd at Q's edge, where the two ways back and the fence do not fit, and
# braking there meant drifting outward at the velocity estimate's bias (docs/px4.md). A slack on
# the avoidance rows instead let a strong task row (the way home) drive a drone at its neighbour.
_WAY_BACK_SHARES = (0.5, 0.0)


@dataclass(frozen=True, slots=True)
class QpParams:
    """Weights, limits and class-K gains of eq. 17 (defaults: the paper's Table 1)."""

    eps_lambda: float = 0.05  # ε_λ: search / surveillance slack weight (soft)
    eps_mu: float = 0.0  # ε_μ: avoidance slack weight (0: hard)
    eps_nu: float = 0.01  # ε_ν: energy slack weight
    u_max: float | None = 0.3  # ‖u‖ ≤ u_max (m/s), as an inscribed octagon; None: unbounded
    d_sur: float = 0.1
    d_avd: float = 0.5
    # avoidance and geofence certify this much more than d_avd and the fence: setpoints are
    # held for a control period, reach a vehicle ~0.1 s late, and its velocity follows with a
    # lag (~0.3 s); measured in the simulated mission, a hard row at d_avd alone let pairs
    # come 3 cm closer than d_avd
    avoid_margin: float = 0.1
    d_chg: float = 0.3
    k_chg: float = 0.15
    K_chg: float = 25.0  # drain rate of E per second (prior; companions estimate it online)
    E_min: float = 1500.0
    # the energy row certifies E_min + K_chg · this: the gauge reports whole percents at 2 Hz
    # and the vehicle lags its setpoints (a drone riding h_chg = 0 home reached d_chg ~1.5 s
    # late), and the way home is not the straight line the row assumes: near the pads it goes
    # round drones over or by them (measured in the simulated missions: 1.4 to 2.7 s longer)
    energy_margin_s: float = 5.0
    beta_sur: float = 1.0  # β₁ (1/s)
    beta_avd: float = 1.0  # β₂ (1/s)
    beta_chg: float = 1.0  # β₃ (1/s)
    beta_fence: float = 1.0  # β₄ (1/s)
    fence_margin: float = 0.05  # Q shrunk by this for the geofence rows (m)
    # and by δ/β₄ more: a velocity error δ carries a drone held at a fence row's boundary that far
    # beyond it (docs/design.md §6; PX4 SITL: 7.3 s outside Q, at most 6.3 cm). False: fence_margin only
    fence_error_margin: bool = True
    max_neighbours: int = 8  # avoidance rows reserved; nearer neighbours come first
    # a searching drone's nominal velocity, as a share of u_max, along ∂J/∂p_i (docs/design.md
    # §3). The paper's minimum-norm QP (0) flies just enough to hold γ: J rides on γ and falls
    # below it whenever a searcher leaves, and at a lax γ the searchers hover, where they can
    # wall a drone off from its pad (measured: one held 13 s between two of them, its battery
    # 1300 below E_min). Searching at full speed builds a reserve above γ and keeps them moving.
    search_share: float = 1.0
    # a surveilling drone's nominal velocity toward its object, this gain (1/s) times the offset,
    # at most u_max (docs/design.md §8). With the minimum norm the surveillance row (eq. 14)
    # brings a drone to the edge of the d_sur disc only asymptotically: after a hand-over the
    # heir took 7 s from 0.8 m to within 0.1 m of the object (0.3 m at 3 s). 0: the paper's.
    surveillance_gain: float = 1.0
    # a returning drone's nominal velocity toward its pad, this gain (1/s) times the offset, at
    # most u_max (docs/design.md §8). With the minimum norm the way home's row slows as the drone
    # nears its pad: a holder 0.6 m from its pad left its object at 0.05 m/s and kept its heir,
    # held 0.6 m off by avoidance, outside d_sur for 5 s of a hand-over. 0: the rows alone.
    home_gain: float = 1.0
    # a drone in the way of a neighbour whose energy certificate fails (h_chg < 0) leaves its
    # corridor (docs/design.md §4): this much wider than d_avd + avoid_margin either side of its
    # way home, over its first give_way_ahead metres. Without it three drones hovered at the
    # certified distance for 20 s, two of them pulled home and each walled off by the other and
    # a holder over its object, until their batteries were spent (the hour's soak of issue 13)
    give_way: bool = True
    give_way_beyond: float = 0.1
    give_way_ahead: float = 1.0
    # avoidance counts what a neighbour's own velocity (its broadcast state's, at most u_max)
    # opens the pair, where it opens it (docs/design.md §4): eq. 15 takes the neighbour as still,
    # and a drone behind one flying away closed on it at βh/2d only (0.17 m/s at 0.8 m: a
    # hand-over's heir took 3.2 s to the object, lock-step). False: the paper's row
    credit_receding: bool = True
    avoidance: bool = True
    energy: bool = True
    fence: bool = True

    def __post_init__(self) -> None:
        for name in ("eps_lambda", "eps_mu", "eps_nu"):
            if not (getattr(self, name) >= 0):
                raise ConfigError(f"controller.{name} must be ≥ 0, got {getattr(self, name)}")
        if self.u_max is not None and not (self.u_max > 0 and math.isfinite(self.u_max)):
            raise ConfigError(f"controller.u_max must be a positive speed, got {self.u_max}")
        for name in ("d_sur", "d_avd", "d_chg", "k_chg", "K_chg"):
            if not (getattr(self, name) > 0):
                raise ConfigError(f"controller.{name} must be positive, got {getattr(self, name)}")
        for name in ("beta_sur", "beta_avd", "beta_chg", "beta_fence"):
            if not (getattr(self, name) > 0):
                raise ConfigError(f"controller.{name} (class-K gain) must be positive")
        if not (self.energy_margin_s >= 0):
            raise ConfigError(f"controller.energy_margin_s must be ≥ 0, got {self.energy_margin_s}")
        if not (self.avoid_margin >= 0):
            raise ConfigError(f"controller.avoid_margin must be ≥ 0, got {self.avoid_margin}")
        if self.fence_margin < 0:
            raise ConfigError(f"controller.fence_margin must be ≥ 0, got {self.fence_margin}")
        if self.max_neighbours < 0:
            raise ConfigError("controller.max_neighbours must be ≥ 0")
        if not (0.0 <= self.search_share <= 1.0):
            raise ConfigError(f"controller.search_share must lie in [0, 1] (of u_max), got {self.search_share}")
        if not (0.0 <= self.give_way_beyond <= 10.0 and 0.0 < self.give_way_ahead <= 100.0):
            raise ConfigError(
                f"controller.give_way_beyond must lie in [0, 10] m and give_way_ahead in (0, 100] m, got "
                f"{self.give_way_beyond} and {self.give_way_ahead}"
            )
        for name in ("surveillance_gain", "home_gain"):
            if not (0.0 <= getattr(self, name) <= 100.0):
                raise ConfigError(f"controller.{name} must lie in [0, 100] (1/s), got {getattr(self, name)}")

    def h_chg(self, p: np.ndarray, pad: np.ndarray, E: float, K_chg: float | None = None) -> float:
        """Eq. 10 as the energy row certifies it: above ``E_min + K_chg · energy_margin_s``, with
        ``K_chg`` the drain (the prior when None)."""
        K = self.K_chg if K_chg is None else K_chg
        return h_chg(p, pad, E, self.E_min + K * self.energy_margin_s, K, self.k_chg, self.d_chg)

    @classmethod
    def simplified(cls) -> QpParams:
        """Eq. 18: the search constraint alone, hard, ``u ∈ ℝ²``."""
        return cls(
            eps_lambda=0.0, u_max=None, avoidance=False, energy=False, fence=False, max_neighbours=0,
            search_share=0.0, surveillance_gain=0.0, home_gain=0.0, give_way=False, credit_receding=False, fence_error_margin=False,
        )


# TaskRow, QpInputs and QpSolution are made every control step: NamedTuples, immutable and
# several times cheaper to build than frozen dataclasses.


class TaskRow(NamedTuple):
    """``aᵀu + c ≥ ε_λ λ``: the search (eq. 17b) or surveillance (eq. 17c) constraint."""

    a: np.ndarray
    c: float


class QpInputs(NamedTuple):
    """What one step of the QP needs beyond the task row; each part optional.

    Avoidance and the fence are written twice when the stopping points are given: on positions
    (the rows of eq. 15 as the paper writes them) and on stopping points (``gammawatch.response``:
    they hold however the vehicle lags). Both must hold: the stopping point rests on a measured
    velocity, and a noisy one (PX4 SITL's estimate) moves it where the positions show no danger.
    """

    p: np.ndarray
    neighbours: np.ndarray | None = None  # (k, 2) positions
    h_avd: np.ndarray | None = None  # per neighbour, same order
    pad: np.ndarray | None = None
    h_chg: float | None = None
    K_chg: float | None = None  # the online estimate; the prior from QpParams when None
    fence: np.ndarray | None = None  # fence_distances(...) of p, (west, east, south, north)
    u_max: float | None = None  # this step's speed limit, at most QpParams.u_max (which applies when None)
    s: np.ndarray | None = None  # own stopping point
    stops: np.ndarray | None = None  # (k, 2) the neighbours' stopping points, same order
    h_avd_stop: np.ndarray | None = None  # h_avd between the stopping points
    # per neighbour, same order (m²/s): how fast its own velocity opens the pair, of the
    # positions and of the stopping points; each row with h ≥ 0 asks that much less. Negative
    # (a neighbour nobody flies, closing): each row asks that much more, up to the way back
    receding: np.ndarray | None = None
    receding_stop: np.ndarray | None = None
    fence_stop: np.ndarray | None = None  # fence_distances(...) of s
    u_nom: np.ndarray | None = None  # the velocity the objective pulls towards (2,); None: 0
    # δ (m/s): a bound on the vehicle's velocity error (gammawatch.response.VelocityError); each
    # avoidance and fence row asks ‖∇h‖ δ more while the drone is inside its set
    velocity_error: float = 0.0


class QpSolution(NamedTuple):
    u: np.ndarray  # the velocity to fly (zero when no solve succeeded: brake)
    slack_lambda: float
    slack_mu: float
    slack_nu: float
    status: str  # PIQP's status name; "solved" when it succeeded
    ok: bool
    iterations: int


class CbfQp:
    """One drone's QP, set up once and updated every step (no hidden state beyond PIQP's)."""

    def __init__(self, params: QpParams) -> None:
        self.params = params
        self.rows = 1 + 2 * params.max_neighbours + 1 + 8 + (8 if params.u_max is not None else 0)
        self._G = np.zeros((self.rows, _NVAR), order="F")
        self._h_u = np.ones(self.rows)
        self._h_l = np.full(self.rows, -np.inf)
        self._x_u = np.full(_NVAR, np.inf)
        self._x_l = -self._x_u
        if params.eps_lambda == 0.0:
            # A hard task row: pin the unused slack so the problem stays strictly convex.
            self._x_l[_LAMBDA] = self._x_u[_LAMBDA] = 0.0
        self._solver = self._piqp(equilibrated=True)
        self._unequilibrated = self._piqp(equilibrated=False)

    def _piqp(self, equilibrated: bool) -> piqp.DenseSolver:
        solver = piqp.DenseSolver()
        solver.settings.verbose = False
        # A drone far from its pad on a low battery needs an energy slack in the thousands;
        # PIQP's default primal-infeasibility tolerance (1e-4) then calls a feasible problem
        # infeasible. Feasibility of eq. 17 is structural (docs/design.md §4), so demand proof.
        solver.settings.eps_primal_inf = 1e-12
        if not equilibrated:
            solver.settings.preconditioner_iter = 0  # no Ruiz scaling: see solve_matrices
        solver.setup(
            2.0 * np.eye(_NVAR), np.zeros(_NVAR), None, None,
            self._G, self._h_l, self._h_u, self._x_l, self._x_u,
        )
        return solver

    def matrices(self, task: TaskRow, inputs: QpInputs) -> tuple[np.ndarray, np.ndarray]:
        """``(G, h_u)`` of this step, in PIQP's form ``G x ≤ h_u``."""
        prm = self.params
        G = np.zeros((self.rows, _NVAR), order="F")
        h = np.ones(self.rows)
        # eq. 17b/c: aᵀu + c ≥ ε_λ λ  ⟺  −aᵀu + ε_λ λ ≤ c
        G[0, _U] = -np.asarray(task.a, dtype=float)
        G[0, _LAMBDA] = prm.eps_lambda
        h[0] = task.c
        limit = None if prm.u_max is None else prm.u_max if inputs.u_max is None else min(prm.u_max, inputs.u_max)
        back = math.inf if limit is None else _RETURN * limit * _APOTHEM  # the speed a way back may ask for
        m = prm.max_neighbours
        if prm.avoidance:
            # eq. 15/17d for each neighbour: 2(p_i − p_j)ᵀu + β₂ h_avd ≥ ε_μ μ, nearest first; then
            # the same between stopping points
            for block, (own, every, h_every, receding_every) in enumerate((
                (inputs.p, inputs.neighbours, inputs.h_avd, inputs.receding),
                (inputs.s, inputs.stops, inputs.h_avd_stop, inputs.receding_stop),
            )):
                if own is None or every is None or not len(every):
                    continue
                if h_every is None:  # a caller that forgot it must not fly without avoidance
                    raise TypeError("QpInputs: neighbours without their h_avd")
                order = np.argsort(h_every)[:m] if len(every) > m else slice(None)  # the nearest m
                others, h_avd = every[order], h_every[order]
                receding = None if receding_every is None else receding_every[order]
                rows = slice(1 + block * m, 1 + block * m + len(others))
                grad_u = -2.0 * (own - others)
                G[rows, _U] = grad_u
                G[rows, _MU] = prm.eps_mu
                grad = np.sqrt((grad_u * grad_u).sum(axis=1))
                bh = prm.beta_avd * h_avd
                cap: np.ndarray | float = back
                if receding is not None and prm.credit_receding:
                    # ḣ = 2(p_i − p_j)ᵀ(u_i − v_j): outside the set, what v_j opens is counted, at
                    # most β₂h more, so that whatever a state claims the row still holds
                    # ḣ ≥ −2β₂h and the credit fades to nothing at the boundary. What the
                    # velocity of a neighbour nobody flies closes (receding < 0) is asked in full,
                    # inside the set too, up to the octagon's apothem, not the way back's half of
                    # it: no row of its own pays the other half (0.25 m/s at us: 0.31 m apart
                    # with the way back's cap, 0.60 with this; tests/companion/test_uncommanded.py)
                    bh = bh + np.where(receding < 0.0, receding, np.where(bh >= 0.0, np.minimum(receding, np.maximum(bh, 0.0)), 0.0))
                    cap = np.where(receding < 0.0, back / _RETURN, back)
                if inputs.velocity_error != 0.0:  # (a NaN too: the sums then brake, solve_matrices)
                    bh = _tightened(bh, grad * inputs.velocity_error)
                h[rows] = np.maximum(bh, -cap * grad)
        r = 1 + 2 * m
        if prm.energy and inputs.pad is not None and inputs.h_chg is not None:
            # eq. 16/17e: −(K/k) êᵀu − K + β₃ h_chg ≥ ε_ν ν, ê the unit vector from the pad
            K = prm.K_chg if inputs.K_chg is None else inputs.K_chg
            ex, ey = float(inputs.p[0] - inputs.pad[0]), float(inputs.p[1] - inputs.pad[1])
            dist = math.hypot(ex, ey)
            if dist > 1e-9:
                G[r, 0], G[r, 1] = (K / prm.k_chg) * ex / dist, (K / prm.k_chg) * ey / dist
            G[r, _NU] = prm.eps_nu
            h[r] = -K + prm.beta_chg * inputs.h_chg
        if prm.fence:
            # geofence: ±u_axis + β₄ (distance to the side) ≥ 0 for west, east, south, north, of p
            # and of the stopping point
            for block, fence in enumerate((inputs.fence, inputs.fence_stop)):
                if fence is not None:
                    rows = slice(r + 1 + 4 * block, r + 5 + 4 * block)
                    G[rows, _U] = _FENCE_ROWS
                    bh = prm.beta_fence * fence
                    if inputs.velocity_error != 0.0:
                        bh = _tightened(bh, inputs.velocity_error)
                    h[rows] = np.maximum(bh, -back)
        r += 8
        if limit is not None:
            G[r + 1 : r + 9, _U] = _OCTAGON
            h[r + 1 : r + 9] = limit * _APOTHEM
        return G, h

    def solve(self, task: TaskRow, inputs: QpInputs) -> QpSolution:
        """Eq. 17; when its hard rows admit no velocity, eased ways back (``_WAY_BACK_SHARES``),
        then the pairs' rows without the velocity error's tightening.

        The eased answer keeps the fence and the speed limit as they were, and every pair inside
        the avoidance distance at least not closing (status ``avoidance_relaxed``). The pairs'
        rows without δ are eq. 15 as written for ṗ = u: only their input-to-state part for a
        vehicle flying u − b goes, and the fence keeps its own (``velocity_error_relaxed``). Both
        are reported as failures (``ok`` False): the certificate did not hold, but the drone still
        flies what the fence lets it, where braking would leave it to the vehicle's drift. Only
        when these fail too, or an input is not finite, does it brake.
        """
        G, h = self.matrices(task, inputs)
        sol = self._solve_either_objective(G, h, inputs.u_nom)
        if sol.ok or sol.status == "non_finite_input":
            return sol
        avoid = slice(1, 1 + 2 * self.params.max_neighbours)
        inside = h[avoid] < 0.0  # the rows asking a way back (a pair inside the certified distance)
        if inside.any():
            for share in _WAY_BACK_SHARES:
                eased = h.copy()
                eased[avoid] = np.where(inside, share * h[avoid], h[avoid])
                given = self.solve_matrices(G, eased)
                if given.ok:
                    return given._replace(ok=False, status="avoidance_relaxed")
        if inputs.velocity_error > 0.0:
            # PX4 SITL: a drone outside the fence rows' shrunk set, a neighbour 0.75 m inward. The
            # fence asked 0.07 m/s back, the pair's row tightened by 2‖Δp‖δ let it close at 0.03,
            # and braking drifted it 11 cm out of Q at the estimate's bias. δ enters h only
            _, written = self.matrices(task, inputs._replace(velocity_error=0.0))
            untightened = h.copy()
            untightened[avoid] = written[avoid]
            given = self._solve_either_objective(G, untightened, inputs.u_nom)
            if given.ok:
                return given._replace(ok=False, status="velocity_error_relaxed")
        return sol

    def _solve_either_objective(self, G: np.ndarray, h: np.ndarray, u_nom: np.ndarray | None) -> QpSolution:
        sol = self.solve_matrices(G, h, u_nom=u_nom)
        if not sol.ok and u_nom is not None:
            # the same rows with the paper's objective before braking: a solve that stopped short
            # (PIQP's max_iter_reached, once in a CI demo, a searcher on an avoidance boundary)
            # may converge without the nominal pull, and the rows certify either answer alike
            sol = self.solve_matrices(G, h)
        return sol

    def solve_matrices(self, G: np.ndarray, h: np.ndarray, u_nom: np.ndarray | None = None) -> QpSolution:
        """Solve with this step's ``G x ≤ h`` (from ``matrices``); brake on any failure."""
        c = np.zeros(_NVAR)
        if u_nom is not None:
            c[_U] = -2.0 * np.asarray(u_nom, dtype=float)  # ‖u − u_nom‖² = ‖u‖² − 2 u_nomᵀu + const
        # Rows differ by orders of magnitude (energy is in battery units per m/s): scale each
        # to unit max-norm, which leaves the feasible set and the solution unchanged.
        scale = np.abs(G).max(axis=1)
        scale[scale == 0.0] = 1.0  # the unused rows 0·x ≤ 1 stay as they are
        h_u = h / scale
        # a NaN or an infinity anywhere in G (its row's scale then is one), h or c makes the
        # sum non-finite: one cheap test for all
        if not math.isfinite(float(scale.sum() + h_u.sum() + c.sum())):
            return _brake("non_finite_input")
        G_u = np.asfortranarray(G / scale[:, None])
        self._solver.update(c=c, G=G_u, h_u=h_u)
        status, result = self._solver.solve(), self._solver.result  # live: the next solve overwrites it
        if status == piqp.PIQP_MAX_ITER_REACHED:
            return self._retried(G_u, h_u, c, int(result.info.iter))
        if status != piqp.PIQP_SOLVED:
            return _brake(status.name.removeprefix("PIQP_").lower(), int(result.info.iter))
        if not np.isfinite(result.x).all():  # a solver that reports success with NaN never flies
            return _brake("non_finite_solution", int(result.info.iter))
        return _solved(result.x, "solved", int(result.info.iter))

    def _retried(self, G_u: np.ndarray, h_u: np.ndarray, c: np.ndarray, stalled_after: int) -> QpSolution:
        """A stalled solve (``max_iter_reached``) solved again without PIQP's equilibration.

        That scales the energy slack's column (ε_ν over a row in battery units: ~1.5e-5) up by
        orders of magnitude; with ν near −3·10⁴ (the energy row pulling a drone home) PIQP can
        stall on a feasible problem (a CI demo braked one step; one mission in 39 here). Unscaled
        it converges in a few dozen iterations, but within a duality gap relative to an objective
        of ~10⁹: u to 1e-6, a slack not (λ −0.22 where its optimum is 0). So the slacks are made
        the least their rows allow for that u, and the hard rows are checked before it flies
        (docs/design.md §4).
        """
        self._unequilibrated.update(c=c, G=G_u, h_u=h_u)
        solved, result = self._unequilibrated.solve() == piqp.PIQP_SOLVED, self._unequilibrated.result
        x = _least_slacks(G_u, h_u, result.x[_U]) if solved else None
        if x is None:  # its answer breaks a hard row, or it stalled too: the first's failure stands
            return _brake("max_iter_reached", stalled_after)
        return _solved(x, "solved_unequilibrated", stalled_after + int(result.info.iter))


def _solved(x: np.ndarray, status: str, iterations: int) -> QpSolution:
    """The solution ``x = (u, λ, μ, ν)``, copied out of the solver's live result."""
    return QpSolution(
        u=np.array(x[_U]), slack_lambda=float(x[_LAMBDA]), slack_mu=float(x[_MU]),
        slack_nu=float(x[_NU]), status=status, ok=True, iterations=iterations,
    )


def _least_slacks(G: np.ndarray, h: np.ndarray, u: np.ndarray) -> np.ndarray | None:
    """``x`` with this ``u`` and each slack the least its rows allow, or None when ``u`` breaks a
    hard row (by more than 1e-7 of rows scaled to unit max-norm) or is not finite.

    Each slack has rows of its own (λ the task row, μ the pairs', ν the energy row) with a weight
    ε ≥ 0 (``QpParams``): ``ε s ≤ h − G_u u`` holds for every ``s`` up to the least of those
    bounds, and minimising ``s²`` takes it there or to 0.
    """
    free = h - G[:, _U] @ u
    weights = G[:, _LAMBDA:]
    hard = ~(weights > 0.0).any(axis=1)
    if not (np.isfinite(free).all() and (free[hard] >= -1e-7).all()):
        return None
    x = np.zeros(_NVAR)
    x[_U] = u
    for j in range(weights.shape[1]):
        rows = weights[:, j] > 0.0
        if rows.any():
            x[_LAMBDA + j] = min(0.0, float((free[rows] / weights[rows, j]).min()))
    return x


def _tightened(bh: np.ndarray | float, by: np.ndarray | float) -> np.ndarray:
    """A hard row's right side ``β h`` asking ``by`` more (``‖∇h‖ δ``) while inside its set, but
    never below 0 there: u = 0 stays feasible wherever it was, and outside nothing changes."""
    return np.maximum(np.asarray(bh) - by, np.minimum(bh, 0.0))


def _brake(status: str, iterations: int = 0) -> QpSolution:
    """A failed solve flies nothing: u = 0 (the vehicle brakes and hovers), reported."""
    return QpSolution(
        u=np.zeros(2), slack_lambda=math.nan, slack_mu=math.nan, slack_nu=math.nan,
        status=status, ok=False, iterations=iterations,
    )
