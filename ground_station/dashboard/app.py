"""The dashboard's HTTP side (Starlette): the page, its WebSocket push and the command endpoint.

* ``GET /``: the page; ``/static/…``: its script, style and the vendored uPlot;
* ``WS /ws``: a ``hello`` (field, pads, limits, the J series so far), then a ``frame`` at
  ``dashboard.push_rate`` whenever something new came (``MissionView.frame``);
* ``POST /api/command`` ``{verb, drone?, gamma?, force?, operator}`` with ``Authorization:
  Bearer <token>``: 401 without the token (logged, and shown in the event log), 400 for a
  command ``command.build`` refuses, else the ``Command`` is published and 202 says its t.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import time
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit

import msgspec
from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from gammawatch.config import Deployment
from gammawatch.protocol import Command

from ..command import CommandError, build
from .auth import Token
from .view import MissionView

STATIC = Path(__file__).parent / "static"
KEEPALIVE = 1.0  # s: the longest a page goes without a frame
_log = logging.getLogger("ground_station.dashboard")
# the page loads nothing from elsewhere (the field has no internet) and nobody may frame it
_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
}


def _ipv4_loopback(host: str) -> bool:
    """127.0.0.0/8 or localhost: the Host header of every honest request names 127.0.0.1 or localhost."""
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return host == "localhost"
    return ip.version == 4 and ip.is_loopback


def create_app(cfg: Deployment, view: MissionView, token: Token, publish: Callable[[Command], None]) -> Starlette:
    period = 1.0 / cfg.dashboard.push_rate
    encoder = msgspec.json.Encoder()

    async def index(_: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers=_HEADERS | {"Cache-Control": "no-store"})

    async def push(ws: WebSocket) -> None:
        origin = ws.headers.get("origin")
        if origin is not None and urlsplit(origin).netloc != ws.headers.get("host"):
            # another site's page in the operator's browser may not read the mission
            await ws.close(code=1008)
            return
        await ws.accept()
        await ws.send_text(encoder.encode(view.hello()).decode())
        blocks_seen = events_seen = 0
        version, sent = -1, 0.0
        next_due = time.monotonic()
        with contextlib.suppress(WebSocketDisconnect, RuntimeError):  # RuntimeError: sent after the close
            while True:
                # nothing new, nothing sent (the page redraws per frame); but once a second all
                # the same, so that a silent station shows its drones going stale
                if view.version != version or next_due - sent >= KEEPALIVE:
                    frame = view.frame(blocks_seen, events_seen)
                    version, blocks_seen, events_seen = frame["v"], frame["blocks_seen"], frame["events_seen"]
                    await ws.send_text(encoder.encode(frame).decode())
                    sent = next_due
                # a fixed schedule, not a fixed sleep: the rate holds whatever a frame costs
                next_due = max(next_due + period, time.monotonic())
                await asyncio.sleep(next_due - time.monotonic())

    async def command(request: Request) -> Response:
        client = request.client.host if request.client else "?"
        if not token.accepts(request.headers.get("authorization")):
            why = "commands are off (no dashboard.token_file)" if not token.enabled else "no valid token"
            _log.warning("refused a command from %s: %s", client, why)
            view.event("refused", f"a command from {client} refused: {why}")
            return JSONResponse({"error": why}, status_code=401, headers={"WWW-Authenticate": "Bearer"})
        try:
            body = await request.json()
            if not isinstance(body, dict):
                raise CommandError("the body must be a JSON object")
            c = build(
                cfg, str(body.get("verb")), body.get("drone") or None, gamma=body.get("gamma"),
                force=bool(body.get("force", False)), operator=str(body.get("operator") or ""), t=time.time(),
            )
        except (ValueError, CommandError) as exc:  # JSONDecodeError is a ValueError
            return JSONResponse({"error": str(exc)}, status_code=400)
        publish(c)
        _log.info("command %s%s by %s from %s", c.verb.value, f" {c.drone}" if c.drone else "", c.operator, client)
        return JSONResponse({"t": c.t, "verb": c.verb.value, "drone": c.drone}, status_code=202)

    # a name that resolves to loopback must not make another site same-origin (DNS rebinding)
    loopback = _ipv4_loopback(cfg.dashboard.listen)
    middleware = [Middleware(TrustedHostMiddleware, allowed_hosts=["127.0.0.1", "localhost", cfg.dashboard.listen])] if loopback else []
    return Starlette(middleware=middleware, routes=[
        Route("/", index),
        Route("/api/command", command, methods=["POST"]),
        WebSocketRoute("/ws", push),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ])
