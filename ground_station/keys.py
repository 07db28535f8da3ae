"""``python -m gammawatch.ground_station keys --config FILE --out DIR``: credentials for a secured deployment.

It writes into DIR a certificate authority (``ca.pem``; its key ``ca.key`` signs nothing else:
keep it offline), and for the ground station, the dashboard and each listed drone a private key
(``<name>.key``, mode 0600), a certificate whose common name is that name (``<name>.pem``), and
a deployment (``<name>.toml``): FILE with mutual TLS on every Zenoh endpoint (``tcp/`` becomes
``tls/``) and the station's access control (``[zenoh.access]``, docs/security.md). Each process
then loads only its own: ``--config DIR/ground.toml``, ``--config DIR/d1.toml --drone d1``. The
paths in them are absolute: copy DIR to the same place on every machine.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
import sys
from collections.abc import Iterable
from pathlib import Path

import msgspec
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from gammawatch.config import AccessSection, Deployment, TlsSection, dumps, endpoint_host, load
from gammawatch.errors import ConfigError

VALID_DAYS = 365  # a field season; rerun the command (with --force) to renew
_PRIVATE = 0o600


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, required=True, help="the deployment the credentials are for")
    parser.add_argument("--out", type=Path, required=True, help="a new directory for the keys, certificates and configs")
    parser.add_argument("--force", action="store_true", help="write into --out even if it exists (replacing its files)")


def run(args: argparse.Namespace) -> int:
    try:
        written = make_credentials(load(args.config), args.out, force=args.force)
    except ConfigError as exc:
        print(f"keys: {exc}", file=sys.stderr)
        return 2
    print(f"credentials for {', '.join(written)} in {args.out} (CA key: {args.out / 'ca.key'}, keep it offline)")
    return 0


def access_of(cfg: Deployment) -> AccessSection:
    """The station's access control for ``cfg``: its mission and its drones, the roles' default names."""
    return AccessSection(mission=cfg.mission, drones=tuple(d.id for d in cfg.drones))


def roles(access: AccessSection) -> list[str]:
    """Every common name a deployment needs: the station, the dashboard, then the drones in order."""
    return [access.ground, access.dashboard, *access.drones]


def make_credentials(cfg: Deployment, out: Path, *, force: bool = False) -> dict[str, Path]:
    """Write the CA, every role's key and certificate, and every role's deployment; return name → config path.

    ``out`` must not exist unless ``force``: new keys over old ones would silently lock out the
    machines that still hold the old ones.
    """
    if out.exists() and not force:
        raise ConfigError(f"{out} exists: choose a new --out, or --force to replace the credentials in it")
    listen, connect = tls_endpoints(cfg.zenoh.listen), tls_endpoints(cfg.zenoh.connect)  # refused before anything is written
    access = access_of(cfg)
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = _ca_certificate(cfg.mission, ca_key)
    _write_key(out / "ca.key", ca_key)
    (out / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    hosts = {"127.0.0.1", "localhost", *(endpoint_host(e) for e in cfg.zenoh.listen)}
    written = {}
    for name in roles(access):
        key = ec.generate_private_key(ec.SECP256R1())
        _write_key(out / f"{name}.key", key)
        (out / f"{name}.pem").write_bytes(_certificate(name, key, hosts, ca, ca_key).public_bytes(serialization.Encoding.PEM))
        tls = role_tls(out, name, listens=name == access.ground)
        # secured: nothing left to be insecure about, whatever the deployment said
        zenoh = msgspec.structs.replace(cfg.zenoh, listen=listen, connect=connect, access=access, tls=tls, insecure=False)
        written[name] = out / f"{name}.toml"
        written[name].write_text(dumps(msgspec.structs.replace(cfg, zenoh=zenoh)))
    return written


def tls_endpoints(endpoints: tuple[str, ...]) -> tuple[str, ...]:
    """``endpoints`` on TLS: ``tcp/`` becomes ``tls/``; anything else TLS cannot carry is refused."""
    def tls(endpoint: str) -> str:
        proto, rest = endpoint.split("/", 1)
        if proto not in ("tcp", "tls"):
            raise ConfigError(f"zenoh endpoint {endpoint!r}: only tcp/ or tls/ endpoints can be secured with TLS")
        return f"tls/{rest}"

    return tuple(map(tls, endpoints))


def role_tls(out: Path, name: str, *, listens: bool) -> TlsSection:
    """``name``'s side of mutual TLS: its own key and certificate, the CA; the station's also for the links it accepts."""
    own = {"certificate": str(out / f"{name}.pem"), "private_key": str(out / f"{name}.key")}
    sides = ("listen", "connect") if listens else ("connect",)
    return TlsSection(
        root_ca_certificate=str(out / "ca.pem"), enable_mtls=True,
        **{f"{side}_{what}": path for side in sides for what, path in own.items()},
    )


def _ca_certificate(mission: str, key: ec.EllipticCurvePrivateKey) -> x509.Certificate:
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"gammawatch {mission} CA")])
    return (
        _builder(name, name, key.public_key())
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)  # signs leaves only
        .add_extension(_usage(cert_sign=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )


def _certificate(
    name: str, key: ec.EllipticCurvePrivateKey, hosts: Iterable[str], ca: x509.Certificate, ca_key: ec.EllipticCurvePrivateKey,
) -> x509.Certificate:
    """``name``'s certificate: the common name the station's access control knows it by."""
    return (
        _builder(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]), ca.subject, key.public_key())
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_usage(cert_sign=False), critical=True)
        # every role may both accept and open links: the station listens and may connect to a router
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
        # the station's address as companions dial it: TLS checks it against these names
        .add_extension(x509.SubjectAlternativeName(_alt_names(hosts)), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )


def _builder(subject: x509.Name, issuer: x509.Name, public_key: ec.EllipticCurvePublicKey) -> x509.CertificateBuilder:
    # a minute back: a machine whose clock is slightly behind still accepts a fresh certificate
    now = datetime.datetime.now(datetime.UTC) - datetime.timedelta(minutes=1)
    return (
        x509.CertificateBuilder().subject_name(subject).issuer_name(issuer).public_key(public_key)
        .serial_number(x509.random_serial_number())
        .not_valid_before(now).not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
    )


def _usage(*, cert_sign: bool) -> x509.KeyUsage:
    return x509.KeyUsage(
        digital_signature=not cert_sign, content_commitment=False, key_encipherment=False, data_encipherment=False,
        key_agreement=False, key_cert_sign=cert_sign, crl_sign=cert_sign, encipher_only=False, decipher_only=False,
    )


def _alt_names(hosts: Iterable[str]) -> list[x509.GeneralName]:
    names: list[x509.GeneralName] = []
    for host in sorted(hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host.strip("[]"))))
        except ValueError:
            names.append(x509.DNSName(host))
    return names


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    # created 0600, never readable by others even for a moment; an old file is replaced, mode included
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, _PRIVATE)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
