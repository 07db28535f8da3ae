"""``python -m gammawatch.sitl vehicles``: N built-in simulated ArduCopters on loopback, until Ctrl-C.

Also the home of the options every launcher shares (field, pads, origin, altitude), so that
``swarm --autopilot builtin`` and ``swarm --autopilot ardupilot`` read them the same way.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from gammawatch.config import Deployment, Origin, load
from gammawatch.errors import ConfigError
from gammawatch.field import Field

from . import ardupilot
from .battery import BatteryConfig
from .dynamics import DynamicsConfig
from .layout import DEFAULT_FIELD, Layout
from .server import ServerConfig, VehicleServer
from .vehicle import VehicleConfig


def _floats(text: str, count: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be {count} comma-separated numbers, got {text!r}") from None
    if len(values) != count:
        raise argparse.ArgumentTypeError(f"{what} must be {count} comma-separated numbers, got {text!r}")
    return values


def add_layout_arguments(parser: argparse.ArgumentParser) -> None:
    f, o = DEFAULT_FIELD, Origin()
    parser.add_argument(
        "--config",
        metavar="TOML",
        help="a deployment config: its field, origin, pads, altitude and each drone's MAVLink URL "
        "(then --drones, --field, --origin, --altitude and --base-port are ignored)",
    )
    parser.add_argument("--drones", type=int, default=3, help="number of vehicles (default 3)")
    parser.add_argument(
        "--field",
        type=lambda s: _floats(s, 4, "--field"),
        default=(f.x_min, f.x_max, f.y_min, f.y_max),
        metavar="XMIN,XMAX,YMIN,YMAX",
        help="the field in local ENU metres (default %(default)s); pads go along its southern edge (then its northern) "
        "(write --field=-3,3,-2,2: a value that starts with a minus needs the =)",
    )
    parser.add_argument(
        "--origin",
        type=lambda s: _floats(s, 3, "--origin"),
        default=(o.lat, o.lon, o.alt),
        metavar="LAT,LON,ALT",
        help="geodetic point of the field's origin (default %(default)s)",
    )
    parser.add_argument("--altitude", type=float, default=1.2, help="mission altitude in m (default 1.2)")
    parser.add_argument(
        "--base-port",
        type=int,
        default=ardupilot.SITL_BASE_PORT,
        help="vehicle k serves MAVLink on TCP 127.0.0.1:BASE+10k (default %(default)s, as SITL)",
    )


def deployment_from_args(args: argparse.Namespace) -> Deployment | None:
    return load(args.config) if args.config else None


def layout_from_args(args: argparse.Namespace) -> Layout:
    deployment = deployment_from_args(args)
    if deployment is not None:
        return Layout.from_deployment(deployment)
    x_min, x_max, y_min, y_max = args.field
    field = Field(x_min=x_min, x_max=x_max, y_min=y_min, y_max=y_max, res=DEFAULT_FIELD.res)
    origin = Origin(lat=args.origin[0], lon=args.origin[1], alt=args.origin[2])
    return Layout.along_edge(args.drones, field=field, origin=origin, altitude=args.altitude)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_layout_arguments(parser)
    add_builtin_arguments(parser)


def add_builtin_arguments(parser: argparse.ArgumentParser) -> None:
    b = BatteryConfig()
    group = parser.add_argument_group("built-in simulator")
    group.add_argument("--ekf-settle", type=float, default=2.0, help="seconds before arming is allowed (default 2)")
    group.add_argument(
        "--drain", type=float, default=b.drain_mah_per_s,
        help="mAh/s in flight (default %(default)s); also what ArduPilot SITL's pad charger drains",
    )
    group.add_argument("--charge", type=float, default=b.charge_mah_per_s, help="mAh/s on the pad (default %(default)s)")
    group.add_argument(
        "--initial-charge", type=lambda text: tuple(float(p) for p in text.split(",")), default=(),
        metavar="P0,P1,...", help="state of charge (%%) of each vehicle at start (default: 90 for all)",
    )
    group.add_argument("--tick-hz", type=float, default=100.0, help="simulation loop rate (default 100)")
    group.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    group.add_argument(
        "--response", choices=("first", "second"), default="first",
        help="velocity response: first order (ArduCopter-like, default) or second order with overshoot (PX4-like)",
    )
    group.add_argument(
        "--estimate-bias", type=float, default=0.0, metavar="M/S",
        help="RMS per axis of a wandering bias of the reported velocity, which the vehicle's loop flies as u - b "
        "(PX4 SIH-like: 0.05, 0.07 m/s RMS in norm; default 0, none)",
    )


def serve_builtin(layout: Layout, args: argparse.Namespace, params: tuple[tuple[str, float], ...] = ()) -> int:
    """Run the built-in vehicles for ``layout`` (ArduCopter parameters ``params``) until SIGINT/SIGTERM."""
    battery = BatteryConfig(drain_mah_per_s=args.drain, charge_mah_per_s=args.charge)
    vehicle = VehicleConfig(
        dynamics=DynamicsConfig(response=args.response, estimate_bias=args.estimate_bias), battery=battery, ekf_settle_s=args.ekf_settle,
        params=params, initial_charge=args.initial_charge,
    )
    deployment = deployment_from_args(args)
    links = tuple(d.mavlink for d in deployment.drones) if deployment else ()
    server = VehicleServer(layout, vehicle, ServerConfig(args.base_port, args.tick_hz, args.seed, links))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with server:
        for k, url in enumerate(server.urls):
            pad = layout.pads[k]
            print(f"vehicle {k} (sysid {k + 1}) pad ({pad.x:+.2f}, {pad.y:+.2f}): {url}", flush=True)
        while not stop.wait(0.5):
            if not server.running:  # its traceback is on stderr already
                print("sitl vehicles: the simulation loop died", file=sys.stderr)
                return 1
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        return serve_builtin(layout_from_args(args), args)
    except ConfigError as error:
        print(f"sitl vehicles: {error}", file=sys.stderr)
        return 2
