"""``python -m gammawatch.ground_station keys``: the CA, one certificate per role and drone, each role's deployment."""

from __future__ import annotations

import ipaddress
import stat
from pathlib import Path

import msgspec
import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from gammawatch.config import Deployment, dumps, load
from gammawatch.errors import ConfigError
from gammawatch.ground_station.__main__ import main
from gammawatch.ground_station.keys import make_credentials

NAMES = ["ground", "dashboard", "d1", "d2", "d3"]


@pytest.fixture
def config(tmp_path: Path) -> Path:
    base = Deployment()  # a LAN address: the input may be insecure, the configs made from it are not
    zenoh = msgspec.structs.replace(base.zenoh, listen=("tcp/192.168.7.2:7447",), insecure=True)
    cfg = msgspec.structs.replace(base, mission="keyed", zenoh=zenoh)
    path = tmp_path / "mission.toml"
    path.write_text(dumps(cfg))
    return path


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_it_writes_a_ca_and_one_certificate_and_config_per_role(config: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "keys"
    assert main(["keys", "--config", str(config), "--out", str(out)]) == 0
    assert "ground, dashboard, d1, d2, d3" in capsys.readouterr().out
    ca = _cert(out / "ca.pem")
    files = ["ca.pem", "ca.key", *(f"{n}.{e}" for n in NAMES for e in ("pem", "key", "toml"))]
    assert sorted(p.name for p in out.iterdir()) == sorted(files)
    for name in [*NAMES, "ca"]:
        assert stat.S_IMODE((out / f"{name}.key").stat().st_mode) == 0o600, name
    for name in NAMES:
        cert = _cert(out / f"{name}.pem")
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == name
        cert.verify_directly_issued_by(ca)
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert set(sans.get_values_for_type(x509.IPAddress)) == {ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("192.168.7.2")}
        assert sans.get_values_for_type(x509.DNSName) == ["localhost"]
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH} <= set(usage)
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca


def test_each_config_holds_its_own_key_and_the_access_control(config: Path, tmp_path: Path) -> None:
    configs = make_credentials(load(config), tmp_path / "keys")
    out = (tmp_path / "keys").resolve()
    for name, path in configs.items():
        z = load(path).zenoh  # loads: every file it names exists and the checks pass
        assert z.listen == ("tls/192.168.7.2:7447",) and z.tls.enable_mtls and not z.insecure
        assert z.tls.root_ca_certificate == str(out / "ca.pem")
        assert z.tls.connect_certificate == str(out / f"{name}.pem") and z.tls.connect_private_key == str(out / f"{name}.key")
        assert z.access is not None and z.access.mission == "keyed" and z.access.drones == ("d1", "d2", "d3")
    station = load(configs["ground"]).zenoh.tls
    assert station.listen_certificate == str(out / "ground.pem") and station.listen_private_key == str(out / "ground.key")
    assert load(configs["d1"]).zenoh.tls.listen_private_key is None  # only the station accepts links


def test_it_refuses_to_overwrite_unless_forced(config: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "keys"
    out.mkdir()
    (out / "d1.key").write_text("an older key")
    assert main(["keys", "--config", str(config), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert (out / "d1.key").read_text() == "an older key" and not (out / "ca.pem").exists()
    assert main(["keys", "--config", str(config), "--out", str(out), "--force"]) == 0
    assert (out / "d1.key").read_text().startswith("-----BEGIN PRIVATE KEY-----")
    assert stat.S_IMODE((out / "d1.key").stat().st_mode) == 0o600


def test_endpoints_tls_cannot_carry_are_refused(tmp_path: Path) -> None:
    cfg = msgspec.structs.replace(Deployment(), zenoh=msgspec.structs.replace(Deployment().zenoh, listen=("udp/127.0.0.1:7447",)))
    with pytest.raises(ConfigError, match="only tcp/ or tls/"):
        make_credentials(cfg, tmp_path / "keys")
    assert not (tmp_path / "keys").exists()
