"""Stand-alone processes that talk to a ground station over real Zenoh, for the tests.

``python agents.py ROLE --config FILE [options]``:

* ``drones``: publish the states of drones flying circles (or hovering) at 20 Hz;
* ``tiles``: subscribe to every φ tile, validate, keep a spread of samples, save them;
* ``late``: join late, ``get`` the snapshot, save it;
* ``hostile``: once the globals show the station is up, send a batch of bad messages.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time

import msgspec
import numpy as np
import zenoh

from gammawatch.config import load
from gammawatch.protocol import Globals, Inbox, Keys, Kind, Tiling, Validator, encode
from gammawatch.protocol.session import companion_session
from helpers.hostile import batch, drone_state


def drones(cfg, args) -> None:
    keys, tiling = Keys(cfg.mission), Tiling(cfg.field.grid(), cfg.ground.tile_cells)
    ids = [d.id for d in cfg.drones]
    pads = np.array([d.pad for d in cfg.drones], dtype=float)
    with companion_session(cfg.zenoh) as session:
        t0, seq = time.monotonic(), 0
        while (elapsed := time.monotonic() - t0) < args.duration:
            for i, drone in enumerate(ids):
                angle = 0.0 if args.hover else 0.8 * elapsed + i
                # a circle inside Q around every pad of the default deployment (d3's is 0.3 m from its edge)
                pos = pads[i] + 0.25 * np.array([math.cos(angle), math.sin(angle)])
                message = drone_state(cfg, id=drone, seq=seq, pos=(float(pos[0]), float(pos[1])))
                session.put(tiling.state_key(keys, drone, message.pos), encode(message))
            seq += 1
            time.sleep(0.05)


def _inbox(cfg) -> Inbox:
    keys = Keys(cfg.mission)
    tiling = Tiling(cfg.field.grid(), cfg.ground.tile_cells)
    return Inbox(Validator(keys, tiling, cfg.limits(), max_age=cfg.ground.max_age))


def tiles(cfg, args) -> None:
    inbox, got, lock = _inbox(cfg), [], threading.Lock()

    def keep(patch) -> None:
        with lock:
            got.append(patch)

    with companion_session(cfg.zenoh) as session:
        session.declare_subscriber(Keys(cfg.mission).tiles, inbox.callback(Kind.TILE, keep))
        time.sleep(args.duration)
    with lock:
        picked = [got[i] for i in np.linspace(0, len(got) - 1, min(args.samples, len(got))).astype(int)]
    np.savez(
        args.out, t=[p.message.t for p in picked], tx=[p.message.tx for p in picked],
        ty=[p.message.ty for p in picked], received=len(got), dropped=inbox.counter.dropped,
        epochs=sorted({p.message.epoch for p in got}), rows=sorted({p.message.ty for p in got}),
        **{f"phi{k}": p.phi for k, p in enumerate(picked)},  # edge tiles are smaller
    )


def late(cfg, args) -> None:
    inbox = _inbox(cfg)
    with companion_session(cfg.zenoh) as session:
        for reply in session.get(Keys(cfg.mission).snapshot, timeout=5.0):
            if reply.ok is not None:
                patch = inbox.receive(Kind.SNAPSHOT, str(reply.ok.key_expr), reply.ok.payload.to_bytes())
                if patch is not None:
                    np.savez(args.out, t=patch.message.t, epoch=patch.message.epoch, phi=patch.phi)
                    return
    sys.exit("no valid snapshot reply")


def hostile(cfg, args) -> None:
    """Send the batch, then wait until the station's globals count as many drops as it holds (up to
    10 s): on a loaded machine the station stopped half a second after the batch had not counted
    all of it yet. What never reached it still shows as missing in the test."""
    keys = Keys(cfg.mission)
    up, counted = threading.Event(), threading.Event()
    messages = batch(cfg)

    def on_globals(sample) -> None:
        up.set()
        g = msgspec.msgpack.decode(sample.payload.to_bytes(), type=Globals)
        if sum(n for reason, n in g.drops.items() if reason != "accepted") >= len(messages):
            counted.set()

    with companion_session(cfg.zenoh) as session:
        session.declare_subscriber(keys.globals, on_globals)
        if not up.wait(10.0):
            sys.exit("the ground station never published its globals")
        for key, payload, _reason in messages:
            # blocking: with Zenoh's default (drop under congestion) the oversized message filled
            # the queue of a loaded machine and the 11 after it never left (14 of 25 counted)
            session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
        counted.wait(10.0)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("role", choices=["drones", "tiles", "late", "hostile"])
    parser.add_argument("--config", required=True)
    parser.add_argument("--duration", type=float, default=3.0)
    parser.add_argument("--hover", action="store_true")
    parser.add_argument("--samples", type=int, default=12)
    parser.add_argument("--out")
    args = parser.parse_args()
    cfg = load(args.config)
    globals()[args.role](cfg, args)


if __name__ == "__main__":
    main()
