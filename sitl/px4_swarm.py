"""``swarm --autopilot px4``: one PX4 SITL process per drone, the SIH quadcopter, homes on the pads.

PX4's conventions (ports, environment, battery) are in ``vehicles.px4``. Vehicle k is
``udpin://127.0.0.1:14540+k`` for MAVSDK, fixed by PX4; with ``--config`` the deployment must
list exactly those URLs (``demo --autopilot px4`` writes them). PX4 binds every interface: on a
shared network run the whole thing inside ``unshare -n``, as the tests do.
"""

from __future__ import annotations

import argparse
import os
import signal
import tempfile
import threading
from pathlib import Path

from gammawatch.errors import ConfigError

from .instances import Instances, Swarm, find_binary
from .vehicles import px4
from .vehicles.cli import deployment_from_args
from .vehicles.layout import Layout

NOT_FOUND = """\
PX4 SITL was not found: set PX4_SITL to the px4 binary of a px4_sitl_default build
(build/px4_sitl_default/bin/px4), or put it on PATH. PX4's developer guide describes building
it (`make px4_sitl_default`; the SIH quadcopter needs no simulator installed).
Or run the built-in simulator instead: --autopilot builtin"""


def find_px4() -> Path:
    """The PX4 SITL binary: $PX4_SITL, else ``px4`` on PATH."""
    return find_binary("PX4_SITL", "px4", NOT_FOUND)


class PX4Swarm(Swarm):
    """N PX4 SITL instances; ``with`` it, or ``start()`` and ``stop()``."""

    def __init__(
        self, layout: Layout, binary: Path, workdir: Path, drain_mah_per_s: float, pack_mah: float, links: tuple[str, ...] = (),
    ) -> None:
        if not drain_mah_per_s > 0:
            raise ConfigError(f"--drain must be positive, got {drain_mah_per_s}")
        expected = tuple(px4.connection_url(k) for k in range(len(layout.pads)))
        if links and links != expected:
            raise ConfigError(
                f"PX4 SITL instance k sends to udpin://127.0.0.1:{px4.ONBOARD_REMOTE_BASE}+k: the deployment's "
                f"drones must have mavlink = {', '.join(expected)} (got {', '.join(links)})"
            )
        self.layout, self.binary, self.workdir = layout, binary, workdir
        self._urls = list(expected)
        self.params = px4.mission_params(drain_mah_per_s / pack_mah * 100.0)
        # the user's own PX4_PARAM_<NAME> win over the mission's (a flight log, a tuning to try): PX4
        # reads the environment, so only the launcher's defaults for the others are passed
        self.overrides = px4.user_params(os.environ)
        self.instances = Instances("px4.log")

    @property
    def urls(self) -> list[str]:
        return self._urls

    def env(self, k: int) -> dict[str, str]:
        pad = self.layout.pads[k]
        params = {name: value for name, value in self.params.items() if name not in self.overrides}
        return px4.instance_env(self.layout.geodetic(pad.x, pad.y, 0.0), params)

    def command(self, k: int) -> list[str]:
        return [str(self.binary), "-i", str(k), "-d", str(px4.etc_directory(self.binary))]

    def start(self) -> PX4Swarm:
        running = [k for k in range(len(self.layout.pads)) if px4.instance_running(k)]
        if running:
            raise ConfigError(
                f"PX4 SITL instance(s) {running} already run on this machine (they hold /tmp/px4_lock-<k>, "
                "in every network namespace): stop them first"
            )
        try:
            for k in range(len(self.layout.pads)):
                directory = self.workdir / str(k)
                directory.mkdir(parents=True, exist_ok=True)
                for stored in directory.glob("parameters*.bson"):  # start from the airframe's, as SITL's -w does
                    stored.unlink()
                self.instances.start(self.command(k), directory, self.env(k))
        except BaseException:
            self.stop()
            raise
        return self


def serve(layout: Layout, args: argparse.Namespace, pack_mah: float) -> int:
    """Run the PX4 swarm for ``layout`` until SIGINT/SIGTERM; ``--drain`` is in mAh/s of ``pack_mah``."""
    binary = find_px4()
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="gammawatch-px4-"))
    deployment = deployment_from_args(args)
    links = tuple(d.mavlink for d in deployment.drones) if deployment else ()
    swarm = PX4Swarm(layout, binary, workdir, args.drain, pack_mah, links)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"PX4 SITL {binary} (SIH quadcopter, airframe {px4.AIRFRAME_SIH_QUADX}), working directories under {workdir}", flush=True)
    print("note: PX4 listens on every interface; run inside `unshare -n` on a shared network", flush=True)
    print(
        f"note: the battery drains in {swarm.params['SIM_BAT_DRAIN']:.0f} s from full while armed and is full "
        "again when the vehicle disarms: on PX4 SITL a landing charges at once", flush=True,
    )
    for name, value in swarm.overrides.items():
        print(f"note: {name} = {value} from the environment (PX4_PARAM_{name}), not the mission's "
              f"{swarm.params.get(name, 'PX4 default')}", flush=True)
    with swarm:
        return swarm.run_until(stop, layout, workdir)
