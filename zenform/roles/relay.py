"""The relay role (`zenform relay`): compute the sensing of this host's robots from world/state,
so the world need not, until a signal stops it; prints its counts at the end."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field

from protocol.errors import BadInput

from ..args import host_name, robot_ids, this_host
from .common import ZenohOptions, add_zenoh_arguments, close_bus, open_bus, zenoh_options

VERB = "relay"


@dataclass(frozen=True)
class RelayConfig:
    """One relay: the robots it serves, fixed (`robots`) or those that declare `host` (both None:
    this machine's), and its name in liveliness (default: the host name)."""

    robots: tuple[int, ...] | None = None
    host: str | None = None
    name: str | None = None
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)


def add_arguments(rl: argparse.ArgumentParser) -> None:
    """The flags of `zenform relay` (its Zenoh options included)."""
    rl.add_argument("--robots", type=robot_ids(), metavar="IDS",
                    help="fixed robot ids to serve, e.g. 0-4 (default: the robots of --host, as they come and go)")
    rl.add_argument("--host", type=host_name, metavar="NAME",
                    help="serve the robots that declare this host name (zenform robot --host; default: this "
                         "machine's host name)")
    rl.add_argument("--name", type=host_name, metavar="NAME",
                    help="this relay's name in liveliness (default: the host name)")
    add_zenoh_arguments(rl)


def config_from(args: argparse.Namespace) -> RelayConfig:
    """The config the flags of `add_arguments` gave."""
    return RelayConfig(robots=args.robots.ids if args.robots is not None else None, host=args.host, name=args.name,
                       zenoh=zenoh_options(args))


def main(config: RelayConfig) -> int:
    """Relay until a signal: exit code 0."""
    from protocol.process import stop_on_signals
    from world.node.relay import run_relay

    if config.robots is not None and config.host is not None:
        raise BadInput("--robots and --host: give fixed ids (--robots) or this host's robots (--host), not both")
    ids = list(config.robots) if config.robots is not None else None
    host = None if ids is not None else (config.host or this_host())
    name = config.name or host or this_host()
    stop = stop_on_signals()
    keys, bus = open_bus(config.zenoh, VERB)

    def say(line: str) -> None:
        print(f"zenform relay: {line}", file=sys.stderr, flush=True)

    try:
        stats = run_relay(bus, keys, ids, name, stop, host=host, say=say)
    finally:
        close_bus(bus)
    print(f"zenform relay: {stats}", file=sys.stderr)
    return 0
