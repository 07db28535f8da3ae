"""``python -m gammawatch.ground_station plan --config FILE``: which level a fleet will hold, before it flies.

For a deployment (field, R, u_max, rates, battery drain and charge, pads, drones) it reports:

* the duty cycle ``t_flight / (t_flight + t_charge + t_turnaround)``, the number of drones it
  keeps up on average and, less those that surveil, searching;
* the sweep bound for them at u_max (docs/design.md §7): what no team of that size can beat;
* **the level the mission will hold**: flown, not computed. The planned team flies the mission
  in ``gammawatch.sitl.fleet`` (the mission's own rules, charging included, faster than real
  time, perfect information) at a trial level; the level is the J it keeps in 95 % of its ticks
  once the planned team is first up. The planner starts at the sweep bound and lowers the trial
  to what was kept until the mission keeps its own trial (docs/design.md §7);
* with ``--gamma G``, the smallest fleet (pads laid as the demo lays them) that holds G.

The station itself never runs this: only the command loads the simulator.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import msgspec

from gammawatch.certificate import J_bound, sweep_bound
from gammawatch.config import Deployment, DroneSection, load
from gammawatch.errors import ConfigError

from .rota import Duty

HELD = 0.95  # the share of ticks a level must be kept in
TRIALS = 8  # trial levels at most, per fleet, on the way down
REFINE = 4  # trials between the level kept and the one missed above it: 1/16 of the gap is left


@dataclass(frozen=True, slots=True)
class Level:
    """What one fleet holds: the level and how its search for it went."""

    drones: int
    gamma: float  # the level found: the mission flown at it keeps J ≥ gamma in ≥ 95 % of its ticks
    share: float  # of ticks with J ≥ gamma, once the planned team was first up
    trials: tuple[tuple[float, float], ...]  # (trial level, share kept) in the order flown
    # drones covering ground and searching on average, as the mission at that level flew
    # (once the planned team was first up): the duty cycle's count, measured
    airborne: float = math.nan
    searching: float = math.nan


@dataclass(frozen=True, slots=True)
class Plan:
    drones: int
    objects: int
    t_flight: float
    t_charge: float
    t_turnaround: float
    duty: float
    airborne: float  # drones up, on average
    searching: float  # of them searching
    J_ub: float | None  # the sweep bound for round(searching) drones at u_max
    level: Level
    fleet_for: int | None = None  # the smallest fleet that holds the requested level
    requested: float | None = None

    def table(self) -> str:
        rows = [
            ("drones / objects", f"{self.drones} / {self.objects}"),
            ("flight, charge, turnaround", f"{self.t_flight:.0f} s, {self.t_charge:.0f} s, {self.t_turnaround:.0f} s"),
            ("duty cycle", f"{self.duty:.2f}"),
            ("up on average / searching", f"{self.airborne:.2f} / {self.searching:.2f}"),
            ("  as flown", f"{self.level.airborne:.2f} / {self.level.searching:.2f}"),
            ("sweep bound (optimistic)", "-" if self.J_ub is None else f"{self.J_ub:.2f}"),
            ("level held (flown)", f"{self.level.gamma:.2f}, J ≥ it in {self.level.share:.1%} of ticks"),
        ]
        if self.requested is not None:
            fleet = "more than the planner tried" if self.fleet_for is None else f"{self.fleet_for} drones"
            rows.append((f"fleet for γ = {self.requested:g}", fleet))
        width = max(len(name) for name, _ in rows)
        return "\n".join(f"  {name:<{width}}  {value}" for name, value in rows)


def team_up(cfg: Deployment) -> int:
    """The planned team: the number of drones the duty cycle keeps up, at least one."""
    return max(1, math.floor(Duty.of(cfg).airborne))


def horizon(cfg: Deployment) -> float:
    """Simulated seconds per trial: two cycles after the team is first up, and a minute at least."""
    return max(60.0, 3.0 * Duty.of(cfg).cycle)


def measure(cfg: Deployment, objects: int, duration: float | None = None, progress=None) -> Level:
    """The level ``cfg``'s fleet holds (``fly`` at trial levels from the sweep bound down)."""
    from gammawatch.sitl.fleet import fly  # the simulator, loaded only by this command

    duration = duration or horizon(cfg)
    team, searching = team_up(cfg), max(1, round(Duty.of(cfg).airborne) - objects)
    s, u_max = cfg.search.params(), cfg.controller.u_max or cfg.ground.max_speed
    floor = -J_bound(cfg.field.grid().area, s)
    trial = max(sweep_bound(cfg.field.grid().area, searching, s.R, u_max, s.b, s.rates.growth), floor)
    trial = min(trial, -0.05)
    trials: list[tuple[float, float]] = []
    flown: dict[float, tuple[float, float]] = {}  # trial level → (covering, searching) on average

    def fly_at(level: float):
        trace = fly(cfg, level, duration, objects=objects)
        ticks = trace.after_team_up(team)
        flown[level] = float(trace.airborne[ticks].mean()), float(trace.searching[ticks].mean())
        return trace

    for _ in range(TRIALS):
        trace = fly_at(trial)
        share = trace.share_held(team)
        trials.append((trial, share))
        if progress is not None:
            progress(f"{len(cfg.drones)} drones at γ = {trial:.2f}: J ≥ γ in {share:.1%} of ticks")
        if share >= HELD:
            break
        # the mission kept this much in 95 % of its ticks: try just below it (a laxer level
        # asks less of the search, so what is kept falls a little too)
        trial = max(floor, min(trace.level(team, HELD), trial) - 0.05 * abs(trial))
    for _ in range(REFINE if trials[-1][1] >= HELD and len(trials) > 1 else 0):
        # halve the gap between the highest trial kept and the lowest missed above it
        kept = max(g for g, sh in trials if sh >= HELD)
        missed = min(g for g, sh in trials if sh < HELD and g > kept)
        trial = 0.5 * (kept + missed)
        share = fly_at(trial).share_held(team)
        trials.append((trial, share))
        if progress is not None:
            progress(f"{len(cfg.drones)} drones at γ = {trial:.2f}: J ≥ γ in {share:.1%} of ticks")
    passed = [(g, sh) for g, sh in trials if sh >= HELD]
    gamma, share = max(passed) if passed else trials[-1]
    up, seeking = flown[gamma]
    return Level(
        drones=len(cfg.drones), gamma=gamma, share=share, trials=tuple(trials), airborne=up, searching=seeking,
    )


