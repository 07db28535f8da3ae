"""The station's generated access control, and the ``[zenoh]`` checks that keep it on off the loopback.

``allows`` reads the generated rules as Zenoh does (docs/security.md): a message passes when a
rule of one of its subject's policies names its flow and kind and includes its key expression.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import zenoh

from gammawatch.config import AccessSection, TlsSection, ZenohSection
from gammawatch.errors import ConfigError
from gammawatch.protocol import Keys
from gammawatch.protocol.session import access_control

ACCESS = AccessSection(mission="m", drones=("d1", "d2"))
K = Keys("m")


def allows(subject: str, message: str, key_expr: str, flow: str = "ingress") -> bool:
    acl = access_control(ACCESS)
    rules = {r["id"]: r for r in acl["rules"]}
    granted = [rules[i] for p in acl["policies"] if subject in p["subjects"] for i in p["rules"]]
    asked = zenoh.KeyExpr(key_expr)
    return any(
        flow in r["flows"] and message in r["messages"] and any(zenoh.KeyExpr(e).includes(asked) for e in r["key_exprs"])
        for r in granted
    )


def test_it_denies_by_default_and_names_each_certificate() -> None:
    acl = access_control(ACCESS)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in acl["rules"])
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]} == {
        "ground": ["ground"], "dashboard": ["dashboard"], "d1": ["d1"], "d2": ["d2"],
    }
    ids = [r["id"] for r in acl["rules"]]
    assert len(set(ids)) == len(ids) and {i for p in acl["policies"] for i in p["rules"]} <= set(ids)


@pytest.mark.parametrize(("subject", "key", "allowed"), [
    ("d1", K.state("d1", (1, 2)), True), ("d1", K.detection("d1"), True), ("d1", K.ack("d1"), True),
    ("d1", K.custody("aruco-0"), True),
    ("d1", K.state("d2", (1, 2)), False), ("d1", K.detection("d2"), False), ("d1", K.ack("d2"), False),
    ("d1", K.command("pause"), False), ("d1", K.globals, False), ("d1", K.tile(0, 0), False), ("d1", K.rota, False),
    ("d1", K.state("d1", (0, 0)), True),  # in any region
    ("d1", "pss/other/drone/d1/state/1/2", False),  # another mission's keys
    ("dashboard", K.command("pause"), True), ("dashboard", K.command("set_gamma"), True),
    ("dashboard", K.state("d1", (1, 2)), False), ("dashboard", K.globals, False), ("dashboard", K.custody("aruco-0"), False),
    ("ground", K.globals, True), ("ground", K.tile(3, 4), True), ("ground", K.rota, True),
    ("ground", K.command("pause"), False), ("ground", K.state("d1", (1, 2)), False),
    ("d3", K.state("d3", (1, 2)), False),  # a name the deployment does not list
])
def test_who_may_put_what(subject: str, key: str, allowed: bool) -> None:
    assert allows(subject, "put", key) is allowed


@pytest.mark.parametrize(("subject", "key_expr", "allowed"), [
    ("d1", K.states, True), ("d1", K.states_in((3, 1)), True), ("d1", K.tiles, True), ("d1", K.tile(2, 5), True), ("d1", K.globals, True),
    ("d1", K.rota, True), ("d1", K.commands, True), ("d1", K.custodies, True), ("d1", K.detections, True),
    ("d1", f"{K.prefix}**", False), ("d1", K.acks, False), ("d1", "**", False),
    ("dashboard", K.acks, True), ("dashboard", K.states, True), ("dashboard", f"{K.prefix}**", False),
    ("ground", f"{K.prefix}**", True),
])
def test_who_may_subscribe_to_what(subject: str, key_expr: str, allowed: bool) -> None:
    assert allows(subject, "declare_subscriber", key_expr) is allowed


def test_each_hears_what_it_subscribes_to_and_asks_the_snapshot() -> None:
    assert allows("d2", "put", K.state("d1", (1, 2)), flow="egress")  # the neighbours' states go out to it
    assert allows("d2", "put", K.tile(1, 1), flow="egress")
    assert not allows("d2", "put", K.ack("d1"), flow="egress")  # nobody's acks: the dashboard's business
    for subject in ("d1", "dashboard", "ground"):
        assert allows(subject, "query", K.snapshot) and allows(subject, "reply", K.snapshot, flow="egress")
    assert not allows("d1", "query", K.globals)
    # a drone asks the station for the latest states of a region or of a drone (companion.hearing)
    for asked in (K.states_in((3, 1)), K.drone_states("d2")):
        assert allows("d1", "query", asked) and allows("d1", "reply", asked, flow="egress")
    assert not allows("dashboard", "query", K.states_in((3, 1)))


def _pem(tmp_path: Path) -> TlsSection:
    for name in ("ca.pem", "me.pem", "me.key"):
        (tmp_path / name).write_text("-")
    me = {"certificate": str(tmp_path / "me.pem"), "private_key": str(tmp_path / "me.key")}
    return TlsSection(
        root_ca_certificate=str(tmp_path / "ca.pem"), enable_mtls=True,
        **{f"{side}_{what}": path for side in ("listen", "connect") for what, path in me.items()},
    )


@pytest.mark.parametrize("listen", ["tcp/127.0.0.1:7447", "tcp/127.5.0.1:7447", "tcp/localhost:7447", "tcp/[::1]:7447"])
def test_loopback_runs_without_credentials(listen: str) -> None:
    assert ZenohSection(listen=(listen,)).access is None


@pytest.mark.parametrize("listen", ["tcp/0.0.0.0:7447", "tcp/192.168.1.5:7447", "udp/10.0.0.2:7447", "tcp/[::]:7447"])
def test_off_the_loopback_without_tls_is_refused_unless_insecure(listen: str) -> None:
    with pytest.raises(ConfigError, match=r"off the loopback.*mutual TLS.*zenoh\.insecure = true"):
        ZenohSection(listen=(listen,))
    assert ZenohSection(listen=(listen,), insecure=True).insecure


def test_a_companion_reaching_off_the_loopback_is_refused_too() -> None:
    with pytest.raises(ConfigError, match=r"192\.168\.1\.5"):
        ZenohSection(listen=("tcp/127.0.0.1:7447",), connect=("tcp/192.168.1.5:7447",))


def test_off_the_loopback_mtls_needs_the_access_control(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"without zenoh\.access"):
        ZenohSection(listen=("tls/192.168.1.5:7447",), tls=_pem(tmp_path))
    assert ZenohSection(listen=("tls/192.168.1.5:7447",), tls=_pem(tmp_path), access=ACCESS).access == ACCESS


def test_the_access_control_needs_mtls_on_every_endpoint(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"zenoh\.access needs mutual TLS.*not tcp/127\.0\.0\.1:7447"):
        ZenohSection(listen=("tcp/127.0.0.1:7447",), tls=_pem(tmp_path), access=ACCESS)
    with pytest.raises(ConfigError, match=r"zenoh\.access needs mutual TLS"):
        ZenohSection(listen=("tls/127.0.0.1:7447",), access=ACCESS)


def test_tls_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match=r"needs zenoh\.tls\.root_ca_certificate"):
        TlsSection(enable_mtls=True)
    with pytest.raises(ConfigError, match="no such file"):
        TlsSection(root_ca_certificate="/nonexistent/ca.pem")


@pytest.mark.parametrize(("change", "message"), [
    ({"drones": ("d1", "ground")}, "must all differ"),
    ({"dashboard": "d1"}, "must all differ"),
    ({"drones": ("d/1",)}, "common name"),
    ({"mission": "m/*"}, "mission"),
])
def test_access_names_are_checked(change: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        AccessSection(**({"mission": "m", "drones": ("d1",)} | change))


def test_the_access_rules_must_name_the_deployments_mission_and_drones(tmp_path: Path) -> None:
    from gammawatch.config import Deployment, DroneSection

    drones = tuple(DroneSection(id=d, pad=(x, 0.0), mavlink="udpin://127.0.0.1:14540") for d, x in (("d1", -1.0), ("d2", 0.0)))
    zenoh_ = ZenohSection(listen=("tls/127.0.0.1:7447",), tls=_pem(tmp_path), access=ACCESS)
    assert Deployment(mission="m", drones=drones, zenoh=zenoh_).zenoh.access == ACCESS
    with pytest.raises(ConfigError, match=r"run `ground_station keys` again"):
        Deployment(mission="other", drones=drones, zenoh=zenoh_)  # every drone would be shut out
    with pytest.raises(ConfigError, match=r"'d3'"):
        Deployment(mission="m", drones=(*drones, DroneSection(id="d3", pad=(1.0, 0.0), mavlink="udpin://127.0.0.1:14542")), zenoh=zenoh_)
