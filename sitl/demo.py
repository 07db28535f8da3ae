"""``python -m gammawatch.sitl demo``: the whole system on this machine, one process per part.

A ground station, N simulated vehicles (built-in, or ArduPilot or PX4 SITL with ``--autopilot
ardupilot|px4``) and N companions run as separate processes talking real Zenoh and real
MAVLink on loopback, from one deployment file written to the work directory. The demo
prints the team's state every few seconds, runs until Ctrl-C or ``--duration``, lands the
drones, stops everything and reports the mission figures, read back from the ground
station's mission record.

Plain, it runs without credentials on loopback, and says so. With ``--secure`` it makes fresh
credentials in the work directory (``ground_station keys``) and every process loads its own
role's deployment: mutual TLS on the station's endpoint and its access control (docs/security.md).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from gammawatch.config import Deployment, DroneSection, dumps, load
from gammawatch.errors import ConfigError
from gammawatch.ground_station.keys import make_credentials

from .mission_figures import certificate_text, custody_text, drops_text, figures_from_record, safety_text, status_line
from .ports import free_port
from .processes import die_with_parent
from .vehicles import px4
from .vehicles.dynamics import DynamicsConfig
from .vehicles.layout import Layout

# mAh of the simulated pack (gammawatch.sitl.swarm.MISSION_PARAMS["BATT_CAPACITY"])
PACK_MAH = 5000.0


CHARGE_PER_DRAIN = 2.0  # the simulated pads charge twice as fast as flight drains
# s of a take-off and a landing of the built-in vehicles, from their records (take-offs 2.1–2.6 s,
# landings 2.9–3.7 s, in the 3- and 5-drone demos): the deployment's default (15 s, for real
# vehicles) made the planner's fleet simulation 21 % more pessimistic than the flying mission
BUILTIN_TURNAROUND_S = 6.0


def pack_rates(cfg: Deployment) -> tuple[float, float]:
    """(drain, charge) in mAh/s for the simulated pack: the drain is the config's K_chg (E/s,
    with E_full at 100 %), the charge twice that, so that a cycle takes about 1.5 flights."""
    drain = cfg.controller.K_chg / cfg.companion.E_full * PACK_MAH
    return drain, CHARGE_PER_DRAIN * drain


def demo_deployment(drones: int, workdir: Path, speed: float, base: Deployment | None = None) -> Deployment:
    """The demo's deployment: defaults, free loopback ports, pads along the southern edge.

    ``speed`` scales the battery: K_chg (and so the simulated drain and charge) ``speed``
    times the paper's, so that a charging cycle fits in a short run.
    """
    base = base or Deployment()
    layout = Layout.along_edge_of(base, drones)
    ctrl = msgspec.structs.replace(base.controller, K_chg=base.controller.K_chg * speed)
    return msgspec.structs.replace(
        base,
        controller=ctrl,
        # the rota plans with the pads' real charge rate
        rota=msgspec.structs.replace(base.rota, charge_rate=CHARGE_PER_DRAIN * ctrl.K_chg),
        drones=tuple(
            # the demo flies the simulator's camera by name: a deployment without the key has none;
            # each drone keeps the camera model and detector of the given deployment's first drone
            DroneSection(
                id=f"d{k + 1}", pad=(pad.x, pad.y), mavlink=f"udpin://127.0.0.1:{free_port(socket.SOCK_DGRAM)}",
                camera="sim", camera_model=base.drones[0].camera_model, detector=base.drones[0].detector,
            )
            for k, pad in enumerate(layout.pads)
        ),
        zenoh=msgspec.structs.replace(base.zenoh, listen=(f"tcp/127.0.0.1:{free_port()}",)),
        ground=msgspec.structs.replace(
            base.ground, snapshot_path=str(workdir / "phi.snapshot"), record_path=str(workdir / "mission.sqlite"),
        ),
    )


def staggered_charges(cfg: Deployment) -> list[float]:
    """Packs (%) spread over the flight band, so that the drones charge in turn, not all at once."""
    full = cfg.controller.E_max / cfg.companion.E_full * 100.0
    band = full - cfg.controller.E_min / cfg.companion.E_full * 100.0
    n = len(cfg.drones)
    return [full - band * k / n for k in range(n)]


@dataclass
class Processes:
    """The processes of one demo; stops them in the safe order."""

    workdir: Path
    processes: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, name: str, *args: str, prefix: tuple[str, ...] = (), env: dict[str, str] | None = None) -> None:
        """``python args`` as ``name`` (its log ``name.log``); ``prefix``: a launcher it runs under
        (``nsenter …``), ``env``: its environment instead of this one's."""
        log = (self.workdir / f"{name}.log").open("ab")  # a restart carries the log on
        self.processes[name] = subprocess.Popen(
            [*prefix, sys.executable, *args], stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env,
            # die_with_parent only calls a prctl looked up beforehand, taking no lock (sitl.processes)
            preexec_fn=die_with_parent,  # noqa: PLW1509
        )

    def dead(self) -> list[str]:
        return [name for name, p in self.processes.items() if p.poll() is not None]

    def stop(self, names: list[str], timeout: float) -> None:
        for name in names:
            p = self.processes.get(name)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for name in names:
            p = self.processes.get(name)
            if p is None:
                continue
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                with contextlib.suppress(OSError):
                    print(f"  {name} did not stop in {timeout:g} s: killed", flush=True)
                p.wait()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--drones", type=int, default=3, help="team size (default 3)")
    parser.add_argument("--duration", type=float, help="seconds to run (default: until Ctrl-C)")
    parser.add_argument("--autopilot", choices=("builtin", "ardupilot", "px4"), default="builtin")
    parser.add_argument(
        "--response", choices=("first", "second"), default="first",
        help="built-in vehicles' velocity response: first order (default) or second order with overshoot (PX4-like)",
    )
    parser.add_argument(
        "--estimate-bias", type=float, default=0.0, metavar="M/S",
        help="built-in vehicles' velocity estimate drifts by this RMS per axis, flown as u - b (PX4 SIH-like: 0.05, 0.07 in norm); "
        "without --config the companions fly against it (companion.response.max_bias_correction); default 0",
    )
    parser.add_argument("--config", type=Path, help="a deployment to start from (its ports and pads are replaced)")
    parser.add_argument(
        "--battery-speed", type=float, default=1.0,
        help="drain and charge this many times faster than the paper's K_chg (default 1)",
    )
    parser.add_argument(
        "--gamma", type=_level, default=None, metavar="auto|G",
        help="the level to fly: G (negative), or auto for the level the planner measures this fleet holds "
        "(python -m gammawatch.ground_station plan); default: the config's",
    )
    parser.add_argument("--workdir", type=Path, help="logs, config and mission record (default: a new temporary one)")
    parser.add_argument("--json", type=Path, help="write the mission figures as JSON here")
    parser.add_argument("--status-every", type=float, default=5.0, help="seconds between status lines")
    parser.add_argument(
        "--secure", action="store_true",
        help="fresh credentials in the work directory: mutual TLS and the station's access control for every process",
    )


