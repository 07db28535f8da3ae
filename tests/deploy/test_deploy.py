"""deploy/: the systemd units verify, the config templates load, install.sh installs into a root and
is idempotent. Nothing here touches the host outside a temporary directory, nor the network."""

from __future__ import annotations

import os
import re
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

import gammawatch.config as config

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
INSTALL = DEPLOY / "install.sh"
UNITS = ("companion@.service", "gammawatch-ground.service", "gammawatch-dashboard.service", "gammawatch-ground-shard@.service")
TEMPLATES = ("ground", "dashboard", "companion")
KEYS = "/etc/gammawatch/keys/"


def test_units_verify(tmp_path: Path) -> None:
    """``systemd-analyze verify`` checks that ExecStart's binary exists: it runs on copies whose
    /opt/gammawatch/venv/bin/python is this interpreter, and on an instance of each template."""
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed")
    for unit in UNITS:
        text = (DEPLOY / "systemd" / unit).read_text()
        assert "/opt/gammawatch/venv/bin/python -m gammawatch." in text
        (tmp_path / unit).write_text(text.replace("/opt/gammawatch/venv/bin/python", sys.executable))
    shutil.copy(tmp_path / "companion@.service", tmp_path / "companion@d1.service")
    shutil.copy(tmp_path / "gammawatch-ground-shard@.service", tmp_path / "gammawatch-ground-shard@1-4.service")
    names = [n for n in UNITS if not n.endswith("@.service")] + ["companion@d1.service", "gammawatch-ground-shard@1-4.service"]
    cmd = [analyze, "verify", *(str(tmp_path / n) for n in names)]
    result = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stderr.strip() == "", result.stderr  # its warnings (an unknown key, a bad value) count too


def test_companion_unit_outlasts_the_landing() -> None:
    """SIGTERM makes the companion land first (up to 45 s): systemd must wait for it."""
    text = (DEPLOY / "systemd" / "companion@.service").read_text()
    assert "KillSignal=SIGTERM" in text and "Restart=always" in text
    timeout = int(re.search(r"^TimeoutStopSec=(\d+)$", text, re.M).group(1))
    assert timeout > 45
    assert "--drone %i" in text and "--config /etc/gammawatch/companion.toml" in text
    assert "SupplementaryGroups=dialout video" in text and not re.search(r"^PrivateDevices=", text, re.M)


def _localised(template: str, tmp_path: Path) -> Path:
    """The template with its key paths in tmp_path, where empty stand-ins exist (load checks that they do)."""
    text = (DEPLOY / "config" / f"{template}.toml").read_text()
    keys = tmp_path / "keys"
    keys.mkdir(exist_ok=True)
    for name in re.findall(re.escape(KEYS) + r"([\w.-]+)", text):
        (keys / name).touch()
    path = tmp_path / f"{template}.toml"
    path.write_text(text.replace(KEYS, f"{keys}/"))
    return path


@pytest.mark.parametrize("template", TEMPLATES)
def test_template_loads(template: str, tmp_path: Path) -> None:
    cfg = config.load(_localised(template, tmp_path))
    assert cfg.zenoh.access is not None and cfg.zenoh.tls.enable_mtls
    assert all(e.startswith("tls/") for e in cfg.zenoh.listen)
    assert cfg.ground.record_path.startswith("/var/lib/gammawatch/")  # the units' StateDirectory


def test_templates_agree(tmp_path: Path) -> None:
    """Every machine must share all but its own certificates: the station refuses another field or search."""
    loaded = {t: config.load(_localised(t, tmp_path)) for t in TEMPLATES}
    shared = {t: msgspec.to_builtins(cfg) for t, cfg in loaded.items()}
    for builtins in shared.values():
        del builtins["zenoh"]["tls"]
    assert shared["ground"] == shared["dashboard"] == shared["companion"]
    assert loaded["ground"].zenoh.tls.listen_certificate is not None  # the station accepts the links
    assert loaded["companion"].zenoh.tls.listen_certificate is None


# Bookworm's /etc/chrony/chrony.conf, its directives in order
DEBIAN_CHRONY = """confdir /etc/chrony/conf.d
pool 2.debian.pool.ntp.org iburst
sourcedir /run/chrony-dhcp
sourcedir /etc/chrony/sources.d
keyfile /etc/chrony/chrony.keys
driftfile /var/lib/chrony/chrony.drift
ntsdumpdir /var/lib/chrony
logdir /var/log/chrony
maxupdateskew 100.0
rtcsync
makestep 1 3
leapsectz right/UTC
"""


