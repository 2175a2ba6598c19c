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
from collections.abc import MutableMapping

from ..args import OneLineParser

# Which function registers which verbs, in the order `zenform --help` lists them. A function
# that registers several verbs registers them all. Named, not imported: a verb's own modules
# are imported only when that verb is parsed.
REGISTRARS: tuple[tuple[tuple[str, ...], str, str], ...] = (
    (("run",), "zenform.cli.swarm", "register_run"),
    (("world",), "zenform.cli.roles", "register_world"),
    (("robot",), "zenform.cli.roles", "register_robot"),
    (("robots",), "zenform.cli.roles", "register_robots"),
    (("relay",), "zenform.cli.roles", "register_relay"),
    (("babble",), "zenform.cli.swarm", "register_babble"),
    (("record",), "zenform.cli.roles", "register_record"),
    (("info", "resim", "replay"), "zenform.cli.logs", "register_logs"),
    (("monitor", "foxglove"), "zenform.cli.live", "register_live"),
    (("chaos",), "zenform.cli.roles", "register_chaos"),
    (("soak",), "zenform.cli.swarm", "register_soak"),
    (("bench",), "zenform.cli.swarm", "register_bench"),
    (("plot",), "zenform.cli.logs", "register_plot"),
    (("recover",), "zenform.logs.recover", "register"),
    (("export",), "zenform.cli.logs", "register_export"),
    (("ros2",), "zenform.cli.live", "register_ros2"),
    (("sweep",), "zenform.study.cli", "register"),
    (("secure",), "zenform.secure", "register"),
    (("router",), "zenform.cli.swarm", "register_router"),
)


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The `zenform` parser: one subcommand per verb, each setting `func` to what runs it. With
    `verb` (one of the verbs), only that verb's subcommand, which parses its arguments exactly as
    the whole parser does, without importing the other verbs' modules (a process start pays
    for its own verb alone); any other `verb` gives the whole parser. Nothing heavy (numpy for
    plot) is imported either way."""
    import importlib

    p = OneLineParser(prog="zenform", description="Formation control of anonymous robots as a real swarm over Zenoh.")
    sub = p.add_subparsers(dest="verb", metavar="VERB", parser_class=OneLineParser)
    sub.required = True
    for verbs, module, function in REGISTRARS:
        if verb is None or verb in verbs or not any(verb in v for v, _m, _f in REGISTRARS):
            getattr(importlib.import_module(module), function)(sub)
    return p


def verb_of(argv: list[str]) -> str | None:
    """The verb `argv` names: its first word, unless that is an option (`-h`)."""
    return argv[0] if argv and not argv[0].startswith("-") else None


# The variables a BLAS library takes its thread count from (OpenBLAS's own first; numpy's
# wheels bundle OpenBLAS). Any of them set: the user chose, and zenform leaves it.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread(environ: MutableMapping[str, str] = os.environ) -> bool:
    """One BLAS thread in this process and the processes it starts, unless the user set a thread
    count; True if set here. Each role is its own process and a swarm puts dozens on a machine's
    cores, where OpenBLAS's default (a pool of one thread a core, started at `import numpy`)
    costs each process 60 ms of CPU at start and buys nothing: zenform's arrays are a few numbers
    a robot, its results never depend on the thread count (resim is bit for bit whatever the
    BLAS), and a law that wants threads of its own can still be given them (docs/scaling.md).
    Called before numpy is imported: OpenBLAS reads it once, when loaded."""
    if any(environ.get(name) for name in BLAS_THREAD_VARIABLES):
        return False
    environ["OPENBLAS_NUM_THREADS"] = "1"
    return True


def main(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> int:
    """`zenform ARGV...` to its exit code. `parser`: one `build_parser()` made beforehand."""
    if argv is None:  # this process's own command: nothing has imported numpy yet
        one_blas_thread()
    from ..roles.common import exit_code

    words = sys.argv[1:] if argv is None else argv
    args = (parser or build_parser(verb_of(words))).parse_args(argv)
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
