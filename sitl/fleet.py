"""A whole mission in lock step, faster than real time: what ``ground_station plan`` measures with.

The flying mission's own rules, without its network: Algorithm 1 (``companion.mission.advance``)
and each drone's control step (``companion.control``) on the built-in simulator's vehicle
(``vehicles.dynamics``, first-order response), the station's team sums and certificate watch
(``ground_station.certificate_watch``), φ by eq. 6 on the full grid. Information is perfect and
instant: no latency, no lost message, every drone knows the others' stopping points exactly.
Take-off and landing each take half of ``rota.turnaround_s``; the battery drains at K_chg while
armed and charges at ``rota.charge_rate`` on the pad. A surveilled object is held by the first
airborne drone whose footprint covers it and freed when its holder leaves the air (no
hand-over: the next searcher to pass over it takes it). The station's charging rota runs when
the deployment enables it.

Deterministic: the same deployment, level and duration give the same trace.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gammawatch.certificate import performance_from
from gammawatch.companion.control import SearchGlobals, Situation, Step, control_step
from gammawatch.companion.energy import gauge_step
from gammawatch.companion.mission import Action, Rules, Seen, State, advance
from gammawatch.config import Deployment
from gammawatch.controller import CbfQp
from gammawatch.density import nearest_sq_distance, step_phi
from gammawatch.ground_station.certificate_watch import CertificateWatch, team_sums
from gammawatch.ground_station.rota import RotaPlanner
from gammawatch.protocol import Certificate, DroneState, Fsm, search_spec
from gammawatch.response import Response

from .demo import staggered_charges
from .vehicles.dynamics import Dynamics, DynamicsConfig


@dataclass
class _Drone:
    id: str
    pad: np.ndarray
    dynamics: Dynamics
    E: float
    qp: CbfQp
    state: State = field(default_factory=State)
    armed: bool = False
    commanded: bool = False
    phase_until: float = 0.0  # end of the take-off's or the landing's autopilot phase
    phase: Action | None = None  # the autopilot action under way
    step: Step | None = None
    au: float = 0.0
    cmd: np.ndarray = field(default_factory=lambda: np.zeros(2))  # the velocity last commanded
    message: DroneState | None = None  # what the station last heard from it
    seq: int = 0

    @property
    def p(self) -> np.ndarray:
        return self.dynamics.position[:2]

    @property
    def alt(self) -> float:
        return float(self.dynamics.position[2])


@dataclass(frozen=True, slots=True)
class Trace:
    """One station tick per step."""

    t: np.ndarray
    J: np.ndarray
    gamma: float
    searching: np.ndarray  # drones searching
    airborne: np.ndarray  # drones covering ground
    in_force: np.ndarray  # bool
    landings: dict[str, int]
    min_E: float

    def after_team_up(self, team: int) -> np.ndarray:
        """The ticks from the first one with ``team`` drones covering ground on (all if never)."""
        up = np.flatnonzero(self.airborne >= team)
        return np.arange(up[0] if up.size else 0, len(self.t))

    def level(self, team: int, share: float = 0.95) -> float:
        """The J that the mission kept in ``share`` of its ticks once ``team`` drones were first up."""
        return float(np.quantile(self.J[self.after_team_up(team)], 1.0 - share))

    def share_held(self, team: int) -> float:
        ticks = self.after_team_up(team)
        return float(np.mean(self.J[ticks] >= self.gamma))


def fly(cfg: Deployment, gamma: float, duration: float, *, objects: int = 1, dt: float = 0.05) -> Trace:
    """The mission of ``cfg`` at level ``gamma`` for ``duration`` s of simulated time."""
    grid, search = cfg.field.grid(), cfg.search.params()
    search = dataclasses.replace(search, gamma=gamma)
    rules, ctrl, comp = Rules.of(cfg), cfg.controller, cfg.companion
    prm = ctrl.qp()
    climb_time = 0.5 * cfg.rota.turnaround_s  # each of take-off and landing
    targets = [np.array([o.x, o.y]) for o in cfg.sim.objects[:objects]]
    holder: list[str | None] = [None] * len(targets)
    initial = staggered_charges(cfg)
    drones = [
        _Drone(
            d.id, np.array(d.pad, dtype=float), Dynamics(DynamicsConfig(), (d.pad[0], d.pad[1], 0.0), 0.0),
            E=initial[k] / 100.0 * comp.E_full, qp=CbfQp(prm),
        )
        for k, d in enumerate(cfg.drones)
    ]
    phi = np.full(grid.shape, cfg.ground.initial_phi)
    watch = CertificateWatch(margin=ctrl.certify_margin)
    rota = RotaPlanner.of(cfg) if cfg.rota.enabled else None
    covered = np.zeros(grid.shape, dtype=bool)
    spec, fingerprint = search_spec(search), grid.fingerprint()
    response = Response(DynamicsConfig().time_constant_s)
    steps = round(duration / dt)
    out_J, out_search, out_air, out_force = np.empty(steps), np.empty(steps, int), np.empty(steps, int), np.empty(steps, bool)
    landings = {d.id: 0 for d in drones}
    min_E = np.inf
    for k in range(steps):
        t = k * dt
        # --- the station: φ under last tick's coverage, then J, the sums and the watch
        phi = step_phi(phi, covered, dt, search.rates)
        heard = [d.message for d in drones if d.message is not None and d.message.fsm.covers]
        positions = np.array([m.pos for m in heard]).reshape(-1, 2)
        d2 = nearest_sq_distance(grid, positions)
        covered = d2 <= search.R**2
        J = performance_from(d2, phi, search, grid.cell_area)
        sum_xi, sum_a2, seekers = team_sums(heard)
        out_J[k], out_search[k], out_air[k] = J, len(seekers), len(heard)
        out_force[k] = watch.update(t, seekers, J, gamma)
        team = SearchGlobals(
            n=max(len(heard), 1), phi_total=float(phi.sum() * grid.cell_area), gamma=gamma, sum_xi=sum_xi, sum_a2=sum_a2,
        )
        covering_ids = {m.id for m in heard}
        calls = rota.calls(t, [d.message for d in drones if d.message is not None]) if rota is not None else None
        # --- objects: held by the first airborne drone over them, freed when it leaves the air
        for o, target in enumerate(targets):
            if holder[o] is not None and next(d for d in drones if d.id == holder[o]).state.fsm is not Fsm.AIRBORNE:
                holder[o] = None
            if holder[o] is None:
                for d in drones:
                    if d.state.fsm is Fsm.AIRBORNE and d.id not in holder and np.linalg.norm(d.p - target) <= search.R:
                        holder[o] = d.id
                        break
        # --- each companion and its vehicle
        for d in drones:
            flying = [o for o in drones if o is not d and (o.alt > comp.flying_altitude or o.state.fsm is Fsm.TAKING_OFF)]
            seen = Seen(
                t=t, link_ok=True, on_ground=d.alt <= 0.0 and not d.armed, armed=d.armed, commanded=d.commanded,
                alt=d.alt, E=d.E, pad_distance=float(np.linalg.norm(d.p - d.pad)), ground_age=0.0,
                pad_clear=all(np.linalg.norm(o.p - d.p) >= prm.d_avd + prm.avoid_margin for o in flying),
                rota=None if calls is None else (d.id in calls.take_off, d.id in calls.go_home),
                speed=float(np.linalg.norm(d.dynamics.velocity[:2])),
            )
            d.state, action = advance(d.state, seen, rules)
            if action is Action.TAKE_OFF:
                d.armed, d.phase, d.phase_until = True, Action.TAKE_OFF, t + climb_time
            elif action is Action.START_OFFBOARD:
                d.commanded, d.phase = True, None
            elif action is Action.LAND:
                d.commanded, d.phase, d.phase_until = False, Action.LAND, t + climb_time
            u = _velocity(d, drones, flying, holder, targets, grid, search, team, covering_ids, seekers, phi, rules, response, cfg)
            d.cmd = np.zeros(2) if u is None else u.copy()
            climb = comp.altitude / climb_time
            if d.phase is Action.TAKE_OFF:
                command = np.array([0.0, 0.0, climb if d.alt < comp.altitude else 0.0])
            elif d.phase is Action.LAND:
                command = np.array([0.0, 0.0, -climb])
                if d.alt <= 0.0 and t >= d.phase_until:  # touched down: disarms
                    d.armed, d.phase = False, None
                    landings[d.id] += 1
            else:
                hold = comp.altitude_gain * (comp.altitude - d.alt) if d.armed else 0.0
                command = np.array([*(u if u is not None else np.zeros(2)), hold])
            d.dynamics.step(dt, command, None)
            if d.alt <= 0.0 and not d.armed:
                d.dynamics.stop_on_ground()
            d.E = d.E - ctrl.K_chg * dt if d.armed else min(comp.E_full, d.E + cfg.rota.charge_rate * dt)
            if d.state.fsm.covers:
                min_E = min(min_E, d.E)
            d.message = _state(d, t, fingerprint, spec, response, holder)
            watch.state(d.message, t)
    return Trace(
        t=np.arange(steps) * dt, J=out_J, gamma=gamma, searching=out_search, airborne=out_air, in_force=out_force,
        landings=landings, min_E=float(min_E),
    )


def _velocity(
    d: _Drone, drones: list[_Drone], flying: list[_Drone], holder: list[str | None], targets: list[np.ndarray],
    grid, search, team: SearchGlobals, covering_ids: set[str], seekers: list[str], phi: np.ndarray, rules: Rules,
    response: Response, cfg: Deployment,
) -> np.ndarray | None:
    """As the companion's ``velocity``, with everything known exactly."""
    f = d.state.fsm
    d.au = 0.0
    if not f.covers or not d.commanded:
        d.step = None
        return None
    near = [o for o in drones if o is not d and np.linalg.norm(o.p - d.p) <= 2 * search.R]
    cutting = [o for o in near if o.state.fsm.covers]
    avoid = [o for o in near if o in flying]
    reserved = [o.pad for o in near if o.state.fsm in (Fsm.RETURNING, Fsm.LANDING)]  # as the companion keeps off them
    stops = np.array(
        [response.stopping_point(o.p, o.dynamics.velocity[:2]) if o.state.fsm.covers else o.p for o in avoid] + reserved
    ).reshape(-1, 2)
    window = grid.window(d.p, search.R)
    held = [targets[o] for o, h in enumerate(holder) if h == d.id]
    counted: Literal["searching", "covering", "none"] = (
        "searching" if d.id in seekers else "covering" if d.id in covering_ids else "none"
    )
    last = d.step
    situation = Situation(
        p=d.p.copy(), E=d.E, K_chg=cfg.controller.K_chg, pad=d.pad, avoid=np.array([o.p for o in avoid] + reserved).reshape(-1, 2),
        cut=np.array([o.p for o in cutting]).reshape(-1, 2), ties=np.array([o.id < d.id for o in cutting], dtype=bool),
        phi=(window, phi[window.slices]),
        target=d.pad if f is Fsm.RETURNING else None if f is Fsm.HOLDING else (held[0] if held else None),
        counted=counted, previous_xi=last.xi if last else 0.0, previous_a2=last.a2 if last else 0.0,
        previous_au=d.message.au if d.message is not None else 0.0, v=d.dynamics.velocity[:2].copy(), response=response,
        avoid_stops=stops,
        # as the companion's Neighbours give them: the motion of the drones flown, failing ways home
        avoid_vel=_flown(avoid, [o.dynamics.velocity[:2] for o in avoid], len(reserved)),
        avoid_cmd=_flown(avoid, [o.cmd for o in avoid], len(reserved)),
        ways_home=np.array([
            [o.p, o.pad] for o in avoid if o.step is not None and o.step.certificate.h_chg is not None
            and o.step.certificate.h_chg < -gauge_step(cfg.companion.E_full)
        ]).reshape(-1, 2, 2),
        giving_way=last.gave_way if last is not None else False,
    )
    d.step = step = control_step(
        d.qp, grid, search, team, situation, cfg.controller.certify_margin,
        home_radius=rules.home_radius if f is Fsm.RETURNING else None,
    )
    u = np.zeros(2) if f is Fsm.HOLDING else step.solution.u
    d.au = float(step.a @ u) if step.a is not None else 0.0
    return u


