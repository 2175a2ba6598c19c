"""The `zenform` command: it parses and dispatches, one module per verb or group of verbs.

- `roles`: the verbs that run one role of a swarm (`world`, `robot`, `robots`, `relay`,
  `record`, `chaos`); each builds the role's typed config and calls its `main(config)`
  (`zenform.roles`, `zenform.host.robots`, `zenform.host.chaos`);
- `swarm`: `run`, `soak`, `bench`, `babble` and `router`;
- `logs`: `info`, `resim`, `replay`, `plot` and `export`;
- `live`: `monitor`, `foxglove` and `ros2`;
- elsewhere, registered here: `recover` (zenform.logs.recover), `sweep` (zenform.study.cli),
  `secure` (zenform.secure).

Every verb turns bad input into one line on stderr and exit code 2; a run that fails exits 1
(`zenform.roles.common.exit_code`). Heavy imports happen inside the verbs. A forked robot does
not come here: it starts from its role (`zenform.roles.robot`, see `zenform.host.robot_entry`).
"""

from __future__ import annotations

import argparse
import atexit
import os
import sys

from ..args import OneLineParser


def build_parser() -> argparse.ArgumentParser:
    """The `zenform` parser: one subcommand per verb, each setting `func` to what runs it; nothing
    heavy (numpy for plot) is imported."""
    from .. import secure
    from ..logs import recover
    from ..study.cli import register as register_sweep
    from . import live, logs, roles, swarm

    p = OneLineParser(prog="zenform", description="Formation control of anonymous robots as a real swarm over Zenoh.")
    sub = p.add_subparsers(dest="verb", metavar="VERB", parser_class=OneLineParser)
    sub.required = True
    swarm.register_run(sub)
    roles.register_world(sub)
    roles.register_robot(sub)
    roles.register_robots(sub)
    roles.register_relay(sub)
    swarm.register_babble(sub)
    roles.register_record(sub)
    logs.register_logs(sub)  # info, resim, replay
    live.register_live(sub)  # monitor, foxglove
    roles.register_chaos(sub)
    swarm.register_soak(sub)
    swarm.register_bench(sub)
    logs.register_plot(sub)
    recover.register(sub)
    logs.register_export(sub)
    live.register_ros2(sub)
    register_sweep(sub)
    secure.register(sub)
    swarm.register_router(sub)
    return p


def main(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> int:
    """`zenform ARGV...` to its exit code. `parser`: one `build_parser()` made beforehand."""
    from ..roles.common import exit_code

    args = (parser or build_parser()).parse_args(argv)
    code = exit_code(args.verb, lambda: args.func(args))
    if argv is None:  # this process's own command (the console script, python -m zenform)
        _leave_before_zenoh_can_abort(code)
    return code


def _leave_before_zenoh_can_abort(code: int) -> None:
    """The verb is done: everything it writes is closed, its Zenoh sessions too. Where it opened
    one, exit now, without the interpreter's finalization: a Zenoh runtime thread that lets go of
    a Python callback while the interpreter finalizes is made to exit by CPython (pthread_exit),
    which the Rust frames under it turn into an abort (SIGABRT, "FATAL: exception not rethrown";
    seen once in CI, from a world at the end of a complete run)."""
    from protocol.bus import zenoh_was_opened

    if not zenoh_was_opened():
        return
    # The atexit hooks still run (the fork server's leftover robots are killed there:
    # zenform.host.spawn). Every verb has joined the threads whose work counts before it returns;
    # the rest (a thread pool's idle workers) would only be told to stop.
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass  # a reader gone (`| head`) or a stream closed: nothing more to say anyway
    os._exit(code)
