"""The verbs that run one role of a swarm: `world`, `robot`, `robots` (the supervisor), `relay`,
`record` and `chaos`. Each role's flags, config and entry point live with the role
(`zenform.roles.*`, `zenform.host.robots`, `zenform.host.chaos`); a verb here registers them and
calls the role's `main` with the config its flags give."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from types import ModuleType


def _verb(sub, name: str, help_text: str, role: ModuleType) -> argparse.ArgumentParser:
    """Add verb `name` running `role`: its flags, then `role.main(role.config_from(args))`."""
    p = sub.add_parser(name, help=help_text)
    role.add_arguments(p)
    p.set_defaults(func=_dispatch(role))
    return p


def _dispatch(role: ModuleType) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        return role.main(role.config_from(args))

    run.__name__ = f"run_{role.__name__.rsplit('.', 1)[-1]}"
    return run


def register_world(sub) -> None:
    """`world`."""
    from ..roles import world

    _verb(sub, "world", "the world process: physics, sensors, tick loop", world)


def register_robot(sub) -> None:
    """`robot`."""
    from ..roles import robot

    _verb(sub, "robot", "one robot process", robot)


def register_robots(sub) -> None:
    """`robots`."""
    from ..host import robots

    _verb(sub, "robots", "this host's robots, one process each, supervised", robots)


def register_relay(sub) -> None:
    """`relay`."""
    from ..roles import relay

    _verb(sub, "relay", "compute this host's robots' sensing from world/state (scale-out)", relay)


def register_record(sub) -> None:
    """`record`."""
    from ..roles import recorder

    _verb(sub, "record", "record every message of a swarm to MCAP", recorder)


def register_chaos(sub) -> None:
    """`chaos`."""
    from ..host import chaos
    from ..roles.common import add_zenoh_arguments

    p = _verb(sub, "chaos", "inject faults into a running swarm (zenform run or by hand)", chaos)
    add_zenoh_arguments(p)
