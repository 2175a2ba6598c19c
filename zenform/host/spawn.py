"""Robot processes forked from a fork server instead of exec'd: cheap start-up, shared memory.

An exec'd `zenform robot` pays for a fresh interpreter and its imports (zenoh, msgpack, the
protocol, the agent, the CLI) before it opens its Zenoh session; with 100 robots on 2 cores
that is most of the start-up. Here the stdlib's `multiprocessing` fork server (a process of
its own, started once per launcher) imports all that once and forks a child per robot. Each
robot is still its own OS process with its own Zenoh session; nothing forks once a session
exists (the fork server imports zenoh, which starts no thread, and opens no session), and
the child (`robot_entry.run`) then does what `zenform robot ARGS` does after exec: its own
session and process group (so the launcher signals it by pid, as before), its log as stdout
and stderr, SIGTERM when the launcher goes, the same parsing (the robot role's own parser,
`zenform.roles.robot`, not the CLI's), signals and exit codes.

`ForkingChildren` is the launcher's `Children` with `zenform robot` argvs started this way;
everything else (router, world, recorder, relay, babblers) is exec'd as before. The
environment variable ZENFORM_SPAWN=exec starts robots as plain subprocesses too.
"""

from __future__ import annotations

import atexit
import concurrent.futures
import multiprocessing
import multiprocessing.connection
import multiprocessing.forkserver
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from protocol.errors import BadInput

from . import robot_entry
from .children import Children, deferred_interrupts, starting_child

SPAWN_ENV = "ZENFORM_SPAWN"
MODES = ("forkserver", "exec")
# What the fork server imports before it forks: everything `zenform robot` needs up to its session.
# The robot's role, not the CLI: a robot parses its arguments with its own parser (robot_entry).
PRELOAD = ["zenoh", "msgpack", "protocol", "protocol.process", "agents.robot", "zenform.roles.robot",
           "zenform.host.robot_entry"]
_lock = threading.Lock()  # one reader at a time of a child's exit status
_context = None


def spawn_mode() -> str:
    """How robots are started, from ZENFORM_SPAWN: `forkserver` (the default) or `exec`; any other
    value is refused."""
    mode = os.environ.get(SPAWN_ENV) or "forkserver"
    if mode not in MODES:
        raise BadInput(f"{SPAWN_ENV}={mode!r}: expected one of {', '.join(MODES)}")
    return mode


def _forkserver():
    global _context
    if _context is None:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        _raise_fd_limit()  # before the fork server starts: it keeps one descriptor per live robot too
        _context = ctx
    return _context


def _raise_fd_limit() -> None:
    """Each forked robot costs the launcher two descriptors (its exit status pipe and a sentinel)."""
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        want = 1 << 16 if hard == resource.RLIM_INFINITY else min(hard, 1 << 16)  # each child closes them all
        if soft != resource.RLIM_INFINITY and soft < want:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
    except (ImportError, OSError, ValueError):
        pass


def prestart() -> None:
    """Start the fork server now (it imports in the background), so the first robot does not wait.

    It starts with SIGINT and SIGTERM blocked (its children unblock them): a signal for the
    launcher's process group must not take it down under the robots; it ends when the launcher
    does (its pipe from the launcher closes), and the robots get SIGTERM then."""
    _forkserver()
    # multiprocessing's resource tracker first, on its own: starting it blocks SIGINT and SIGTERM
    # and then *unblocks* them (SIG_UNBLOCK, not the mask it found), which inside the window below
    # would let a Ctrl-C reach the fork server while it imports (seen: "Fatal Python error:
    # init_import_site ... KeyboardInterrupt" on the launcher's stderr).
    import multiprocessing.resource_tracker

    with deferred_interrupts():  # nor a KeyboardInterrupt in this thread, half-way through either start
        multiprocessing.resource_tracker.ensure_running()
        with starting_child():
            multiprocessing.forkserver.ensure_running()


def robot_args(argv: list[str]) -> list[str] | None:
    """`robot ...` if `argv` is a `python -m zenform robot ...` command line, else None."""
    head = [sys.executable, "-m", "zenform", "robot"]
    return argv[3:] if argv[:4] == head else None


_started: list[ForkedProcess] = []
_pool: concurrent.futures.ThreadPoolExecutor | None = None
# Fork requests in flight at once. On a loaded machine every round trip to the fork server waits for
# the scheduler (with autogroups, the launcher and the fork server share one group's share against
# each robot's own session), so one at a time starts the robots of a large swarm a scheduler turn
# apart. Measured, 200 robots at load 12-17 on 2 cores: all up in 9-13 s with 1, 5-11 s with 4,
# 5.5-8 s with 8, 7 s with 16.
IN_FLIGHT = 8


@atexit.register  # after multiprocessing's own exit hook is registered, so before it runs
def _kill_leftovers() -> None:
    """Nothing forked outlives the launcher. (multiprocessing would SIGTERM and then wait for
    each: a robot still waiting for its router does not hear SIGTERM, and the wait would hang)."""
    live = [proc for proc in _started if proc.poll() is None]
    for proc in live:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    for proc in live:
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            pass


