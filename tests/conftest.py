"""Shared fixtures: free loopback ports, and zenform subprocesses that can never outlive a test."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# Property tests assert behaviour, never speed: on a shared, loaded machine one example can take
# seconds to generate or to run, and neither is a failure (a make test once failed on
# HealthCheck.too_slow, "1 valid input after 2.05 seconds", at a load of 15). A test's own
# @settings still sets its examples; these two it inherits.
settings.register_profile("zenform", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("zenform")

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenform(*args: str) -> list[str]:
    return [sys.executable, "-m", "zenform", *args]


class Procs:
    """Subprocesses in their own process groups, killed by pid at teardown, pass or fail."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []

    def start(self, *args: str, name: str = "proc", stdout=None, netns: str | None = None,
              env: dict[str, str] | None = None) -> subprocess.Popen:
        """A zenform process; with `netns`, inside that network namespace (`ip netns exec` execs,
        so the pid and the process group are the zenform process's own); in `env` (the whole
        environment; None: this one's)."""
        log = open(self.tmp / f"{name}-{len(self.procs)}.log", "wb")  # noqa: SIM115
        argv = (["ip", "netns", "exec", netns] if netns else []) + zenform(*args)
        p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=stdout or log, stderr=log,
                             start_new_session=True, cwd=ROOT, env={**(os.environ if env is None else env), "PYTHONUNBUFFERED": "1"},
                             preexec_fn=_as_from_a_terminal)
        p.log_file = log  # type: ignore[attr-defined]
        self.procs.append(p)
        return p

    def run(self, *args: str, timeout: float = 240, env: dict[str, str] | None = None,
            argv: list[str] | None = None) -> subprocess.CompletedProcess:
        """Run a zenform command (or `argv`) to completion in its own group, in `env` (the whole
        environment; None: this one's); kill the group on timeout."""
        p = subprocess.Popen(argv or zenform(*args), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, start_new_session=True, cwd=ROOT, env=env)
        self.procs.append(p)
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            _kill_group(p)
            out, err = p.communicate()
            pytest.fail(f"{' '.join(argv or zenform(*args))} timed out; stderr: {err.decode(errors='replace')[-2000:]}")
        return subprocess.CompletedProcess(p.args, p.returncode, out.decode(), err.decode())

    def stop(self, p: subprocess.Popen, timeout: float = 10) -> int:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                _kill_group(p)
        return p.wait()

    def cleanup(self) -> None:
        # SIGTERM first: a launcher (`zenform run`) stops its own children, which live in
        # process groups of their own; SIGKILL what is still there after that.
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except (ProcessLookupError, PermissionError):
                    pass
        deadline = time.monotonic() + 15
        for p in self.procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in self.procs:
            _kill_group(p)
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                pass
            log = getattr(p, "log_file", None)
            if log:
                log.close()


def _as_from_a_terminal() -> None:
    """In the child, before exec: SIGINT as a shell at a terminal leaves it (default). A suite run in
    the background of a non-interactive shell inherits SIGINT ignored, and Python then installs no
    KeyboardInterrupt for it: a test's Ctrl-C would reach no verb that relies on Python's own."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _kill_group(p: subprocess.Popen) -> None:
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


@pytest.fixture(autouse=True)
def _signal_handlers_restored():
    """Every test leaves SIGINT and SIGTERM as it found them: verbs run in-process install their own,
    and a handler left behind is inherited by whatever a later test forks (a sweep's pool worker
    that survived `terminate()` hung `make check`)."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        if signal.getsignal(sig) is not handler and handler is not None:
            signal.signal(sig, handler)


@pytest.fixture(autouse=True)
def _mcap_files_meet_the_spec(request):
    """Every complete MCAP file a test leaves under its tmp_path meets the MCAP spec's rules
    (tests/mcap_check.py), checked at teardown; files without a footer magic (a killed
    recorder's, a deliberately torn one) are left to the tests that make them. A test that
    makes a broken file with both magics on purpose says so: `@pytest.mark.broken_mcap`."""
    yield
    tmp = request.node.funcargs.get("tmp_path")
    if tmp is None:
        return
    from tests.mcap_check import check_files_under, exempt

    if request.node.get_closest_marker("broken_mcap") is not None:
        exempt(Path(tmp))  # nor at the module's end
        return
    problems = check_files_under(Path(tmp))
    if problems:
        pytest.fail("MCAP files that break the spec:\n" + "\n".join(problems[:20]), pytrace=False)


