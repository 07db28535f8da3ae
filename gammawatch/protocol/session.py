"""Zenoh sessions from the deployment's ``[zenoh]`` section: the ground station's and a companion's.

Every endpoint is explicit and multicast scouting is off unless the config turns it on:
Zenoh's defaults would listen on, and scout, every interface.

With ``[zenoh.access]`` the ground station's session enforces Zenoh's access control, deny by
default (docs/security.md). Every companion and the dashboard is a client of the station, so
everything they put or subscribe to crosses the station's links, where the rules apply to each
message in (ingress) and out (egress); the station's own puts are filtered only on the way out.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import zenoh

from ..config import AccessSection, ZenohSection
from .keys import Keys

_log = logging.getLogger("gammawatch.protocol.session")

_TLS_KEYS = (
    "root_ca_certificate", "listen_certificate", "listen_private_key",
    "connect_certificate", "connect_private_key",
)


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs}


def access_control(access: AccessSection) -> dict[str, Any]:
    """Zenoh's ``access_control`` for the station: what each certificate's common name may do on its link.

    A subscriber is let through only if its key expression lies inside a rule's (Zenoh matches
    inclusion, not overlap): the companions' and the dashboard's subscriptions are the wildcards of
    ``Keys`` or single tiles inside them. The station's interest in what a client may put
    (``declare_subscriber``, egress) is let out too: a client's declared publisher sends only
    what it knows someone subscribes to, and the station subscribes with the wildcards
    (``drone/*/state/*/*``), which no rule naming one drone's key would include. A drone may ask
    for the latest states (``Keys.states``), which only the station answers.
    """
    k = Keys(access.mission)
    team_reads = [k.globals, k.rota, k.tiles, k.states, k.detections, k.custodies, k.commands]
    operator_reads = [*team_reads, k.acks]
    station_puts = [k.tiles, k.globals, k.rota, k.partials]
    rules = [
        _rule("team-subscribes", "ingress", ["declare_subscriber"], team_reads),
        _rule("team-hears", "egress", ["put"], team_reads),
        _rule("operator-subscribes", "ingress", ["declare_subscriber"], operator_reads),
        _rule("operator-hears", "egress", ["put"], operator_reads),
        _rule("snapshot-asked", "ingress", ["query"], [k.snapshot]),
        _rule("snapshot-answered", "egress", ["reply", "declare_queryable"], [k.snapshot]),
        _rule("states-asked", "ingress", ["query"], [k.states]),
        _rule("states-answered", "egress", ["reply", "declare_queryable"], [k.states]),
        _rule("commands-put", "ingress", ["put"], [k.commands]),
        _rule("commands-heard", "egress", ["declare_subscriber"], [k.commands]),
        _rule("team-heard", "egress", ["declare_subscriber"], [k.states, k.detections, k.acks, k.custodies]),
        # the station's own certificate (a shard, a recorder): it reads everything, puts what the station puts
        _rule("station-subscribes", "ingress", ["declare_subscriber"], [f"{k.prefix}**"]),
        _rule("station-hears", "egress", ["put"], [f"{k.prefix}**"]),
        _rule("station-puts", "ingress", ["put"], station_puts),
        _rule("station-heard", "egress", ["declare_subscriber"], station_puts),
    ]
    subjects = [{"id": name, "cert_common_names": [name]} for name in (access.ground, access.dashboard, *access.drones)]
    policies = [
        {"subjects": [access.ground], "rules": ["station-subscribes", "station-hears", "station-puts", "station-heard",
                                                 "snapshot-asked", "snapshot-answered"]},
        {"subjects": [access.dashboard], "rules": ["operator-subscribes", "operator-hears", "commands-put", "commands-heard",
                                                    "snapshot-asked", "snapshot-answered"]},
    ]
    for drone in access.drones:
        # a drone puts its own keys only, and claims custody of any object: custody keys are per object
        own = [k.drone_states(drone), k.detection(drone), k.ack(drone), k.custodies]
        rules.append(_rule(f"{drone}-puts", "ingress", ["put"], own))
        policies.append({"subjects": [drone], "rules": ["team-subscribes", "team-hears", "team-heard", "snapshot-asked",
                                                         "snapshot-answered", "states-asked", "states-answered", f"{drone}-puts"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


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
    """The ground station's session: it listens on ``zenoh.listen`` and, with ``zenoh.access``, enforces it."""
    config = zenoh_config(z, mode=z.mode, listen=z.listen, connect=z.connect)
    if z.access is not None:
        config.insert_json5("access_control", json.dumps(access_control(z.access)))
        _log.info("Zenoh secured: mutual TLS, access control for %s", ", ".join((z.access.ground, z.access.dashboard, *z.access.drones)))
    else:
        # ZenohSection refuses this off the loopback unless zenoh.insecure says it is meant
        _log.warning("Zenoh without credentials on %s: any process that reaches it may put on every key", ", ".join(z.listen))
    return zenoh.open(config)


def companion_session(z: ZenohSection, listen: tuple[str, ...] = ()) -> zenoh.Session:
    """A companion's (or any other client's) session: it connects to the ground station.

    It opens even while the ground station is down (started later, or restarting) and keeps
    trying to reach it: a companion must come up and hold its vehicle safe on its own.
    """
    config = zenoh_config(z, mode=z.companion_mode, listen=listen, connect=z.listen + z.connect)
    config.insert_json5("connect/exit_on_failure", "false")
    config.insert_json5("connect/timeout_ms", "0")
    return zenoh.open(config)
