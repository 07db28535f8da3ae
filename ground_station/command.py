"""``python -m gammawatch.ground_station command --config FILE VERB [DRONE]``: send an operator's command from a script.

It publishes the ``Command`` on ``cmd/<verb>`` over Zenoh (a client of the station's
``zenoh.listen``, as the companions are), then waits up to ``--wait`` seconds for the answers
and prints them: the acks of the companions that carry it out, or, for ``set_gamma``, the γ
the station's globals show (the station alone applies it and acks nothing). The exit code
is 0 when every drone that answered carried it out (and at least one did), 1 when nobody
answered or one refused, 2 for a command that cannot be sent. The dashboard builds its
commands with ``build`` too, so both refuse the same.
"""

from __future__ import annotations

import argparse
import getpass
import math
import sys
import threading
import time

import zenoh

from gammawatch.config import Deployment, load
from gammawatch.errors import ConfigError
from gammawatch.protocol import Ack, Command, Globals, Inbox, Keys, Kind, Tiling, Validator, Verb, encode
from gammawatch.protocol.keys import valid_chunk
from gammawatch.protocol.session import companion_session


class CommandError(ValueError):
    """A command that cannot be sent as asked (the message says what to change)."""


def build(
    cfg: Deployment, verb: str, drone: str | None = None, *, gamma: float | None = None, force: bool = False,
    operator: str, t: float,
) -> Command:
    """The ``Command`` an operator asks for, checked against the deployment before it goes out."""
    try:
        v = Verb(verb)
    except ValueError:
        raise CommandError(f"unknown verb {verb!r}: one of {', '.join(x.value for x in Verb)}") from None
    ids = [d.id for d in cfg.drones]
    if v.one_drone and drone is None:
        raise CommandError(f"{v.value} names one drone: give its id (one of {', '.join(ids)})")
    if not v.one_drone and drone is not None:
        raise CommandError(f"{v.value} is for the whole fleet (or the station): it takes no drone")
    if drone is not None and drone not in ids:
        raise CommandError(f"drone {drone!r} is not in the deployment (its drones: {', '.join(ids)})")
    if v is Verb.SET_GAMMA:
        if gamma is None or isinstance(gamma, bool) or not isinstance(gamma, (int, float)):
            raise CommandError("set_gamma needs the level: --gamma G (a negative number)")
        if not (math.isfinite(gamma) and gamma < 0):
            raise CommandError(f"γ must be a negative number, got {gamma!r}")
    elif gamma is not None or force:
        raise CommandError(f"--gamma and --force go with set_gamma only, not {v.value}")
    if not valid_chunk(operator):
        raise CommandError(f"operator {operator!r} must be 1-64 characters of [A-Za-z0-9_-]")
    return Command(
        field=cfg.field.grid().fingerprint(), t=t, verb=v, operator=operator,
        gamma=None if gamma is None else float(gamma), force=force, drone=drone,
    )


def answering(cfg: Deployment, command: Command) -> set[str]:
    """The drones whose companions answer ``command``: its drone, every drone, or none (γ is the station's)."""
    if command.verb is Verb.SET_GAMMA:
        return set()
    return {command.drone} if command.drone is not None else {d.id for d in cfg.drones}


def default_operator() -> str:
    try:
        name = getpass.getuser()
    except (KeyError, OSError):  # no login name in a bare container
        return "script"
    return name if valid_chunk(name) else "script"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="deployment TOML")
    parser.add_argument("verb", help=f"one of {', '.join(v.value for v in Verb)}")
    parser.add_argument("drone", nargs="?", help="the drone of land and take_off")
    parser.add_argument("--gamma", type=float, help="the level of set_gamma (negative)")
    parser.add_argument("--force", action="store_true", help="set_gamma above J_ub, what the searching team can hold")
    parser.add_argument("--operator", default=default_operator(), help="who sends it, for the record (default: the login name)")
    parser.add_argument("--wait", type=float, default=5.0, help="seconds to wait for the answers (default 5)")