def _level(text: str) -> str | float:
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--gamma must be auto or a negative number, got {text!r}") from None
    if not (value < 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"--gamma must be auto or a negative number, got {text!r}")
    return value


def with_level(cfg: Deployment, gamma: str | float | None) -> Deployment:
    """``cfg`` flying ``gamma``: as given, the planner's level for this fleet (``auto``), or its own."""
    if gamma is None:
        return cfg
    if gamma == "auto":
        from gammawatch.ground_station.plan import measure

        objects = len(cfg.sim.objects) if any(d.camera == "sim" for d in cfg.drones) else 0
        print(f"  planning the level for {len(cfg.drones)} drones and {objects} object(s) (a fast simulation)", flush=True)
        level = measure(cfg, objects, progress=lambda line: print(f"    {line}", flush=True))
        print(f"  flying the planner's level γ = {level.gamma:.2f} (J ≥ it in {level.share:.1%} of the planned ticks)", flush=True)
        gamma = round(level.gamma, 3)
    assert isinstance(gamma, float)
    return msgspec.structs.replace(cfg, search=msgspec.structs.replace(cfg.search, gamma=gamma))


def run(args: argparse.Namespace) -> int:
    try:
        if args.drones < 1:
            raise ConfigError(f"--drones must be at least 1, got {args.drones}")
        if args.duration is not None and not args.duration > 0:
            raise ConfigError(f"--duration must be positive, got {args.duration}")
        if not 0.0 <= args.estimate_bias <= 1.0:
            raise ConfigError(f"--estimate-bias must be in [0, 1] m/s, got {args.estimate_bias}")
        if not args.battery_speed > 0:
            raise ConfigError(f"--battery-speed must be positive, got {args.battery_speed}")
        workdir = args.workdir or Path(tempfile.mkdtemp(prefix="gammawatch-demo-"))
        workdir.mkdir(parents=True, exist_ok=True)
        if (workdir / "mission.sqlite").exists():
            # a second mission in the same record would mix two missions' figures
            raise ConfigError(f"{workdir} already holds a mission record: choose another --workdir")
        base = load(args.config) if args.config is not None else None
        cfg = demo_deployment(args.drones, workdir, args.battery_speed, base)
        if args.autopilot == "builtin":  # the rota and the planner plan with the vehicles' own turnaround
            cfg = msgspec.structs.replace(cfg, rota=msgspec.structs.replace(cfg.rota, turnaround_s=BUILTIN_TURNAROUND_S))
        if args.autopilot == "builtin" and args.estimate_bias > 0 and base is None:
            # the built-in defaults, with the simulated drift answered as PX4 SIH's is (below)
            r = msgspec.structs.replace(cfg.companion.response, max_bias_correction=px4.BIAS_CORRECTION)
            cfg = msgspec.structs.replace(cfg, companion=msgspec.structs.replace(cfg.companion, response=r))
            print(f"  drifting estimates: companion.response.max_bias_correction = {px4.BIAS_CORRECTION:g} (docs/design.md §6)", flush=True)
        if args.autopilot == "builtin" and args.response == "second" and base is None:
            # the built-in defaults, told what the simulated loop overshoots: a reversal at u_max
            # adds twice a step's share (docs/design.md §6), assumed until the companions read it
            r = cfg.companion.response
            r = msgspec.structs.replace(r, overshoot=min(r.max_overshoot, 2.0 * DynamicsConfig(response="second").step_overshoot))
            cfg = msgspec.structs.replace(cfg, companion=msgspec.structs.replace(cfg.companion, response=r))
            print(f"  overshooting vehicles: companion.response.overshoot = {r.overshoot:.3g} (docs/design.md §6)", flush=True)
        cfg = with_level(cfg, args.gamma)
        if args.autopilot == "px4":  # PX4 SITL sends to ports of its own
            cfg = msgspec.structs.replace(cfg, drones=tuple(
                msgspec.structs.replace(d, mavlink=px4.connection_url(k)) for k, d in enumerate(cfg.drones)
            ))
            if base is None:  # the built-in defaults, with SIH's drifting estimate answered
                r = px4.sih_response(cfg.companion.response)
                cfg = msgspec.structs.replace(cfg, companion=msgspec.structs.replace(cfg.companion, response=r))
                print(f"  PX4 SIH: companion.response.velocity_error_window_s = {r.velocity_error_window_s:g}, "
                      f"velocity_error_hold_s = {r.velocity_error_hold_s:g}, max_bias_correction = {r.max_bias_correction:g} "
                      "(docs/px4.md)", flush=True)
        config_path = workdir / "demo.toml"
        config_path.write_text(dumps(cfg))
        # each process's own deployment: the one above, or its role's with its own credentials
        configs = {name: config_path for name in ("ground", *(d.id for d in cfg.drones))}
        if args.secure:
            configs = make_credentials(cfg, workdir / "keys")
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    drain, charge = pack_rates(cfg)
    team = Processes(workdir)
    print(f"gammawatch demo: {args.drones} drones ({args.autopilot}), work directory {workdir}", flush=True)
    if args.secure:
        print(f"  secured: mutual TLS on {load(configs['ground']).zenoh.listen[0]}, the station's access control, "
              f"fresh credentials in {workdir / 'keys'}", flush=True)
    else:
        print(f"  without credentials: Zenoh on loopback ({cfg.zenoh.listen[0]}), unauthenticated; --secure for mTLS "
              "and access control", flush=True)
    stop = False

    def on_signal(*_: object) -> None:
        nonlocal stop
        stop = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    companions = [f"companion-{d.id}" for d in cfg.drones]
    started = time.monotonic()
    try:
        team.start("ground_station", "-m", "gammawatch.ground_station", "--config", str(configs["ground"]))
        team.start(  # the vehicles speak MAVLink only: no Zenoh, no credentials
            "vehicles", "-m", "gammawatch.sitl", "swarm", "--autopilot", args.autopilot, "--config", str(config_path),
            "--drain", f"{drain:g}", "--charge", f"{charge:g}", "--workdir", str(workdir / "sitl"),
            "--initial-charge", ",".join(f"{c:.1f}" for c in staggered_charges(cfg)),
            *(["--response", args.response, "--estimate-bias", f"{args.estimate_bias:g}"] if args.autopilot == "builtin" else []),
        )
        for d, name in zip(cfg.drones, companions, strict=True):
            team.start(name, "-m", "gammawatch.companion", "--config", str(configs[d.id]), "--drone", d.id)
        print(f"  config {config_path}; logs {workdir}/*.log; mission record {cfg.ground.record_path}", flush=True)
        print("  Ctrl-C lands the drones and stops everything", flush=True)
        next_status = started + args.status_every
        while not stop:
            now = time.monotonic()
            if args.duration is not None and now - started >= args.duration:
                break
            if dead := team.dead():
                print(f"  stopped early: {', '.join(dead)} exited (see its log)", flush=True)
                break
            if now >= next_status:
                print(f"  {now - started:6.0f} s  {status_line(cfg)}", flush=True)
                next_status += args.status_every
            time.sleep(0.2)
    finally:
        stopped_at = time.time()
        with contextlib.suppress(OSError):  # a closed stdout must not stop the shutdown
            print("shutting down: companions land their drones first", flush=True)
        team.stop(companions, timeout=45.0)
        team.stop(["vehicles", "ground_station"], timeout=15.0)
    figures = figures_from_record(cfg, time.monotonic() - started, stopped_at)
    print(f"  messages {drops_text(figures['drops_team'], figures['drops_station'])}", flush=True)
    print(f"  {certificate_text(cfg, figures)}", flush=True)
    print(f"  {safety_text(figures)}", flush=True)
    if figures.get("detection_time_s"):
        print(f"  custody: {custody_text(figures)}", flush=True)
    print(json.dumps(figures, indent=2))
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    unclean = {n: p.returncode for n, p in team.processes.items() if p.returncode not in (0, -signal.SIGTERM)}
    if unclean:
        print(f"processes that did not stop cleanly: {unclean}", file=sys.stderr)
    return 1 if unclean else 0