@pytest.fixture(scope="module", autouse=True)
def _module_mcap_files_meet_the_spec(request, tmp_path_factory):
    """The same for the files of module-scoped fixtures (tmp_path_factory): at the module's end,
    every complete MCAP file of this session not checked yet."""
    yield
    from tests.mcap_check import check_files_under

    problems = check_files_under(tmp_path_factory.getbasetemp())
    if problems:
        pytest.fail("MCAP files that break the spec:\n" + "\n".join(problems[:20]), pytrace=False)


@pytest.fixture
def procs(tmp_path: Path):
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.cleanup()


@pytest.fixture
def swarm() -> str:
    """A swarm name no other test uses, so leftovers are findable and traffic never mixes."""
    return "t" + uuid.uuid4().hex[:10]


def processes_matching(text: str) -> list[str]:
    out = subprocess.run(["pgrep", "-af", text], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if "pgrep" not in line]


def _children_of(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(entry.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def zenform_children(pid: int) -> dict[str, int]:
    """The zenform processes `pid` started (`python -m zenform VERB ...`, a launcher's world and
    recorder): VERB -> its pid."""
    out = {}
    for child in _children_of(pid):
        try:
            argv = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if argv[1:3] == [b"-m", b"zenform"] and len(argv) > 3:
            out[argv[3].decode()] = child
    return out


def forked_robots(launcher_pid: int) -> dict[str, int]:
    """A launcher's forked robots, live: the name of each one's log (robot-3, joiner-0) -> its pid. A
    forked robot keeps the fork server's command line (nothing rewrites it), so a test finds it as a
    child of the launcher's fork server, by the log file its stdout is."""
    out = {}
    for server in _children_of(launcher_pid):
        for pid in _children_of(server):
            try:
                name = Path(os.readlink(f"/proc/{pid}/fd/1")).stem
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if name.startswith(("robot-", "joiner-")) and state not in ("Z", "X"):
                out[name] = pid
    return out


def wait_until(predicate, timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def on_a_terminal(procs: Procs, args: list[str], *, cols: int, rows: int, timeout: float, stdout_too: bool = False,
                  on_frame=None, cwd: Path | None = None) -> tuple[subprocess.Popen, bytes, list[str]]:
    """`zenform ARGS` with stderr (and stdout, with `stdout_too`) on a pseudo-terminal of cols × rows, as
    a user's terminal shows it: pyte plays the terminal (cursor moves, the alternate screen, clears).
    Reads until the process closes the terminal or `timeout` s; `on_frame(display)` sees the screen
    after each read. Returns the process (stdout on a pipe unless `stdout_too`), every byte the
    terminal got and the screen's last frame."""
    import fcntl
    import struct
    import termios

    import pyte

    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
    p = subprocess.Popen([sys.executable, "-m", "zenform", *args], stdin=slave if stdout_too else subprocess.DEVNULL,
                         stdout=slave if stdout_too else subprocess.PIPE,
                         stderr=subprocess.PIPE if stdout_too else slave, start_new_session=True, cwd=cwd,
                         env={**os.environ, "TERM": "xterm-256color", "COLUMNS": str(cols)})
    procs.procs.append(p)
    os.close(slave)
    screen = pyte.Screen(cols, rows)
    stream = pyte.ByteStream(screen)
    raw = b""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            data = os.read(master, 65536)
        except OSError:  # the process exited: the pty is closed
            break
        if not data:
            break
        raw += data
        stream.feed(data)
        if on_frame is not None:
            on_frame(screen.display)
    os.close(master)
    return p, raw, list(screen.display)


def key_counter(endpoint: str, swarm: str):
    """A Zenoh session on `endpoint` counting the samples on each key of the swarm: (session,
    subscriber, counts); keep the subscriber referenced while counting."""
    import threading
    from collections import Counter

    from protocol.session import open_session, zenoh_config

    counts: Counter = Counter()
    lock = threading.Lock()
    session = open_session(zenoh_config(connect=[endpoint]))

    def on_sample(sample) -> None:
        with lock:
            counts[str(sample.key_expr)] += 1

    sub = session.declare_subscriber(f"zenform/{swarm}/**", on_sample)
    return session, sub, counts


# How many cases each fuzzed receiver was given (tests/fuzz), summed over pytest-xdist's workers.
@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:
    from tests.fuzz import CASES

    CASES.update(getattr(node, "workeroutput", {}).get("fuzz_cases", {}))


def pytest_terminal_summary(terminalreporter) -> None:
    from tests.fuzz import CASES

    if not CASES:
        return
    terminalreporter.section("fuzz: generated cases per receiver")
    for name, count in sorted(CASES.items()):
        terminalreporter.write_line(f"{count:8d}  {name}")
