"""Zenoh session configuration, built in one place for every zenform process.

Defaults follow what works across hosts, containers and CI: explicit endpoints,
multicast scouting off, clients that wait (and keep retrying) for their router.

Zenoh's own logs go to stderr as `RUST_LOG` says (e.g. `RUST_LOG=debug`,
`RUST_LOG=zenoh::net=trace`); without it, only its errors: `init_zenoh_logs` runs once a
process, before its config is built (`zenoh_config`) and its session opened, and keeps
Zenoh's lines off the process's stdout.

Zenoh's runtime: Zenoh's default (five runtimes a process). `ZENOH_RUNTIME_DEFAULT`, rx, acc
and net on app's one worker, was faster on 2 cores but is opt-in (`ZENOH_RUNTIME=...`): with it a
network partition of one host once made the world lose the robots of the others (docs/scaling.md).
"""

from __future__ import annotations

import json
import re
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from .errors import BadInput, ZenformError
from .process import WAITING, Stopped, catch_stop_signals

if TYPE_CHECKING:
    from .secure import SecureProfile

MODES = ("client", "peer", "router")
# Zenoh's runtime parameters to set by hand (RON, env var ZENOH_RUNTIME; read once, when the
# process's first Zenoh runtime starts): rx, acc and net handed over to app, one worker. Measured
# in `zenform bench` side by side (docs/scaling.md): lockstep rounds/s up by about a quarter at N = 50
# and 100, the same at N = 9.
ZENOH_RUNTIME_ENV = "ZENOH_RUNTIME"
ZENOH_RUNTIME_DEFAULT = "(rx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))"
_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/(.+)$")
_HOSTPORT_RE = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})(#.*)?$")


def check_endpoint(endpoint: str) -> str:
    """Refuse an endpoint that does not parse, with a line that says what was expected."""
    m = _ENDPOINT_RE.match(endpoint)
    if not m:
        raise BadInput(f"endpoint {endpoint!r}: expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447")
    proto, rest = m.groups()
    if proto != "unixsock-stream":
        hp = _HOSTPORT_RE.match(rest)
        if not hp or not 0 <= int(hp.group(2)) <= 65535:
            raise BadInput(f"endpoint {endpoint!r}: expected {proto}/HOST:PORT with a port 0-65535")
    return endpoint


ACCEPT_PENDING = 10_000  # links a listening session takes in their handshake at once (Zenoh's default: 100)
MAX_SESSIONS = 10_000  # sessions a listening session holds (Zenoh's default: 1,000)


def zenoh_config(
    *,
    mode: str = "client",
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    multicast: bool = False,
    connect_timeout_ms: int = -1,
    lease_ms: int | None = None,
    config_file: str | Path | None = None,
    secure: SecureProfile | None = None,
) -> zenoh.Config:
    """A Zenoh config for one zenform process.

    `connect_timeout_ms = -1` makes a client wait for its router instead of failing
    at open; `lease_ms` shortens loss detection (liveliness) for frozen processes.
    A `config_file` (JSON5, Zenoh's own format) is loaded first; the explicit
    arguments are applied on top of it. With `secure` (secure mode), every link is mutual
    TLS with that identity's certificate and password, and a router enforces the DIR's
    access control; only `tls/` endpoints are accepted.
    """
    init_zenoh_logs()
    if mode not in MODES:
        raise BadInput(f"mode {mode!r}: expected one of {', '.join(MODES)}")
    for ep in (*connect, *listen):
        check_endpoint(ep)
        if secure is not None and not ep.startswith("tls/"):
            raise BadInput(f"endpoint {ep!r}: secure mode links are TLS only; use tls/{ep.partition('/')[2]}")
    try:
        cfg = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    except Exception as exc:  # missing, unreadable or not JSON5: a bad argument (exit code 2)
        raise BadInput(f"zenoh config {config_file}: {_first_line(exc)}") from None

    def put(key: str, value: object) -> None:
        try:
            cfg.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise ZenformError(f"zenoh config {key}: {_first_line(exc)}") from None

    put("mode", mode)
    if connect:
        put("connect/endpoints", list(connect))
    if listen:
        put("listen/endpoints", list(listen))
    elif mode != "client" and not config_file:
        # Never listen on Zenoh's default 0.0.0.0:7447 by accident: the caller says where.
        put("listen/endpoints", [])
    put("scouting/multicast/enabled", bool(multicast))
    if not multicast and not config_file:
        # A router or peer's open waits `scouting/delay` (500 ms by default) for scouted peers to
        # connect first; with multicast off none can be scouted, and its own connects go on after
        # the open anyway: the world's session (its run's router) listens 0.5 s sooner.
        put("scouting/delay", 0)
    if not config_file:
        # zenform sends no shared-memory buffers, but Zenoh negotiates shared memory with every
        # session it opens: a segment in /dev/shm a session (killed processes leave theirs),
        # and here a router refused every session after its 351st (tests/integration/test_sessions.py).
        put("transport/shared_memory/enabled", False)
    if listen and not config_file:
        # Zenoh accepts 100 links in their handshake at a time and 1,000 sessions in all by
        # default: 500 robots started at once were refused over and over, each retrying, and
        # some never got in within the world's minute. ROS 2's rmw_zenoh router config raises
        # both for the same reason (nodes that all start together).
        put("transport/unicast/accept_pending", ACCEPT_PENDING)
        put("transport/unicast/max_sessions", MAX_SESSIONS)
    if mode == "client" or connect:
        put("connect/timeout_ms", connect_timeout_ms)
        put("connect/retry", {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2})
    if lease_ms is not None:
        put("transport/link/tx/lease", int(lease_ms))
    if secure is not None:
        secure.apply(put, mode)
    return cfg


_LOGS_READY = False
_OLD_STDOUT: list[object] = []  # the stream sys.stdout was before `_zenoh_stdout_to_stderr` (kept open)


def init_zenoh_logs() -> None:
    """`zenoh.init_log_from_env_or("error")`, once a process: Zenoh logs at the level `RUST_LOG`
    names, errors only without it. Every zenform process builds its Zenoh config through
    `zenoh_config`, which calls this first.

    Zenoh writes its logs to file descriptor 1 (Rust's stdout), where a zenform process keeps
    its own output (a summary, `--json`, the world's progress lines to `zenform run`). So in a
    process whose stdout and stderr differ, descriptor 1 is pointed at stderr first and Python's
    `sys.stdout` moved to a copy of the real stdout: Zenoh's lines go to stderr, the process's
    own output where it always went."""
    global _LOGS_READY
    if _LOGS_READY:
        return
    _LOGS_READY = True
    _zenoh_stdout_to_stderr()
    try:
        zenoh.init_log_from_env_or("error")
    except Exception as exc:  # noqa: BLE001 - a RUST_LOG that does not parse: say so, run on without logs
        _say(f"zenform: warning: RUST_LOG {_first_line(exc)}")


def _zenoh_stdout_to_stderr() -> None:
    """Descriptor 1 to stderr, `sys.stdout` to a duplicate of the old descriptor 1 (see above);
    nothing when stdout is not this process's own (a test's capture) or already is stderr."""
    import io
    import os

    out: Any = sys.stdout
    if out is None or id(out) != id(sys.__stdout__):  # (id: no narrowing to the Optional type)
        return
    try:
        if out.fileno() != 1:
            return
        a, b = os.fstat(1), os.fstat(2)
        if (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino):
            return  # one file, one terminal: nothing to keep apart
        out.flush()
        saved = os.dup(1)
        os.dup2(2, 1)
    except (OSError, ValueError, io.UnsupportedOperation):
        return
    _OLD_STDOUT.append(out)
    new = io.TextIOWrapper(io.FileIO(saved, "w", closefd=True), encoding=out.encoding, errors=out.errors,
                           line_buffering=out.line_buffering, write_through=getattr(out, "write_through", False))
    sys.stdout = new


NOTICE_AFTER_S = 1.0  # a router that has not answered by then is one the user should hear about


def open_session(cfg: zenoh.Config, *, secure: bool = False, who: str = "zenform",
                 notice_after_s: float = NOTICE_AFTER_S) -> zenoh.Session:
    """`zenoh.open`, with its failures turned into one readable line, and a wait for the router
    that a user can see and stop.

    A client waits for its router (forever, unless `connect/timeout_ms` says otherwise) inside
    `zenoh.open`, in Rust, where Python sees no signal. So the open runs on a thread of its own
    while the calling thread watches. If no router has answered after `notice_after_s`, it says
    once on stderr `<who>: waiting for a router at <endpoints> …`, and when one answers later
    (not with a connect timeout: its end has a line of its own). SIGINT or SIGTERM meanwhile
    raises `Stopped` (exit code 130 or 143) at once; a signal that comes as the session opens
    goes on to the handler the caller had. Every zenform process opens its session here, so
    every role behaves the same.
    """
    init_zenoh_logs()
    listed = _config_value(cfg, "connect/endpoints")
    endpoints = [str(ep) for ep in listed] if isinstance(listed, list) else []
    timeout_ms = _config_value(cfg, "connect/timeout_ms")
    # With a connect timeout the wait is bounded, and its end is a line of its own: nothing to add.
    quiet = isinstance(timeout_ms, int | float) and timeout_ms >= 0
    result: dict[str, object] = {}
    done = threading.Event()

    def run_open() -> None:
        try:
            result["session"] = zenoh.open(cfg)
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread, which raises it
            result["error"] = exc
        finally:
            done.set()

    where = ", ".join(endpoints)
    with catch_stop_signals() as caught:
        t0 = time.monotonic()
        threading.Thread(target=run_open, name="zenoh-open", daemon=True).start()
        told = False
        while not done.wait(0.05):
            if caught is not None and caught.first is not None:
                raise Stopped(caught.first, f"waiting for a router at {where}" if endpoints
                              else "opening its zenoh session")
            if not told and not quiet and endpoints and time.monotonic() - t0 >= notice_after_s:
                told = True
                hint = " (secure mode: it may also be refusing this certificate or password)" if secure else ""
                _say(f"{who}: {WAITING} {where} …{hint}")
        if told and "session" in result:
            _say(f"{who}: a router answered after {time.monotonic() - t0:.1f} s")
    if "error" in result:
        exc = result["error"]
        assert isinstance(exc, BaseException)
        # A router that refuses a certificate or a password just closes the link: to the client
        # it looks exactly like a router that is not there.
        hint = " (secure mode: the router may have refused this certificate or password)" if secure else ""
        reason = re.sub(r" at /\S+", "", _first_line(exc))  # the Rust source location helps no user
        raise ZenformError(f"cannot open zenoh session: {reason}{hint}") from None
    session = result["session"]
    assert isinstance(session, zenoh.Session)
    return session


def _config_value(cfg: zenoh.Config, key: str) -> object:
    try:
        return json.loads(cfg.get_json(key))
    except Exception:  # a key this Zenoh does not know: nothing to say about it
        return None


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0][:300]
