"""Authentication and access control over real Zenoh (docs/security.md).

A secured ground station and d1's companion run as their own processes on ``tls/127.0.0.1``,
with the credentials of ``ground_station keys``; the built-in vehicles of d1 and d2 run in the
test process. What reaches the receivers is read on their side: the station's mission record
(the states, commands and the companion's acks it accepted), the companion's drop counters (in
its states), and two witnesses that connect as the station would route to them: one holding the
station's certificate (subscribed to the whole mission) and one holding d1's (subscribed to what
a companion reads). Every payload put here is unique, so a witness tells each one apart.
"""

from __future__ import annotations

import json
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import pytest
import zenoh

from gammawatch.config import Deployment, dumps, load
from gammawatch.ground_station.keys import make_credentials
from gammawatch.protocol import Command, DroneState, Keys, Verb, encode
from gammawatch.protocol.session import companion_session
from gammawatch.sitl.demo import Processes, demo_deployment
from gammawatch.sitl.swarm import MISSION_PARAMS
from gammawatch.sitl.vehicles import Layout, ServerConfig, VehicleConfig, VehicleServer
from helpers.hostile import drone_state
from helpers.integrity_mission import outsider_session
from helpers.processes import GroundProcess, port_of
from helpers.record import record_rows
from helpers.states import state_key

pytestmark = pytest.mark.timeout(90)
HEARD_WITHIN = 5.0  # s for a legitimate message to reach every receiver
COMPANION_UP = 30.0  # s for d1's companion to connect to its vehicle and be heard (2 loaded cores)
POS = (1.0, 0.5)  # inside the demo field


