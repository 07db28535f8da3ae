"""``python -m gammawatch.sitl swarm --autopilot builtin|ardupilot|px4 --drones N``: a team of simulated copters.

Both autopilots get the same layout (homes on the drones' pads), the same mission parameters and
the same connection scheme: vehicle ``k`` is ``tcpout://127.0.0.1:5760+10k`` for MAVSDK, or with
``--config`` the URL its drone has in the deployment (``udpin://`` makes SITL's SERIAL0 a UDP
client of that port, ``--serial0 udpclient:127.0.0.1:P``).

``ardupilot`` runs one ArduCopter SITL process per drone (``-I k``, its own working directory, a
parameter file with SYSID_THISMAV = k+1) and a pad charger per drone on SITL's SERIAL1
(TCP 5762+10k): SITL's battery never charges by itself and drains as its physics draw, so the
charger charges it on the pad at ``--charge`` and drains it in flight at ``--drain`` (mAh/s of
BATT_CAPACITY, as the built-in simulator takes them). ArduPilot SITL binds every interface: on a
shared network run the whole thing inside ``unshare -n`` (as the tests do).

``px4`` runs one PX4 SITL process per drone with the SIH quadcopter (``px4_swarm``).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import tempfile
import threading
from pathlib import Path
from urllib.parse import urlsplit

from gammawatch.errors import ConfigError

from . import px4_swarm
from .instances import Instances, SitlNotFound, Swarm, find_binary
from .vehicles import ardupilot
from .vehicles.charger import ChargerConfig, PadCharger
from .vehicles.cli import add_builtin_arguments, add_layout_arguments, deployment_from_args, layout_from_args, serve_builtin
from .vehicles.layout import Layout

# What gammawatch's mission sets on every vehicle, whichever the autopilot: a companion that dies
# leaves its drone hovering within a second; the autopilot's own battery failsafe only lands as
# a last resort, since Algorithm 1 brings drones home; the companions are not GCSs; an RTL
# stays at the mission altitude instead of climbing to ArduCopter's 15 m over a 4 m field.
MISSION_PARAMS: dict[str, float] = {
    "GUID_TIMEOUT": 1.0,
    "RTL_ALT": 0,
    "BATT_MONITOR": 4,
    "BATT_CAPACITY": 5000,
    "BATT_LOW_MAH": 0,
    "BATT_FS_LOW_ACT": 0,
    "BATT_CRT_MAH": 250,
    "BATT_FS_CRT_ACT": 1,
    "FS_GCS_ENABLE": 0,
}

NOT_FOUND = """\
ArduCopter SITL was not found: set ARDUPILOT_SITL to the arducopter binary, or put it on PATH.
To get a binary, build ArduCopter for the SITL board as ArduPilot's developer documentation on
building SITL describes, or use one you already have. When the binary sits in its ArduPilot
source tree, the swarm also reads that tree's default copter parameters.
Or run the built-in simulator instead: --autopilot builtin"""


def find_arducopter() -> Path:
    """The ArduCopter SITL binary: $ARDUPILOT_SITL, else ``arducopter`` on PATH."""
    return find_binary("ARDUPILOT_SITL", "arducopter", NOT_FOUND)


def copter_defaults(binary: Path) -> list[Path]:
    """ArduPilot's SITL defaults for a quad, when the binary sits in an ArduPilot checkout."""
    for parent in binary.parents:
        parm = parent / "Tools" / "autotest" / "default_params" / "copter.parm"
        if parm.is_file():
            return [parm]
    return []