class _Answers:
    """The station's latest globals and the acks of the command, from Zenoh callbacks."""

    def __init__(self) -> None:
        self.command: Command | None = None  # set just before it is sent
        self.expected: set[str] = set()
        self.acks: dict[str, Ack] = {}
        self.globals: Globals | None = None
        self.station_up = threading.Event()
        self.done = threading.Event()
        self._lock = threading.Lock()

    def expect(self, command: Command, drones: set[str]) -> None:
        with self._lock:
            self.command, self.expected = command, drones

    def on_globals(self, g: Globals) -> None:
        with self._lock:
            self.globals, c = g, self.command
        self.station_up.set()
        if c is not None and c.verb is Verb.SET_GAMMA and g.t > c.t and g.gamma == c.gamma:
            self.done.set()

    def on_ack(self, a: Ack) -> None:
        with self._lock:
            c = self.command
            if c is None or a.command_t != c.t or a.verb is not c.verb:
                return  # an answer to another command
            self.acks[a.drone] = a
            everyone = self.expected.issubset(self.acks)
        print(f"{a.drone}: {'done' if a.ok else 'refused'} ({a.verb.value} by {a.operator}){': ' + a.detail if a.detail else ''}")
        if everyone:
            self.done.set()


def send(cfg: Deployment, args: argparse.Namespace) -> int:
    keys = Keys(cfg.mission)
    inbox = Inbox(Validator(keys, Tiling(cfg.field.grid(), cfg.ground.tile_cells), cfg.limits(), max_age=cfg.ground.max_age))
    answers = _Answers()
    try:
        session = companion_session(cfg.zenoh)
    except zenoh.ZError as exc:
        print(f"the ground station is not reachable on {', '.join(cfg.zenoh.listen)} ({exc}): nothing sent", file=sys.stderr)
        return 1
    with session:
        subs = [
            session.declare_subscriber(keys.globals, inbox.callback(Kind.GLOBALS, answers.on_globals)),
            session.declare_subscriber(keys.acks, inbox.callback(Kind.ACK, answers.on_ack)),
        ]
        # sent once the station is heard: a put before the session reaches it would be lost
        if not answers.station_up.wait(max(args.wait, 1.0)):
            print(f"the ground station is not heard on {', '.join(cfg.zenoh.listen)}: nothing sent", file=sys.stderr)
            return 1
        command = build(cfg, args.verb, args.drone, gamma=args.gamma, force=args.force, operator=args.operator, t=time.time())
        answers.expect(command, answering(cfg, command))
        session.put(keys.command(command.verb.value), encode(command))
        print(f"sent {command.verb.value}{' ' + command.drone if command.drone else ''} by {command.operator} (t = {command.t:.3f})")
        answers.done.wait(args.wait)
        for sub in subs:
            sub.undeclare()
    return _verdict(answers)


def _verdict(answers: _Answers) -> int:
    c, g = answers.command, answers.globals
    assert c is not None
    if c.verb is Verb.SET_GAMMA:
        if g is not None and g.gamma == c.gamma:
            print(f"the station flies γ = {g.gamma:g}")
            return 0
        bound = "" if g is None or g.J_ub is None else f"; J_ub = {g.J_ub:.3g}"
        above = g is not None and g.J_ub is not None and c.gamma is not None and c.gamma > g.J_ub and not c.force
        why = ": above what the searching team can hold, --force sets it anyway" if above else ""
        print(f"the station kept γ = {'?' if g is None else f'{g.gamma:g}'}{bound}{why}", file=sys.stderr)
        return 1
    if not answers.acks:
        print(f"nobody acknowledged {c.verb.value} within the wait", file=sys.stderr)
        return 1
    missing = sorted(answers.expected - set(answers.acks))
    if missing:
        print(f"no answer from {', '.join(missing)}")
    return 0 if all(a.ok for a in answers.acks.values()) else 1


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load(args.config)
        if not args.wait > 0:
            raise CommandError(f"--wait must be positive, got {args.wait}")
        build(cfg, args.verb, args.drone, gamma=args.gamma, force=args.force, operator=args.operator, t=time.time())
    except (ConfigError, CommandError, OSError) as exc:
        print(f"command: {exc}", file=sys.stderr)
        return 2
    return send(cfg, args)
