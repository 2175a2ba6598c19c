"""Child processes of this host's launchers (`zenform run`, `zenform robots`, `zenform bench`).

Owns how a launcher starts and stops the processes it is responsible for: `Children` (each
child in its own session and process group, its log in `<logdir>/<name>.log`, SIGTERM then
SIGKILL by group, and PR_SET_PDEATHSIG so nothing outlives the launcher), `zenform_argv`,
`free_port` and `wait_for_port` (a router coming up), `signal_group`, and
`interrupt_on_signals` (SIGINT and SIGTERM as KeyboardInterrupt in the launcher).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

from protocol.errors import ZenformError


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# In every launcher's child's environment: "a launcher of this host has me; it carries out my
# process faults" (an unsupervised `zenform robot` carries out a kill fault on itself instead).
SUPERVISED_ENV = "ZENFORM_SUPERVISED"


def zenform_argv(*args: str) -> list[str]:
    """The command line of `zenform <args>` run by this Python."""
    return [sys.executable, "-m", "zenform", *args]


class Children:
    """Child processes, each in its own session; logs in `logdir/<name>.log`."""

    def __init__(self, logdir: Path) -> None:
        self.logdir = logdir
        logdir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: list[IO] = []
        self.supervised = True

    def start(self, name: str, argv: list[str], capture_stdio: bool = False) -> subprocess.Popen:
        """Start `argv` as child `name` in its own session, stderr (and stdout unless
        `capture_stdio`) appended to `<name>.log`; the child gets SIGTERM if the launcher dies, and
        SUPERVISED_ENV unless `supervised` is False (this launcher carries out its process faults)."""
        log = open(self.logdir / f"{name}.log", "ab")  # noqa: SIM115 - closed in close(); a restart appends
        self._logs.append(log)
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **({SUPERVISED_ENV: "1"} if self.supervised else {})}
        # No Ctrl-C between starting a child and knowing about it: a child we do not know
        # about is one we cannot stop. (The child unblocks them before exec.)
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            proc = subprocess.Popen(argv, stdin=subprocess.PIPE if capture_stdio else subprocess.DEVNULL,
                                    stdout=subprocess.PIPE if capture_stdio else log,
                                    stderr=log, start_new_session=True, env=env, preexec_fn=_die_with_parent)
            self.procs[name] = proc
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        return proc

    def last_line(self, name: str) -> str:
        """The last line of child `name`'s log ("" if none), to say in an error why it exited."""
        try:
            lines = (self.logdir / f"{name}.log").read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1] if lines else ""

    def stop(self, names: list[str], timeout_s: float) -> None:
        """SIGTERM the named children's groups, wait, then SIGKILL whatever is left."""
        live = [self.procs[n] for n in names if n in self.procs and self.procs[n].poll() is None]
        for p in live:
            signal_group(p, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for p in live:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in live:
            if p.poll() is None:
                signal_group(p, signal.SIGKILL)
                p.wait()

    def close(self) -> None:
        """Stop every child (SIGTERM, SIGKILL after 2 s) and close their log files."""
        self.stop(list(self.procs), 2.0)
        for log in self._logs:
            log.close()


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _die_with_parent() -> None:
    """In the child, before exec: get SIGTERM if the launcher dies, even by SIGKILL (Linux)."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the launcher's own teardown is what stops the children


def signal_group(proc: subprocess.Popen, sig: int) -> None:
    """Send `sig` to a child's process group (it leads one: `Children` starts it in its own session)."""
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def wait_for_port(port: int, router: subprocess.Popen, timeout_s: float) -> None:
    """Until the router accepts TCP on 127.0.0.1:port; ZenformError if it exits or times out first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if router.poll() is not None:
            raise ZenformError("the router exited at start-up")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise ZenformError(f"the router did not listen on port {port} within {timeout_s:g} s")


class Interrupts:
    """Which stop signal `interrupt_on_signals` turned into KeyboardInterrupt last (None: none yet)."""

    def __init__(self) -> None:
        self.signum: int | None = None


def interrupt_on_signals() -> Interrupts:
    """From now on SIGINT and SIGTERM raise KeyboardInterrupt in the main thread, even where the
    caller started this process with SIGINT ignored (a non-interactive shell's background job,
    some CI runners); the record returned says which signal came."""
    got = Interrupts()

    def interrupt(signum: int, _frame: object) -> None:
        got.signum = signum
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    return got
