"""The robot role (`zenform robot`): one robot process, running the control law for its slot
(`--id`, or a slot the world hands it with `--join`) until a signal stops it.

This is what the fork server (`zenform.host.spawn`) preloads: importing it costs argparse,
`zenform.args` and `protocol.errors`, not the parser of every verb; the robot's work
(`agents.robot`, the session) is imported when `main` runs, and the fork server preloads that
too.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field

from ..args import OneLineParser, host_name, integer, this_host
from .common import ZenohOptions, add_zenoh_arguments, close_bus, exit_code, open_bus, zenoh_options

VERB = "robot"


@dataclass(frozen=True)
class RobotConfig:
    """One robot: its slot (`id`, or None to join a free one), the host it declares, and, for a
    robot whose law is an external ROS 2 node, that node's domain and namespace."""

    id: int | None
    host: str
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    ros2_controller: bool = False
    domain_id: int | None = None  # with ros2_controller (default 0 there)
    prefix: str | None = None  # with ros2_controller (default zenform.ros2.DEFAULT_PREFIX there)

    @property
    def join(self) -> bool:
        """No fixed slot: the world hands this robot a free one."""
        return self.id is None


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of `zenform robot` (its Zenoh options included)."""
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", type=integer(0), help="this robot's slot id")
    who.add_argument("--join", action="store_true", help="no id: ask the world for a free slot")
    p.add_argument("--host", type=host_name, default=this_host(), metavar="NAME",
                   help="the host name this robot declares (token <ns>/alive/host/NAME/<id>), so that "
                        "host's relay serves it (default: this machine's host name)")
    from .. import ros2

    ros2.controller_arguments(p)
    add_zenoh_arguments(p)


def config_from(args: argparse.Namespace) -> RobotConfig:
    """The config the flags of `add_arguments` gave."""
    return RobotConfig(id=args.id, host=args.host, zenoh=zenoh_options(args), ros2_controller=args.ros2_controller,
                       domain_id=args.domain_id, prefix=args.prefix)


def parser() -> argparse.ArgumentParser:
    """`zenform robot`'s own parser, the same flags, messages and exit codes as the verb's."""
    p = OneLineParser(prog=f"zenform {VERB}")
    add_arguments(p)
    return p


def run_argv(argv: list[str], robot_parser: argparse.ArgumentParser | None = None) -> int:
    """`zenform robot ARGV...` (ARGV without the verb) to its exit code, without the CLI:
    `robot_parser` is one `parser()` built beforehand (the fork server builds it once). Bad
    arguments exit 2 with the verb's one line (an unknown one is the `zenform` parser's)."""
    args, unknown = (robot_parser or parser()).parse_known_args(argv)
    if unknown:
        OneLineParser(prog="zenform").error(f"unrecognized arguments: {' '.join(unknown)}")
    return exit_code(VERB, lambda: main(config_from(args)))


def main(config: RobotConfig) -> int:
    """Run the robot until a signal: exit code 0 (a signal ends a robot's work normally)."""
    from agents.robot import run_robot
    from protocol.process import stop_on_signals

    from .. import ros2

    ros = ros2.controller_options(config.ros2_controller, config.domain_id, config.prefix,
                                  secure=bool(config.zenoh.secure))  # refused before any session
    stop = stop_on_signals()
    keys, bus = open_bus(config.zenoh, VERB, robot_id=config.id)

    def say(line: str) -> None:
        print(f"zenform robot: {line}", file=sys.stderr, flush=True)

    try:
        if ros is not None:
            from ..ros2.controller import serve

            return serve(config.zenoh, config.id, config.host, keys, bus, stop, say, domain_id=ros[0], prefix=ros[1])
        run_robot(bus, keys, config.id, stop, on_wait=say, host=config.host)
    finally:
        close_bus(bus)
    return 0
