"""Child processes of this host's launchers (`zenform run`, `zenform robots`, `zenform bench`).

Owns how a launcher starts and stops the processes it is responsible for: `Children` (each
child in its own session and process group, its log in `<logdir>/<name>.log`, SIGTERM then
SIGKILL by group, and PR_SET_PDEATHSIG so nothing outlives the launcher), `zenform_argv`,
`free_port` and `wait_for_port` (a router coming up), `signal_group`, and
`interrupt_on_signals` (SIGINT and SIGTERM as KeyboardInterrupt in the launcher, never half-way
through starting, polling or waiting for a child: see `deferred_interrupts`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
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
        with starting_child():
            proc = Child(argv, stdin=subprocess.PIPE if capture_stdio else subprocess.DEVNULL,
                         stdout=subprocess.PIPE if capture_stdio else log,
                         stderr=log, start_new_session=True, env=env, preexec_fn=_die_with_parent)
            self.procs[name] = proc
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
    """In the child, before exec: get SIGTERM if the launcher dies, even by SIGKILL (Linux).

    Until `start_new_session` made it a group of its own, the child was in the launcher's: a
    Ctrl-C of the whole run sent then is pending here. The handlers go back to the defaults
    before the signals are unblocked, so such a signal ends the child quietly; the launcher's
    Python handler, inherited by the fork, would raise in this function and fail the launcher's
    Popen with "Exception occurred in preexec_fn"."""
    for sig in _STOP_SIGNALS:
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the launcher's own teardown is what stops the children


class Child(subprocess.Popen):
    """A `subprocess.Popen` that a Ctrl-C never interrupts half-way through `poll` or `wait`.

    Both take Popen's private waitpid lock; a KeyboardInterrupt raised between its acquisition and
    the `try` that releases it leaves it held for ever, after which `poll` says "running" of a
    child that has exited and `wait` blocks for good (CPython's subprocess does not guard that
    window). The interrupt is raised when the call returns instead (`deferred_interrupts`)."""

    def poll(self) -> int | None:
        """As `Popen.poll`, a stop signal meanwhile raised once it returned."""
        with deferred_interrupts():
            return super().poll()

    def wait(self, timeout: float | None = None) -> int:
        """As `Popen.wait`, a stop signal meanwhile raised once it returned."""
        with deferred_interrupts():
            return super().wait(timeout)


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
    """Which stop signal `interrupt_on_signals` turned into KeyboardInterrupt last (None: none
    yet), and whether one waits for the main thread to leave `deferred_interrupts`."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.deferring = 0
        self.pending = False


_interrupts: Interrupts | None = None  # this process's, once interrupt_on_signals was called


def interrupt_on_signals() -> Interrupts:
    """From now on SIGINT and SIGTERM raise KeyboardInterrupt in the main thread, even where the
    caller started this process with SIGINT ignored (a non-interactive shell's background job,
    some CI runners), except inside `deferred_interrupts`, which raises it on leaving; the record
    returned says which signal came."""
    global _interrupts
    got = _interrupts = Interrupts()

    def interrupt(signum: int, _frame: object) -> None:
        got.signum = signum
        if got.deferring:
            got.pending = True
            return
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    return got


@contextlib.contextmanager
def starting_child() -> Iterator[None]:
    """No Ctrl-C between starting a child and knowing about it: a child we do not know about is one
    we cannot stop. The stop signals are blocked in this thread while it forks (the child inherits
    the mask and resets the handlers before it unblocks them), and `deferred_interrupts` keeps this
    thread's handler from raising half-way through when another thread took the signal."""
    with deferred_interrupts():
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """A section of the main thread that a stop signal does not interrupt: the KeyboardInterrupt
    `interrupt_on_signals` would raise inside it is raised when the section ends (a section inside
    another: when the outer one ends). In any other thread, or before `interrupt_on_signals`,
    nothing changes (signal handlers run in the main thread only)."""
    got = _interrupts
    if got is None or threading.current_thread() is not threading.main_thread():
        yield
        return
    got.deferring += 1
    try:
        yield
    finally:
        got.deferring -= 1
        if not got.deferring and got.pending:
            got.pending = False
            raise KeyboardInterrupt