class ArduPilotSwarm(Swarm):
    """N ArduCopter SITL instances with their pads; ``with`` it, or ``start()`` and ``stop()``.

    The instances also end when the thread that started them dies (PR_SET_PDEATHSIG), so
    start the swarm from a thread that lives as long as it, such as the main one.
    """

    def __init__(
        self,
        layout: Layout,
        binary: Path,
        workdir: Path,
        model: str = "quad",
        speedup: float = 1.0,
        charger: ChargerConfig = ChargerConfig(),
        links: tuple[str, ...] = (),
        initial_charge: tuple[float, ...] = (),
    ) -> None:
        if not speedup > 0:
            raise ConfigError(f"speedup must be positive, got {speedup}")
        if model not in ardupilot.SITL_FRAMES:
            raise ConfigError(f"SITL model {model!r}: the swarm flies one of {sorted(ardupilot.SITL_FRAMES)}")
        if not all(math.isfinite(c) and 0 <= c <= 100 for c in initial_charge):
            raise ConfigError(f"initial charges must be percentages in 0..100, got {initial_charge}")
        self.initial_charge = initial_charge
        if links and len(links) != len(layout.pads):
            raise ConfigError(f"{len(links)} links given for {len(layout.pads)} drones")
        self.links = links or tuple(ardupilot.connection_url(ardupilot.sitl_port(k)) for k in range(len(layout.pads)))
        self._serial0 = [self._serial0_device(k, url) for k, url in enumerate(self.links)]
        self.layout = layout
        self.binary = binary
        self.workdir = workdir
        self.model = model
        self.speedup = speedup
        self.charger = charger
        self.instances = Instances("arducopter.log")
        self.chargers: list[PadCharger] = []

    @property
    def processes(self) -> list:
        return self.instances.processes

    @property
    def urls(self) -> list[str]:
        return list(self.links)

    @staticmethod
    def _serial0_device(k: int, url: str) -> str | None:
        """SITL's --serial0 for a companion URL: None keeps SITL's own TCP 5760+10k."""
        parts = urlsplit(url)
        if parts.hostname != "127.0.0.1":
            raise ConfigError(f"drone {k}: {url!r}: SITL links stay on 127.0.0.1")
        if parts.scheme == "tcpout" and parts.port == ardupilot.sitl_port(k):
            return None
        if parts.scheme == "udpin":  # the companion listens: SITL sends to it
            return f"udpclient:127.0.0.1:{parts.port}"
        raise ConfigError(
            f"drone {k}: {url!r}: SITL instance {k} serves tcpout://127.0.0.1:{ardupilot.sitl_port(k)} "
            "or sends to a udpin:// URL"
        )

    def _param_file(self, k: int) -> Path:
        sitl = ardupilot.sitl_params(self.model)
        params = {**MISSION_PARAMS, **sitl, "SYSID_THISMAV": k + 1}
        path = self.workdir / str(k) / "gammawatch.parm"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(f"{name} {value:g}\n" for name, value in params.items()))
        return path

    def command(self, k: int) -> list[str]:
        pad = self.layout.pads[k]
        lat, lon, alt = self.layout.geodetic(pad.x, pad.y, 0.0)
        defaults = [*copter_defaults(self.binary), self._param_file(k)]
        serial0 = self._serial0[k]
        return [
            str(self.binary),
            "-I", str(k),
            "--model", self.model,
            "--speedup", f"{self.speedup:g}",
            "--home", f"{lat:.8f},{lon:.8f},{alt:.3f},{pad.yaw_deg:g}",
            "--defaults", ",".join(str(p) for p in defaults),
            "-w",  # wipe the stored parameters, so the defaults above are what it flies with
            *(["--serial0", serial0] if serial0 else []),
        ]

    def start(self) -> ArduPilotSwarm:
        try:
            for k in range(len(self.layout.pads)):
                self.instances.start(self.command(k), self.workdir / str(k))
                device = f"tcp:127.0.0.1:{ardupilot.sitl_port(k, offset=ardupilot.SITL_SERIAL1_OFFSET)}"
                initial = self.initial_charge[k] if k < len(self.initial_charge) else None
                self.chargers.append(PadCharger(device, k, self.layout, self.charger, initial_percent=initial).start())
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        for charger in self.chargers:
            charger.stop()
        self.instances.stop()
        self.chargers.clear()

    def __enter__(self) -> ArduPilotSwarm:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--autopilot", choices=("builtin", "ardupilot", "px4"), default="builtin")
    add_layout_arguments(parser)
    add_builtin_arguments(parser)
    group = parser.add_argument_group("ArduPilot and PX4 SITL")
    group.add_argument("--workdir", type=Path, help="one sub-directory per instance (default: a fresh temporary one)")
    group.add_argument("--model", default="quad", choices=sorted(ardupilot.SITL_FRAMES), help="SITL frame model (default quad)")
    group.add_argument("--speedup", type=float, default=1.0, help="SITL speed-up (default 1)")
    group.add_argument(
        "--pad-charge", type=float, default=None,
        help="%%/s charged on the pad (default: --charge over BATT_CAPACITY, 1 %%/s at the defaults)",
    )