class ForkedProcess:
    """A robot forked by the fork server, with what `Children` uses of a `subprocess.Popen`: pid,
    poll, wait, returncode (negative: killed by that signal).

    The fork request goes out from a small pool of threads, so several are in flight at once;
    until it is answered the robot counts as running (poll is None) and `pid` waits for it. The
    fork server hands back the pid before the child has made its own process group, so the first
    read of `pid` (which every signal sent by pid group does) also waits until it has, or is gone:
    a signal sent to the group can never be lost to either race. A fork request that fails is
    written to the robot's log and reads as exit code 1."""

    stdin = stdout = stderr = None

    def __init__(self, args: list[str], log_path: Path, argv: list[str]) -> None:
        global _pool
        self.args = argv
        self._log_path = log_path
        self._grouped = False
        self._failed = False
        if _pool is None:
            _pool = concurrent.futures.ThreadPoolExecutor(IN_FLIGHT, thread_name_prefix="zenform-fork")
        self._future = _pool.submit(self._launch, args, str(log_path), os.getpid(), argv)
        _started[:] = [p for p in _started if p.poll() is None]  # the dead ones' descriptors may go
        _started.append(self)

    @staticmethod
    def _launch(args: list[str], log_path: str, launcher_pid: int, argv: list[str]):
        process = _forkserver().Process(target=robot_entry.run, args=(args, log_path, launcher_pid),
                                        name=Path(log_path).stem, daemon=True)
        process.start()
        # Out of multiprocessing's own list of children: its process._cleanup() (at every start) and
        # its exit hook would read a child's exit status behind our lock, and wait for robots at exit.
        multiprocessing.process._children.discard(process)  # type: ignore[attr-defined]
        return process

    def _started_process(self, timeout: float | None = None):
        """The multiprocessing Process once forked (None if the request failed); TimeoutError if not yet."""
        try:
            return self._future.result(timeout)
        except concurrent.futures.TimeoutError:
            raise
        except Exception as exc:  # noqa: BLE001 - reported like a robot that failed at start
            if not self._failed:
                self._failed = True
                with open(self._log_path, "a") as log:
                    log.write(f"zenform: error: the fork server did not start this robot: {exc}\n")
            return None

    @property
    def pid(self) -> int:
        """The robot's pid once forked; the first read also waits until the robot leads its own
        process group (ProcessLookupError if the fork failed)."""
        process = self._started_process()
        if process is None:  # what os.killpg says of a process that is gone (callers expect it)
            raise ProcessLookupError(f"{self._log_path.stem}: the fork server did not start it")
        pid: int = process.pid
        if not self._grouped:
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and self.poll() is None:
                try:
                    if os.getpgid(pid) == pid:
                        break
                except ProcessLookupError:
                    break
                time.sleep(0.001)
            self._grouped = True
        return pid

    @property
    def returncode(self) -> int | None:
        """As `Popen.returncode`: the exit code (negative: the killing signal), None while
        running."""
        return self.poll()

    def poll(self) -> int | None:
        """The exit code if the robot has ended, else None; a fork request in flight counts as
        running, a failed one as exit code 1."""
        if not self._future.done():
            return None
        process = self._started_process()
        if process is None:
            return 1
        with deferred_interrupts(), _lock:  # as Child.poll: no Ctrl-C while the lock is held
            return process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        """Wait up to `timeout` s for the robot to end and return its exit code
        (`subprocess.TimeoutExpired` if it has not)."""
        with deferred_interrupts():  # as Child.wait
            return self._wait(timeout)

    def _wait(self, timeout: float | None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        try:
            process = self._started_process(timeout)
        except concurrent.futures.TimeoutError:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0) from None
        if process is not None:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            multiprocessing.connection.wait([process.sentinel], left)
        code = self.poll()
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code


class ForkingChildren(Children):
    """`Children` whose `zenform robot` children come from the fork server (ZENFORM_SPAWN=exec: exec'd)."""

    def __init__(self, logdir: Path) -> None:
        self.fork = spawn_mode() == "forkserver"  # a bad value is refused before any directory is made
        super().__init__(logdir)

    def prestart(self) -> None:
        """Start the fork server now when robots are forked, so it imports while the world
        starts."""
        if self.fork:
            prestart()

    def start(self, name: str, argv: list[str], capture_stdio: bool = False):
        """As `Children.start`, but a `zenform robot` argv is forked from the fork server; anything
        else (or ZENFORM_SPAWN=exec) is exec'd."""
        args = robot_args(argv)
        if not self.fork or capture_stdio or args is None:
            return super().start(name, argv, capture_stdio)
        # As in Children.start: no Ctrl-C between starting a child and knowing about it.
        with starting_child():
            proc = ForkedProcess(args, self.logdir / f"{name}.log", argv)
            self.procs[name] = proc  # type: ignore[assignment]
        return proc
