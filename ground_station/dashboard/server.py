"""The dashboard process: a Zenoh client of the station feeding a ``MissionView``, served by uvicorn.

It subscribes like any other client (a companion's session, on the station's
``zenoh.listen``) to the globals, the rota, the φ tiles, the drones' states, detections and
acks, the custody messages and the commands; everything goes through the protocol's ``Inbox``
first, so a bad message is dropped and counted, never shown. At start it ``get``s the
station's snapshot, so the map is whole before the round robin of tiles has come by; beside
the station it also reads what the station says only in its record (``station_log``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import uvicorn
import zenoh

from gammawatch.config import Deployment
from gammawatch.protocol import Command, DropCounter, Inbox, Keys, Kind, PhiPatch, Tiling, Validator, encode
from gammawatch.protocol.session import companion_session

from .app import create_app
from .auth import Token
from .station_log import StationLog
from .view import MissionView

_log = logging.getLogger("ground_station.dashboard")
SNAPSHOT_TIMEOUT = 3.0  # s: a station that does not answer leaves the map to the tiles
RETRY = 1.0  # s between attempts to reach a station that is not up yet


def subscribe(session: zenoh.Session, keys: Keys, inbox: Inbox, view: MissionView) -> list[Any]:
    routes: list[tuple[str, Kind, Callable[[Any], None]]] = [
        (keys.globals, Kind.GLOBALS, view.on_globals),
        (keys.rota, Kind.ROTA, view.on_rota),
        (keys.tiles, Kind.TILE, view.on_block),
        (keys.states, Kind.STATE, view.on_state),
        (keys.detections, Kind.DETECTION, view.on_detection),
        (keys.acks, Kind.ACK, view.on_ack),
        (keys.custodies, Kind.CUSTODY, view.on_custody),
        (keys.commands, Kind.COMMAND, view.on_command),
    ]
    return [session.declare_subscriber(key, inbox.callback(kind, handle)) for key, kind, handle in routes]


def fetch_snapshot(session: zenoh.Session, keys: Keys, inbox: Inbox, view: MissionView) -> None:
    for reply in session.get(keys.snapshot, timeout=SNAPSHOT_TIMEOUT):
        if reply.ok is not None:
            patch = inbox.receive(Kind.SNAPSHOT, str(reply.ok.key_expr), reply.ok.payload.to_bytes())
            if isinstance(patch, PhiPatch):
                view.on_block(patch)
                return


async def open_session(cfg: Deployment) -> zenoh.Session:
    """A client session of the station, once it can be reached: the dashboard may start first."""
    told = False
    while True:
        try:
            return await asyncio.to_thread(companion_session, cfg.zenoh)
        except zenoh.ZError as exc:
            if not told:
                _log.warning("the ground station is not reachable on %s (%s): trying every %g s", ", ".join(cfg.zenoh.listen), exc, RETRY)
                told = True
            await asyncio.sleep(RETRY)


async def serve(cfg: Deployment, token: Token, port: int, screenshot: Path | None = None, after: float = 0.0) -> int:
    keys = Keys(cfg.mission)
    drops = DropCounter()
    view = MissionView(cfg, drops)
    inbox = Inbox(Validator(keys, Tiling(cfg.field.grid(), cfg.ground.tile_cells), cfg.limits(), max_age=cfg.ground.max_age), drops)
    session = await open_session(cfg)

    def publish(c: Command) -> None:
        session.put(keys.command(c.verb.value), encode(c))

    subscribers = subscribe(session, keys, inbox, view)
    server = uvicorn.Server(uvicorn.Config(
        create_app(cfg, view, token, publish), host=cfg.dashboard.listen, port=port, log_level="warning", lifespan="off",
    ))

    station_log = StationLog(cfg.ground.record_path, view)

    async def housekeeping() -> None:
        try:
            await asyncio.to_thread(fetch_snapshot, session, keys, inbox, view)
        except zenoh.ZError as exc:
            _log.warning("no snapshot from the station (%s): the map fills from its tiles", exc)
        while True:
            view.note_drops()
            await asyncio.to_thread(station_log.poll)
            await asyncio.sleep(1.0)

    chores = asyncio.create_task(housekeeping())
    serving = asyncio.create_task(server.serve())
    status = 0
    try:
        while not server.started:
            if serving.done():  # the port taken, say: uvicorn has logged why
                return 1
            await asyncio.sleep(0.05)
        host, bound = server.servers[0].sockets[0].getsockname()[:2]
        url = f"http://{host}:{bound}/"
        commands = "need the token" if token.enabled else "off: no token_file"
        print(f"dashboard: {url} (mission {cfg.mission}; commands {commands})", flush=True)
        if screenshot is not None:
            from .screenshot import take

            status = await take(url, screenshot, after)
            server.should_exit = True
        await serving
    finally:
        server.should_exit = True
        chores.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await chores
        with contextlib.suppress(asyncio.CancelledError):
            await serving
        for sub in subscribers:
            sub.undeclare()
        session.close()
    return status


def main(cfg: Deployment, port: int, screenshot: Path | None, after: float) -> int:
    try:
        token = Token.from_file(cfg.dashboard.token_file)
    except Exception as exc:
        print(f"dashboard: {exc}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(serve(cfg, token, port, screenshot, after))
    except KeyboardInterrupt:  # Ctrl-C before the server took over the signals
        return 130
