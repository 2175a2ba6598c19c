"""A robot process forked by the fork server (`zenform.host.spawn`): from here on it is
`zenform robot ARGS`, as if exec'd: the same parsing, signal handling and exit codes.

The fork server has imported what a robot needs (zenoh, msgpack, protocol, the agent, the
robot's role `zenform.roles.robot`, and this module, which builds that role's parser) but
opened no Zenoh session and started no thread, so forking it is safe; the session is opened
here, in the child, by the robot itself. Nothing here imports `zenform.cli`: a robot parses
`robot --id 3 ...` with its own parser, not the one of every verb.
"""

from __future__ import annotations

import gc
import io
import os
import signal
import sys
from pathlib import Path

from ..roles import robot
from .children import SUPERVISED_ENV

_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}
PR_SET_PDEATHSIG = 1


# Built once, when the fork server imports this module: `zenform robot`'s parser, with what it
# imports on the way (argparse's own lazy imports). Each child parses with this one.
PARSER = robot.parser()


def run(args: list[str], log_path: str, launcher_pid: int) -> None:
    """The fork server child's target: `args` are the `zenform` arguments (`robot --id 3 ...`,
    always the robot verb: `spawn.robot_args`)."""
    # Only stdin, stdout and stderr, as an exec'd child has: the fork server hands each child its
    # own end of the launcher's "alive" pipe, and a robot holding it would keep the fork server
    # (and so itself, by PR_SET_PDEATHSIG) alive after the launcher is gone.
    os.closerange(3, _fd_limit())
    os.setsid()  # its own session and process group: the launcher signals it by pid, as an exec'd child
    # Until setsid it was in the launcher's process group: a stop signal pending now was sent to that
    # group (a Ctrl-C of the whole run while it starts), not to this robot. The run is stopping: end
    # now, with that signal's exit code, before any Python handler could print a traceback.
    pending = signal.sigpending() & _STOP_SIGNALS
    if pending:
        os._exit(128 + min(pending))
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)  # the launcher blocks them while it starts us
    _die_with_parent(launcher_pid)
    _redirect(log_path)
    os.environ[SUPERVISED_ENV] = "1"  # a launcher has it: its process faults are the launcher's to do
    gc.freeze()  # what the fork server imported stays shared: no collection touches (and copies) it
    sys.argv = [str(Path(__file__).parent.parent / "__main__.py"), *args]  # zenform/__main__.py
    sys.exit(robot.run_argv(args[1:], PARSER))


def _fd_limit() -> int:
    try:
        return max(3, min(os.sysconf("SC_OPEN_MAX"), 1 << 20))
    except (OSError, ValueError):
        return 1 << 16


def _die_with_parent(launcher_pid: int) -> None:
    """SIGTERM when the fork server goes, which it does when the launcher does (Linux); and if the
    launcher went before this process could ask for that, go now."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        return  # not Linux: the launcher's own teardown is what stops its children
    if not _alive(launcher_pid):
        os._exit(1)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_bytes().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in (b"Z", b"X")


def _redirect(log_path: str) -> None:
    """Stdin from /dev/null; stdout and stderr to the robot's log, unbuffered (PYTHONUNBUFFERED)."""
    null = os.open(os.devnull, os.O_RDONLY)
    log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(null, 0)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(null)
    os.close(log)
    # typeshed makes sys.__stdin__ and co. Final; a forked robot rebinds them on purpose
    sys.stdin = sys.__stdin__ = open(0, closefd=False)  # type: ignore[misc]  # noqa: SIM115 - fd 0 for the process's life
    sys.stdout = sys.__stdout__ = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), encoding="utf-8",  # type: ignore[misc]
                                                   write_through=True, line_buffering=True)
    sys.stderr = sys.__stderr__ = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), encoding="utf-8",  # type: ignore[misc]
                                                   errors="backslashreplace", write_through=True,
                                                   line_buffering=True)

