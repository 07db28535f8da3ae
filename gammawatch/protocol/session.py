"""Zenoh sessions from the deployment's ``[zenoh]`` section: the ground station's and a companion's.

Every endpoint is explicit and multicast scouting is off unless the config turns it on:
Zenoh's defaults would listen on, and scout, every interface.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from ..config import ZenohSection

_TLS_KEYS = (
    "root_ca_certificate", "listen_certificate", "listen_private_key",
    "connect_certificate", "connect_private_key",
)


def zenoh_config(z: ZenohSection, *, mode: str, listen: tuple[str, ...], connect: tuple[str, ...]) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(z.multicast_scouting))
    for key in _TLS_KEYS:
        value = getattr(z.tls, key)
        if value is not None:
            config.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    if z.tls.enable_mtls:
        config.insert_json5("transport/link/tls/enable_mtls", "true")
    if z.auth.user is not None and z.auth.password_file is not None:
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(z.auth.user))
        password = Path(z.auth.password_file).read_text().strip()
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    if z.auth.dictionary_file is not None:
        config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(z.auth.dictionary_file))
    return config


def ground_session(z: ZenohSection) -> zenoh.Session:
    """The ground station's session: it listens on ``zenoh.listen``."""
    return zenoh.open(zenoh_config(z, mode=z.mode, listen=z.listen, connect=z.connect))


def companion_session(z: ZenohSection, listen: tuple[str, ...] = ()) -> zenoh.Session:
    """A companion's (or any other client's) session: it connects to the ground station.

    It opens even while the ground station is down (started later, or restarting) and keeps
    trying to reach it: a companion must come up and hold its vehicle safe on its own.
    """
    config = zenoh_config(z, mode=z.companion_mode, listen=listen, connect=z.listen + z.connect)
    config.insert_json5("connect/exit_on_failure", "false")
    config.insert_json5("connect/timeout_ms", "0")
    return zenoh.open(config)
