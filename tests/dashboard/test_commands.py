"""The operators' token, the command endpoint and the command-line twin's refusals.

The endpoint runs in a real uvicorn on loopback (no Zenoh: what it would publish is kept);
the command line's argument errors need no station, its sending runs against a real one.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import uvicorn
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from gammawatch.config import Deployment
from gammawatch.errors import ConfigError
from gammawatch.ground_station.__main__ import main
from gammawatch.ground_station.command import CommandError, build
from gammawatch.ground_station.dashboard.app import create_app
from gammawatch.ground_station.dashboard.auth import Token
from gammawatch.ground_station.dashboard.view import MissionView
from gammawatch.protocol import Command, DropCounter, Keys, Kind, Tiling, Validator, Verb, encode
from helpers.processes import GroundProcess, port_of, write_config

SECRET = "s3cret-token"


def test_the_token_is_the_whole_bearer_credential() -> None:
    token = Token(SECRET)
    assert token.accepts(f"Bearer {SECRET}")
    assert token.accepts(f"bearer {SECRET}")
    for wrong in (None, "", SECRET, f"Bearer {SECRET}x", f"Bearer {SECRET[:-1]}", f"Basic {SECRET}", "Bearer ", f"Bearer  {SECRET[1:]}"):
        assert not token.accepts(wrong), wrong


def test_without_a_token_file_every_command_is_refused() -> None:
    assert not Token.from_file(None).accepts("Bearer ")
    assert not Token.from_file(None).accepts("Bearer None")


def test_a_token_file_that_is_missing_or_empty_stops_the_start(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot be read"):
        Token.from_file(str(tmp_path / "nowhere"))
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ConfigError, match="is empty"):
        Token.from_file(str(tmp_path / "empty"))
    (tmp_path / "token").write_text(f"  {SECRET}\n")
    assert Token.from_file(str(tmp_path / "token")).accepts(f"Bearer {SECRET}")


@pytest.fixture
def endpoint() -> Iterator[tuple[str, list[Command], MissionView]]:
    cfg, sent = Deployment(), []
    view = MissionView(cfg, DropCounter())
    server = uvicorn.Server(uvicorn.Config(
        create_app(cfg, view, Token(SECRET), sent.append), host="127.0.0.1", port=0, log_level="warning", lifespan="off",
    ))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    yield f"http://127.0.0.1:{port}/api/command", sent, view
    server.should_exit = True
    thread.join(10)


def post(url: str, body: object, authorization: str | None = None) -> tuple[int, dict]:
    headers = {"Content-Type": "application/json"} | ({"Authorization": authorization} if authorization else {})
    request = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_the_endpoint_publishes_only_with_the_token(endpoint) -> None:
    url, sent, view = endpoint
    land = {"verb": "land", "drone": "d2", "operator": "ana"}
    assert post(url, land)[0] == 401
    assert post(url, land, "Bearer guess")[0] == 401
    assert sent == []
    assert sum(e["kind"] == "refused" for e in view.frame(0, 0)["events"]) == 2  # logged for the operator
    status, answer = post(url, land, f"Bearer {SECRET}")
    assert status == 202
    (c,) = sent
    assert (c.verb, c.drone, c.operator, c.t) == (Verb.LAND, "d2", "ana", answer["t"])
    # a command the deployment cannot carry out is refused before it goes out, with the reason
    for body, why in (
        ({"verb": "fly_away", "operator": "ana"}, "unknown verb"),
        ({"verb": "land", "operator": "ana"}, "names one drone"),
        ({"verb": "land", "drone": "d9", "operator": "ana"}, "not in the deployment"),
        ({"verb": "set_gamma", "gamma": 0.5, "operator": "ana"}, "negative"),
        ({"verb": "pause", "operator": "a/b"}, "operator"),
        ([1, 2], "JSON object"),
    ):
        status, answer = post(url, body, f"Bearer {SECRET}")
        assert status == 400 and why in answer["error"], (body, answer)
    assert len(sent) == 1


def test_a_built_command_passes_the_protocols_validation() -> None:
    cfg = Deployment()
    validator = Validator(Keys(cfg.mission), Tiling(cfg.field.grid(), cfg.ground.tile_cells), cfg.limits())
    for verb, drone, gamma in (("land", "d1", None), ("take_off", "d3", None), ("return_all", None, None), ("set_gamma", None, -1.5)):
        c = build(cfg, verb, drone, gamma=gamma, operator="ana", t=time.time())
        assert validator.check(Kind.COMMAND, Keys(cfg.mission).command(verb), encode(c)) == c
    with pytest.raises(CommandError, match="set_gamma only"):
        build(cfg, "land", "d1", gamma=-1.0, operator="ana", t=0.0)


@pytest.mark.parametrize(("args", "why"), [
    (["fly_away"], "unknown verb 'fly_away'"),
    (["land"], "land names one drone: give its id (one of d1, d2, d3)"),
    (["take_off", "d7"], "drone 'd7' is not in the deployment"),
    (["pause", "d1"], "pause is for the whole fleet"),
    (["set_gamma"], "set_gamma needs the level"),
    (["set_gamma", "--gamma", "0.2"], "γ must be a negative number"),
    (["resume", "--force"], "go with set_gamma only"),
    (["pause", "--operator", "bob smith"], "operator 'bob smith'"),
    (["pause", "--wait", "0"], "--wait must be positive"),
])
def test_the_command_line_says_what_is_wrong_before_it_sends(tmp_path: Path, capsys, args: list[str], why: str) -> None:
    config = write_config(tmp_path, "cli")
    assert main(["command", "--config", str(config), *args]) == 2
    assert why in capsys.readouterr().err


def test_the_command_line_names_a_missing_deployment(tmp_path: Path, capsys) -> None:
    assert main(["command", "--config", str(tmp_path / "none.toml"), "pause"]) == 2
    assert "none.toml" in capsys.readouterr().err


def cli(config: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gammawatch.ground_station", "command", "--config", str(config), *args],
        capture_output=True, text=True, timeout=30, check=False,
    )


def test_the_command_line_against_a_station(tmp_path: Path) -> None:
    """Sent over Zenoh to a real station: γ is taken (no searcher, so no J_ub to refuse it),
    a fleet-wide command with no companion to carry it out fails for want of an ack."""
    config = write_config(tmp_path, "cli")
    ground = GroundProcess(config, port_of(config))
    try:
        done = cli(config, "set_gamma", "--gamma", "-1.25", "--operator", "ana", "--wait", "5")
        assert done.returncode == 0, done.stdout + done.stderr
        assert "the station flies γ = -1.25" in done.stdout
        done = cli(config, "pause", "--wait", "1.5")
        assert done.returncode == 1, done.stdout + done.stderr
        assert "sent pause" in done.stdout and "nobody acknowledged pause" in done.stderr
    finally:
        ground.stop()


def test_another_site_may_neither_read_the_push_nor_rebind_a_name_to_the_page(endpoint) -> None:
    url, sent, _ = endpoint
    ws_url = url.replace("http://", "ws://").replace("/api/command", "/ws")

    def hello(**options: object) -> str:  # the sync client: Playwright's loop may run in this thread
        with connect(ws_url, **options) as ws:
            return json.loads(ws.recv(timeout=5))["type"]

    assert hello() == "hello"  # a script, no Origin
    assert hello(origin=url.rsplit("/api", 1)[0]) == "hello"  # the page itself
    with pytest.raises(InvalidStatus):
        hello(origin="http://evil.example")
    request = urllib.request.Request(url, data=b"{}", headers={"Host": "evil.example", "Authorization": f"Bearer {SECRET}"})
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(request, timeout=5)
    assert refused.value.code == 400 and sent == []