def pad_charge_percent_per_s(args: argparse.Namespace) -> float:
    """The pad charger's rate: --pad-charge, else --charge (mAh/s, as the built-in simulator
    takes it, and as the demo passes it) over the mission's BATT_CAPACITY."""
    if args.pad_charge is not None:
        return args.pad_charge
    return args.charge / MISSION_PARAMS["BATT_CAPACITY"] * 100.0


def flight_drain_percent_per_s(args: argparse.Namespace) -> float:
    """The charger's drain in flight: --drain (mAh/s) over the mission's BATT_CAPACITY; 0 leaves
    the drain to SITL's own physics."""
    if not (math.isfinite(args.drain) and args.drain >= 0):
        raise ConfigError(f"--drain must be >= 0 mAh/s, got {args.drain}")
    return args.drain / MISSION_PARAMS["BATT_CAPACITY"] * 100.0


def charger_config(args: argparse.Namespace) -> ChargerConfig:
    """What the swarm's pad chargers do: charge at --charge (or --pad-charge), drain at --drain."""
    return ChargerConfig(
        percent_per_s=pad_charge_percent_per_s(args),
        drain_percent_per_s=flight_drain_percent_per_s(args),
        capacity_mah=MISSION_PARAMS["BATT_CAPACITY"],
    )


def _serve_ardupilot(layout: Layout, args: argparse.Namespace) -> int:
    if args.base_port != ardupilot.SITL_BASE_PORT:
        raise ConfigError(f"SITL instance k serves TCP {ardupilot.SITL_BASE_PORT}+10k: --base-port is for the built-in one")
    binary = find_arducopter()
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="gammawatch-sitl-"))
    deployment = deployment_from_args(args)
    links = tuple(d.mavlink for d in deployment.drones) if deployment else ()
    charger = charger_config(args)
    swarm = ArduPilotSwarm(layout, binary, workdir, args.model, args.speedup, charger, links, args.initial_charge)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"ArduCopter SITL {binary}, working directories under {workdir}", flush=True)
    if not copter_defaults(binary):
        print("note: ArduPilot's copter.parm is not next to the binary: SITL runs on its built-in defaults", flush=True)
    print("note: SITL listens on every interface; run inside `unshare -n` on a shared network", flush=True)
    capacity = f"{MISSION_PARAMS['BATT_CAPACITY']:g} mAh"
    if charger.drain_percent_per_s > 0:
        drain = (
            f"drains in flight at {charger.drain_percent_per_s:g} %/s (--drain {args.drain:g} mAh/s of {capacity}), "
            "set by the pad charger on SERIAL1; where SITL's own physics draw more (ArduCopter 4.6's quad: "
            "about 0.2 %/s hovering), or the charger's link is lost, it drains as they draw"
        )
    else:
        drain = "drains as SITL's physics draw current (ArduCopter 4.6's quad: about 0.2 %/s hovering): --drain 0"
    print(f"note: the battery {drain}; the pad charges it at {charger.percent_per_s:g} %/s", flush=True)
    print("note: an instance on TCP boots only once its companion connects (SITL's SERIAL0 waits)", flush=True)
    with swarm:
        if swarm.run_until(stop, layout, workdir):
            return 1
        for k, c in enumerate(swarm.chargers):
            print(
                f"charger {k}: {c.resets_sent} BATTERY_RESETs ({c.drain_resets} in flight, {c.refused} refused), "
                f"{c.drains_left} updates in flight left to SITL's own draw, {c.reconnects} reconnects", flush=True,
            )
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        layout = layout_from_args(args)
        if args.autopilot == "builtin":
            return serve_builtin(layout, args, tuple(MISSION_PARAMS.items()))
        if args.autopilot == "px4":
            return px4_swarm.serve(layout, args, MISSION_PARAMS["BATT_CAPACITY"])
        return _serve_ardupilot(layout, args)
    except (ConfigError, SitlNotFound) as error:
        print(f"sitl swarm: {error}", file=sys.stderr)
        return 2