def with_fleet(cfg: Deployment, n: int) -> Deployment:
    """``cfg`` with ``n`` drones (ids d1 … dn) on pads laid as the demo lays them (``Layout.along_edge``)."""
    from gammawatch.sitl.vehicles.layout import Layout

    layout = Layout.along_edge_of(cfg, n)
    drones = tuple(
        DroneSection(id=f"d{k + 1}", pad=(pad.x, pad.y), mavlink=f"udpin://127.0.0.1:{14540 + k}")
        for k, pad in enumerate(layout.pads)
    )
    return msgspec.structs.replace(cfg, drones=drones)


def plan(cfg: Deployment, objects: int = 1, gamma: float | None = None, max_drones: int = 12, progress=None) -> Plan:
    d = Duty.of(cfg)
    searching = max(0.0, d.airborne - objects)
    s, u_max = cfg.search.params(), cfg.controller.u_max or cfg.ground.max_speed
    area = cfg.field.grid().area
    J_ub = sweep_bound(area, round(searching), s.R, u_max, s.b, s.rates.growth) if round(searching) >= 1 else None
    level = measure(cfg, objects, progress=progress)
    fleet_for = None
    if gamma is not None:
        from gammawatch.sitl.fleet import fly  # the simulator, loaded only by this command

        for n in range(1, max_drones + 1):
            try:
                bigger = with_fleet(cfg, n)
            except ConfigError:  # no room for more pads along the edge
                break
            if n == len(cfg.drones) and level.gamma >= gamma:
                fleet_for = n
                break
            share = fly(bigger, gamma, horizon(bigger), objects=objects).share_held(team_up(bigger))
            if progress is not None:
                progress(f"{n} drones at γ = {gamma:g}: J ≥ γ in {share:.1%} of ticks")
            if share >= HELD:
                fleet_for = n
                break
    return Plan(
        drones=len(cfg.drones), objects=objects, t_flight=d.t_flight, t_charge=d.t_charge, t_turnaround=d.t_turnaround,
        duty=d.duty, airborne=d.airborne, searching=searching, J_ub=J_ub, level=level,
        fleet_for=fleet_for, requested=gamma,
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="the deployment to plan")
    parser.add_argument("--objects", type=int, default=1, help="objects under surveillance (default 1)")
    parser.add_argument("--gamma", type=float, help="a level to size the fleet for")
    parser.add_argument("--json", type=Path, help="write the plan as JSON here")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load(args.config)
        if args.objects < 0:
            raise ConfigError(f"--objects must be ≥ 0, got {args.objects}")
        if args.objects > len(cfg.sim.objects):
            raise ConfigError(f"--objects {args.objects}: the deployment places {len(cfg.sim.objects)} ([[sim.objects]])")
        if args.gamma is not None and not (args.gamma < 0 and math.isfinite(args.gamma)):
            raise ConfigError(f"--gamma must be a negative level, got {args.gamma}")
    except ConfigError as exc:
        print(f"plan: {exc}", file=sys.stderr)
        return 2
    print(f"planning {args.config}: each trial flies the mission in simulation ({horizon(cfg):.0f} s)", flush=True)
    result = plan(cfg, args.objects, args.gamma, progress=lambda line: print(f"  {line}", flush=True))
    print(result.table())
    if args.json is not None:
        args.json.write_text(json.dumps(dataclasses.asdict(result), indent=2) + "\n")
    return 0