def _flown(avoid: list[_Drone], values: list[np.ndarray], reserved: int) -> np.ndarray:
    """``values`` of the drones flown by their companions (covering ground), 0 for the others
    and for the ``reserved`` pads after them."""
    flown = [v if o.state.fsm.covers else np.zeros(2) for o, v in zip(avoid, values, strict=True)]
    return np.array(flown + [np.zeros(2)] * reserved).reshape(-1, 2)


def _state(d: _Drone, t: float, fingerprint: str, spec, response: Response, holder: list[str | None]) -> DroneState:
    d.seq += 1
    s = d.step
    return DroneState(
        field=fingerprint, t=t, id=d.id, seq=d.seq, pos=(float(d.p[0]), float(d.p[1])), alt=d.alt,
        vel=(float(d.dynamics.velocity[0]), float(d.dynamics.velocity[1])), E=d.E, fsm=d.state.fsm,
        delta=int(d.id in holder and d.state.fsm is Fsm.AIRBORNE),
        cert=s.certificate if s is not None else Certificate(h_J_share=0.0), loop_period=0.0,
        xi=s.xi if s else 0.0, a2=s.a2 if s else 0.0, au=d.au, search=spec, tau=response.tau,
        cmd=(float(d.cmd[0]), float(d.cmd[1])),
    )
