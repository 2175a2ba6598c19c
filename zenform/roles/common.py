"""What every role shares: its Zenoh options (flags, typed config, session), and how its
entry point turns errors into one line on stderr and an exit code.

Light on purpose (argparse, the stdlib and `protocol.errors`): a forked robot imports it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from protocol.errors import BadInput, ZenformError

from ..args import duration, integer, one_line

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_SECURE_ENDPOINT = "tls/127.0.0.1:7447"

# Whose certificate and password a verb uses in secure mode (robot and babble: robot-<--id>).
IDENTITIES = {"router": "router", "world": "world", "record": "recorder", "relay": "relay",
              "monitor": "operator", "chaos": "operator", "foxglove": "operator"}


@dataclass(frozen=True)
class ZenohOptions:
    """How a role's process reaches the swarm: the `zenoh` flags of its verb."""

    connect: tuple[str, ...] = ()  # routers to connect to (none: the default endpoint, unless a router)
    listen: tuple[str, ...] = ()
    swarm: str = "default"
    zenoh_config: str | None = None  # a Zenoh JSON5 file applied first
    lease_ms: int | None = None
    secure: str | None = None  # secure mode: the directory of `zenform secure init`
    connect_timeout: float | None = None  # seconds; None: wait for a router forever

    def default_endpoint(self) -> str:
        """The router a client connects to by default: TLS in secure mode."""
        return DEFAULT_SECURE_ENDPOINT if self.secure else DEFAULT_ENDPOINT

    def endpoints(self) -> list[str]:
        """The routers a client connects to: `connect`, or the default endpoint."""
        return list(self.connect) or [self.default_endpoint()]

    def forward(self) -> list[str]:
        """These options as arguments, for the children a process starts (robots, relay)."""
        out = []
        for ep in self.endpoints():
            out += ["--connect", ep]
        out += ["--swarm", self.swarm]
        for flag, value in (("--zenoh-config", self.zenoh_config), ("--lease-ms", self.lease_ms),
                            ("--connect-timeout", self.connect_timeout), ("--secure", self.secure)):
            if value is not None:
                out += [flag, str(value)]
        return out


def add_zenoh_arguments(p: argparse.ArgumentParser, *, listen: bool = False) -> None:
    """The `zenoh` group of a verb's flags (read back by `zenoh_options`)."""
    g = p.add_argument_group("zenoh")
    g.add_argument("--connect", "-e", action="append", default=[], metavar="EP",
                   help=f"endpoint of a router to connect to (repeatable; default {DEFAULT_ENDPOINT})")
    if listen:
        g.add_argument("--listen", "-l", action="append", default=[], metavar="EP",
                       help="endpoint to listen on (repeatable)")
    g.add_argument("--swarm", default="default", help="swarm name: keys live under zenform/<swarm> (default: default)")
    g.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file applied first")
    # Zenoh takes any integer here, and a session with a lease of -5 or 0 ms never comes up.
    g.add_argument("--lease-ms", type=integer(1, 3_600_000), metavar="MS",
                   help="Zenoh lease (loss detection of frozen peers)")
    g.add_argument("--secure", metavar="DIR",
                   help="secure mode: mutual TLS, password and access control from DIR (zenform secure init)")
    g.add_argument("--connect-timeout", type=duration(0, strict=True), metavar="S",
                   help="give up if no router accepts this process within S s (default: wait for it forever)")


def zenoh_options(args: argparse.Namespace) -> ZenohOptions:
    """The options `add_zenoh_arguments` parsed."""
    return ZenohOptions(connect=tuple(args.connect), listen=tuple(getattr(args, "listen", None) or ()),
                        swarm=args.swarm, zenoh_config=args.zenoh_config, lease_ms=args.lease_ms,
                        secure=args.secure, connect_timeout=args.connect_timeout)


def open_bus(z: ZenohOptions, verb: str, *, mode: str = "client", robot_id: int | None = None):
    """(Keys, ZenohBus) of a session for `zenform VERB` (in secure mode with VERB's identity:
    robot and babble that of `robot_id`)."""
    from protocol import Keys, open_session, zenoh_config
    from protocol.bus import ZenohBus, barriers_allowed
    from protocol.process import Stopped

    keys = Keys(z.swarm)
    secure = _secure_profile(z, verb, robot_id)
    connect = list(z.connect) or ([] if mode == "router" else [z.default_endpoint()])
    timeout_s = z.connect_timeout
    cfg = zenoh_config(mode=mode, connect=connect, listen=list(z.listen), config_file=z.zenoh_config, lease_ms=z.lease_ms,
                       secure=secure, connect_timeout_ms=-1 if timeout_s is None else max(1, round(timeout_s * 1000)))
    try:
        return keys, ZenohBus(open_session(cfg, secure=secure is not None, who=f"zenform {verb}"),
                              barriers=barriers_allowed(secure, z.zenoh_config))
    except Stopped:
        raise
    except ZenformError as err:
        if timeout_s is not None and mode == "client" and secure is None:
            raise ZenformError(f"no router answered at {', '.join(connect)} within {timeout_s:g} s") from None
        raise err


def _secure_profile(z: ZenohOptions, verb: str, robot_id: int | None):
    if not z.secure:
        return None
    from protocol.secure import SecureProfile, robot_identity

    if verb == "robot" and robot_id is None:
        raise BadInput("--join: in secure mode a robot's slot is the one its certificate names: give --id")
    if verb in ("robot", "babble") and robot_id is not None:
        identity: str | None = robot_identity(robot_id)
    else:
        identity = IDENTITIES.get(verb)
    if identity is None:  # e.g. replay: it puts what robots and the world put, which no one identity may
        raise BadInput(f"--secure: zenform {verb} has no identity in secure mode (its puts would be denied)")
    return SecureProfile.load(z.secure, identity, z.swarm)


def close_bus(bus, linger_s: float | None = None) -> None:
    """Close the Zenoh session (after `linger_s` for the last puts to leave; None: Zenoh's
    LINGER_S); if Zenoh hangs, leave without waiting for it (work is saved)."""
    if not (bus.close() if linger_s is None else bus.close(linger_s=linger_s)):
        print("zenform: warning: zenoh session did not close within 5 s; exiting anyway",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(0)


def write_json(path: str, data: object) -> None:
    """Write `data` as indented JSON to `path` (checked when parsed: see `args.output_file`),
    making the directories on the way."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=2) + "\n")


def exit_code(verb: str, call: Callable[[], int | None]) -> int:
    """Run a verb's work and give its exit code: a signal before the work began is its code, bad
    input one line and 2, a failed run one line and 1 (`ZenformError.exit_code`), Ctrl-C 130, a
    closed stdout 141. Never a traceback for any of these."""
    from protocol.process import Stopped

    try:
        return int(call() or 0)
    except Stopped as stopped:  # a signal before the work began (waiting for a router): no error, its code
        print(f"zenform {verb}: {one_line(str(stopped))}", file=sys.stderr, flush=True)
        return stopped.exit_code
    except ZenformError as err:
        print(f"zenform: error: {one_line(str(err))}", file=sys.stderr, flush=True)
        return err.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `zenform info LOG | head`: the reader has all it wanted
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - the interpreter's final flush must not fail too
        except OSError:
            pass
        return 141