@dataclass
class Witness:
    """A client session that keeps every (key, payload) it is sent."""

    session: zenoh.Session
    heard: list[tuple[str, bytes]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def listen(self, *key_exprs: str) -> Witness:
        for key_expr in key_exprs:
            self.session.declare_subscriber(key_expr, self._on_sample)
        return self

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.heard.append((str(sample.key_expr), sample.payload.to_bytes()))

    def payloads(self) -> set[bytes]:
        with self.lock:
            return {payload for _, payload in self.heard}


@dataclass
class Secured:
    cfg: Deployment
    configs: dict[str, Path]
    keys: Keys
    station: Witness  # holds the station's certificate
    companion: Witness  # holds d1's

    def client(self, name: str) -> zenoh.Session:
        return companion_session(load(self.configs[name]).zenoh)

    def rows(self, sql: str, *args: object) -> list[tuple]:
        return record_rows(self.cfg.ground.record_path, sql, *args)

    def companion_drops(self) -> dict[str, int]:
        """The drops per reason d1's companion reported in its latest state the station accepted."""
        (payload,) = self.rows("SELECT payload FROM drone_state WHERE drone = 'd1' ORDER BY rowid DESC LIMIT 1")[0]
        return msgspec.msgpack.decode(payload, type=DroneState).drops


# the station as a peer (the demo's) and as the field's router (deploy/config/ground.toml)
@pytest.fixture(scope="module", params=["peer", "router"])
def secured(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Secured]:
    d = tmp_path_factory.mktemp("access")
    demo = demo_deployment(2, d, speed=1.0)  # free loopback ports; d1 and d2 on their pads
    cfg = msgspec.structs.replace(
        demo, mission="access", zenoh=msgspec.structs.replace(demo.zenoh, mode=request.param),
        drones=tuple(msgspec.structs.replace(drone, camera="none") for drone in demo.drones),  # no detector to load the cores
    )
    (d / "mission.toml").write_text(dumps(cfg))
    configs = make_credentials(load(d / "mission.toml"), d / "keys")
    vehicles = VehicleServer(
        Layout.from_deployment(cfg), VehicleConfig(ekf_settle_s=0.5, params=tuple(MISSION_PARAMS.items())),
        ServerConfig(links=tuple(drone.mavlink for drone in cfg.drones)),
    )
    vehicles.start()
    ground = GroundProcess(configs["ground"], port_of(configs["ground"]))
    team = Processes(d)
    sessions: list[zenoh.Session] = []
    try:
        team.start("companion-d1", "-m", "gammawatch.companion", "--config", str(configs["d1"]), "--drone", "d1")
        keys = Keys(cfg.mission)

        def witness(name: str) -> Witness:
            sessions.append(companion_session(load(configs[name]).zenoh))
            return Witness(sessions[-1])

        station = witness("ground").listen(f"{keys.prefix}**")
        companion = witness("d1").listen(keys.states, keys.commands, keys.globals, keys.tiles, keys.rota, keys.custodies)
        yield Secured(load(configs["ground"]), configs, keys, station, companion)
    finally:
        for s in sessions:
            s.close()
        team.stop(["companion-d1"], timeout=20.0)
        assert ground.stop() == 0, ground.log.read_text()
        vehicles.close()


def _until(condition: Callable[[], bool], timeout: float = HEARD_WITHIN) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _tls_client(endpoint: str, **tls: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    for name, value in tls.items():
        config.insert_json5(f"transport/link/tls/{name}", json.dumps(value))
    return zenoh.open(config)


def test_a_client_without_credentials_cannot_connect(secured: Secured, tmp_path: Path) -> None:
    endpoint = secured.cfg.zenoh.listen[0]
    assert endpoint.startswith("tls/127.0.0.1:")
    ca = str(secured.configs["ground"].parent / "ca.pem")
    # another CA's certificate for the same common name: a stolen name is not a credential
    foreign = make_credentials(secured.cfg, tmp_path / "foreign")["d2"]
    foreign_tls = load(foreign).zenoh.tls
    attempts: dict[str, Callable[[], zenoh.Session]] = {
        "plain tcp": lambda: outsider_session(f"tcp/{endpoint.split('/', 1)[1]}"),
        "tls, no certificate": lambda: _tls_client(endpoint, root_ca_certificate=ca),
        "another CA's d2": lambda: _tls_client(
            endpoint, root_ca_certificate=ca, connect_certificate=str(foreign_tls.connect_certificate),
            connect_private_key=str(foreign_tls.connect_private_key),
        ),
    }
    for what, attempt in attempts.items():
        with pytest.raises(zenoh.ZError):
            attempt().close()
            pytest.fail(f"{what}: connected to the secured station")


def test_drone_d2_puts_only_its_own_keys_and_the_dashboard_commands(secured: Secured) -> None:
    k, fingerprint = secured.keys, secured.cfg.field.grid().fingerprint()
    forged = {
        "a command": (k.command("pause"), encode(Command(field=fingerprint, t=time.time(), verb=Verb.PAUSE, operator="mallory"))),
        "d1's state": (state_key(secured.cfg, "d1", POS), encode(drone_state(secured.cfg, id="d1", seq=1, pos=POS))),
        "d1's detection": (k.detection("d1"), b"forged detection of d1"),
        "globals": (k.globals, b"forged globals"),
        "a phi tile": (k.tile(0, 0), b"forged tile"),
        "the rota": (k.rota, b"forged rota"),
    }
    assert _until(lambda: secured.rows("SELECT count(*) FROM drone_state WHERE drone = 'd1'")[0][0] > 0, COMPANION_UP), \
        "d1's companion was never heard"
    d2, d2_eyes, dashboard = secured.client("d2"), secured.client("d2"), secured.client("dashboard")
    # d2 asks for the whole mission (refused) and for the globals (its right); in two sessions, as
    # a session hands a sample to each of its subscribers that match, whichever one it came for
    wide, allowed = Witness(d2_eyes).listen(f"{k.prefix}**"), Witness(d2).listen(k.globals)
    try:
        time.sleep(0.5)  # the station's subscriptions reach the new clients
        for key, payload in forged.values():
            d2.put(key, payload)
        forged_at = time.time()
        # after the forgeries on the same session: once these arrived, the forgeries would have too
        own = [encode(drone_state(secured.cfg, id="d2", seq=seq, pos=POS)) for seq in range(1, 6)]
        for payload in own:
            d2.put(state_key(secured.cfg, "d2", POS), payload)
            time.sleep(0.05)
        command = encode(Command(field=fingerprint, t=time.time(), verb=Verb.PAUSE, operator="operator"))
        dashboard.put(k.command("pause"), command)
        for w in (secured.station, secured.companion):
            assert _until(lambda w=w: set(own) | {command} <= w.payloads()), "a legitimate message never arrived"
        assert _until(lambda: secured.rows("SELECT count(*) FROM drone_state WHERE drone = 'd2'")[0][0] == len(own))
        assert _until(lambda: secured.rows("SELECT operator FROM command") == [("operator",)])
        # the real companion obeyed the dashboard's pause, and said so
        assert _until(lambda: ("pause", "operator") in secured.rows("SELECT verb, operator FROM ack WHERE drone = 'd1'"))
        time.sleep(0.3)
        assert allowed.heard and {key for key, _ in allowed.heard} == {k.globals}
        assert wide.heard == []
    finally:
        d2.close()
        d2_eyes.close()
        dashboard.close()
    for w in (secured.station, secured.companion):
        passed = [what for what, (_, payload) in forged.items() if payload in w.payloads()]
        assert passed == [], f"d2's forgeries reached a receiver: {passed}"
    assert secured.rows("SELECT count(*) FROM drone_state WHERE payload = ?", forged["d1's state"][1]) == [(0,)]
    assert secured.rows("SELECT count(*) FROM command WHERE operator = 'mallory'") == [(0,)]
    assert secured.rows("SELECT count(*) FROM ack WHERE operator = 'mallory'") == [(0,)]
    # the forged globals, tile and rota are not even msgpack: had one reached the companion, its next
    # states would count it
    later = "SELECT count(*) FROM drone_state WHERE drone = 'd1' AND t > ?"
    assert _until(lambda: secured.rows(later, forged_at + 0.5)[0][0] > 0)
    assert "malformed" not in secured.companion_drops()


def test_the_station_still_serves_its_tiles_and_globals_to_a_drone(secured: Secured) -> None:
    k = secured.keys
    assert _until(lambda: any(key == k.globals for key, _ in secured.companion.heard))
    assert _until(lambda: any(k.parse(key) is not None and key.startswith(f"{k.prefix}phi/tile/") for key, _ in secured.companion.heard))
    d1 = secured.client("d1")
    try:
        replies = list(d1.get(k.snapshot, timeout=3.0))
    finally:
        d1.close()
    assert [r.ok is not None for r in replies] == [True]  # the late joiner's snapshot
    assert msgspec.msgpack.decode(replies[0].ok.payload.to_bytes())  # a whole message, not an error


@pytest.mark.slow
def test_the_secure_demo_flies_on_its_own_credentials(tmp_path: Path) -> None:
    workdir, figures = tmp_path / "demo", tmp_path / "demo.json"
    demo = subprocess.run(
        [sys.executable, "-m", "gammawatch.sitl", "demo", "--secure", "--drones", "1", "--duration", "10",
         "--workdir", str(workdir), "--json", str(figures)],
        check=False, capture_output=True, text=True, timeout=75,  # its output explains a failure
    )
    assert demo.returncode == 0, demo.stdout + demo.stderr
    assert "secured: mutual TLS on tls/127.0.0.1:" in demo.stdout
    assert "Zenoh secured: mutual TLS, access control for ground, dashboard, d1" in (workdir / "ground_station.log").read_text()
    assert stat.S_IMODE((workdir / "keys" / "d1.key").stat().st_mode) == 0o600
    # d1 was heard through the station's access control: its take-off is in the record's figures
    assert [t["drone"] for t in json.loads(figures.read_text())["takeoffs"]] == ["d1"]