def _fake_root(tmp_path: Path) -> Path:
    """A root with the account files useradd --prefix edits, and the groups Raspberry Pi OS has."""
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    (root / "etc" / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (root / "etc" / "group").write_text("root:x:0:\ndialout:x:20:\nvideo:x:44:\n")
    (root / "etc" / "shadow").write_text("root:*:19000:0:99999:7:::\n")
    (root / "etc" / "gshadow").write_text("root:*::\n")
    (root / "etc" / "chrony").mkdir()
    (root / "etc" / "chrony" / "chrony.conf").write_text(DEBIAN_CHRONY)
    for name in ("shadow", "gshadow"):
        (root / "etc" / name).chmod(0o640)
    return root


def _install(root: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = ["sh", str(INSTALL), "--root", str(root), "--no-python", "--no-apt", *args]
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=30)


def _tree(root: Path) -> dict[str, tuple[int, str]]:
    """Every path under root: its mode and its content (a link's target)."""
    out = {}
    for path in sorted(root.rglob("*")):
        st = path.lstat()
        body = os.readlink(path) if path.is_symlink() else path.read_text() if path.is_file() else ""
        out[str(path.relative_to(root))] = (st.st_mode, body)
    return out


def test_install_dry_run_changes_nothing(tmp_path: Path) -> None:
    root = _fake_root(tmp_path)
    before = _tree(root)
    result = _install(root, "--role", "companion", "--drone", "d1", "--dry-run")
    assert result.returncode == 0, result.stderr
    assert _tree(root) == before
    assert "+ install -D -m 0644" in result.stdout and "companion@d1.service" in result.stdout


@pytest.mark.skipif(os.geteuid() != 0, reason="useradd --prefix and chown need root")
@pytest.mark.parametrize(("role", "files"), [
    ("companion", {
        "etc/systemd/system/companion@.service": 0o644,
        "etc/udev/rules.d/90-gammawatch.rules": 0o644,
        "etc/chrony/conf.d/gammawatch.conf": 0o644,
        "etc/mavlink-router/main.conf": 0o644,
        "etc/gammawatch/companion.toml": 0o640,
        "opt/gammawatch/share/deploy-pi.md": 0o644,  # the units' Documentation=
    }),
    ("ground", {
        "etc/systemd/system/gammawatch-ground.service": 0o644,
        "etc/systemd/system/gammawatch-dashboard.service": 0o644,
        "etc/udev/rules.d/90-gammawatch.rules": 0o644,
        "etc/chrony/conf.d/gammawatch.conf": 0o644,
        "etc/gammawatch/ground.toml": 0o640,
        "etc/gammawatch/dashboard.toml": 0o640,
        "etc/gammawatch/dashboard.token": 0o640,  # dashboard.token_file: the operators' token, made once
        "opt/gammawatch/share/deploy-pi.md": 0o644,
    }),
])
def test_install_into_a_root(role: str, files: dict[str, int], tmp_path: Path) -> None:
    root = _fake_root(tmp_path)
    keys = root / "etc/gammawatch/keys"  # as `ground_station keys` leaves them: root's, 0600
    keys.mkdir(parents=True)
    for name in ("ca.key", "ca.pem", "d1.key", "d1.pem", "d1.toml"):
        (keys / name).touch(mode=0o600)
    args = ("--role", role, "--drone", "d1") if role == "companion" else ("--role", role)
    result = _install(root, *args)
    assert result.returncode == 0, result.stderr
    user = next(line.split(":") for line in (root / "etc" / "passwd").read_text().splitlines() if line.startswith("gammawatch:"))
    group = next(line.split(":") for line in (root / "etc" / "group").read_text().splitlines() if line.startswith("gammawatch:"))
    assert user[6] == "/usr/sbin/nologin" and int(user[2]) < 1000  # a system account
    for rel, mode in files.items():
        st = (root / rel).stat()
        assert stat.S_IMODE(st.st_mode) == mode, rel
    gammawatch_etc = (root / "etc" / "gammawatch").stat()
    assert stat.S_IMODE(gammawatch_etc.st_mode) == 0o750 and gammawatch_etc.st_gid == int(group[2])
    for name in ("ca.pem", "d1.key", "d1.pem", "d1.toml"):  # the service reads them through its group
        st = (keys / name).stat()
        assert (stat.S_IMODE(st.st_mode), st.st_gid) == (0o640, int(group[2])), name
    assert stat.S_IMODE((keys / "ca.key").stat().st_mode) == 0o600 and "ca.key" in result.stderr  # it belongs offline
    # the last makestep wins and Debian's comes after conf.d: a companion's must be the only one
    makesteps = [line for line in (root / "etc/chrony/chrony.conf").read_text().splitlines() if line.startswith("makestep ")]
    assert makesteps == ([] if role == "companion" else ["makestep 1 3"])
    assert (root / "etc/chrony/conf.d/gammawatch.conf").read_text() == (DEPLOY / "chrony" / f"{role}.conf").read_text()
    wants = root / "etc/systemd/system/multi-user.target.wants"
    units = ["companion@d1.service"] if role == "companion" else ["gammawatch-ground.service", "gammawatch-dashboard.service"]
    assert sorted(p.name for p in wants.iterdir()) == sorted(units)
    for unit in units:
        assert os.readlink(wants / unit) == "/etc/systemd/system/" + unit.replace("@d1.", "@.")

    # a second run changes nothing, and an operator's edit of a config survives it
    (root / "etc/gammawatch" / f"{'companion' if role == 'companion' else 'ground'}.toml").write_text("# edited on site\n")
    before = _tree(root)
    again = _install(root, *args)
    assert again.returncode == 0, again.stderr
    assert _tree(root) == before
    assert "+ install" not in again.stdout and "useradd" not in again.stdout


def test_install_refuses_a_companion_without_its_drone(tmp_path: Path) -> None:
    result = _install(_fake_root(tmp_path), "--role", "companion", "--dry-run")
    assert result.returncode == 2 and "--drone" in result.stderr
    result = _install(_fake_root(tmp_path / "x"), "--role", "companion", "--drone", "d1/../x", "--dry-run")
    assert result.returncode == 2


def test_shellcheck() -> None:
    shellcheck = shutil.which("shellcheck")
    if shellcheck is None:
        pytest.skip("shellcheck is not installed")
    result = subprocess.run([shellcheck, str(INSTALL)], check=False, capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stdout


def test_mavlink_router_serves_the_companion_url() -> None:
    """The companion's mavlink URL in the template is where mavlink-router sends (Normal mode)."""
    conf = (DEPLOY / "mavlink-router" / "main.conf").read_text()
    section = conf.split("[UdpEndpoint companion]")[1].split("[")[0]
    port = re.search(r"^Port = (\d+)$", section, re.M).group(1)
    assert re.search(r"^Mode = Normal$", section, re.M) and re.search(r"^Address = 127\.0\.0\.1$", section, re.M)
    template = (DEPLOY / "config" / "companion.toml").read_text()
    assert f'mavlink = "udpin://127.0.0.1:{port}"' in template
    assert re.search(r"^Device = /dev/serial0$", conf, re.M) and re.search(r"^Baud = 921600$", conf, re.M)


def test_udev_rules_parse() -> None:
    """Each rule is KEY[{attr}] OP "value" pairs (udev(7)); udevadm verify is newer than Bookworm's systemd."""
    pair = r'[A-Z_]+(\{[^}]+\})?(==|!=|\+=|:=|=)"[^"]*"'
    rules = [line for line in (DEPLOY / "udev" / "90-gammawatch.rules").read_text().splitlines() if line and not line.startswith("#")]
    assert rules
    for rule in rules:
        assert re.fullmatch(rf"{pair}(, {pair})*", rule), rule
        assert re.search(r'(SYMLINK\+=|GROUP=)"', rule), rule


@pytest.mark.skipif(os.geteuid() != 0, reason="useradd --prefix and chown need root")
def test_install_under_another_prefix(tmp_path: Path) -> None:
    """The units run the venv, and point to the notes, where --prefix put them."""
    root = _fake_root(tmp_path)
    result = _install(root, "--role", "companion", "--drone", "d1", "--prefix", "/srv/gw")
    assert result.returncode == 0, result.stderr
    text = (root / "etc/systemd/system/companion@.service").read_text()
    assert "ExecStart=/srv/gw/venv/bin/python -m gammawatch.companion" in text and "/opt/gammawatch" not in text
    assert (root / "srv/gw/share/deploy-pi.md").is_file()
    assert text == (DEPLOY / "systemd" / "companion@.service").read_text().replace("/opt/gammawatch/", "/srv/gw/")
