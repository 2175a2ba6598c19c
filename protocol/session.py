"""Zenoh session configuration, built in one place for every zenform process.

Defaults follow what works across hosts, containers and CI: explicit endpoints,
multicast scouting off, clients that wait (and keep retrying) for their router.
"""

from __future__ import annotations

import json
import re
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import zenoh

from .errors import BadInput, ZenformError

if TYPE_CHECKING:
    from .secure import SecureProfile

MODES = ("client", "peer", "router")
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
    if mode == "client" or connect:
        put("connect/timeout_ms", connect_timeout_ms)
        put("connect/retry", {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2})
    if lease_ms is not None:
        put("transport/link/tx/lease", int(lease_ms))
    if secure is not None:
        secure.apply(put, mode)
    return cfg


class Stopped(ZenformError):
    """A stop signal came while the session was still waiting for its router: exit 128 + signal."""

    def __init__(self, signum: int) -> None:
        self.exit_code = 128 + signum
        super().__init__(f"stopped by {signal.Signals(signum).name} before a router answered")


def open_session(cfg: zenoh.Config, *, secure: bool = False) -> zenoh.Session:
    """`zenoh.open`, with its failures turned into one readable line.

    A client waits for its router inside `zenoh.open`, where no Python signal handler runs:
    the open runs in a thread, and a SIGINT or SIGTERM that sets the process's stop flag
    (`protocol.process.stop_on_signals`) meanwhile raises `Stopped` instead of going unheard
    until a router appears (`docker stop` waited out its grace period, then killed).
    """
    from .process import stop_signal

    box: dict[str, object] = {}

    def target() -> None:
        try:
            box["session"] = zenoh.open(cfg)
        except Exception as exc:
            box["error"] = exc

    opener = threading.Thread(target=target, name="zenoh-open", daemon=True)
    opener.start()
    while opener.is_alive():
        opener.join(0.1)
        if opener.is_alive() and (signum := stop_signal()) is not None:
            raise Stopped(signum)
    if "session" in box:
        return box["session"]  # type: ignore[return-value]
    exc = box.get("error")
    if isinstance(exc, BaseException):
        # A router that refuses a certificate or a password just closes the link: to the client
        # it looks exactly like a router that is not there.
        hint = " (secure mode: the router may have refused this certificate or password)" if secure else ""
        reason = re.sub(r" at /\S+", "", _first_line(exc))  # the Rust source location helps no user
        raise ZenformError(f"cannot open zenoh session: {reason}{hint}") from None
    raise ZenformError("cannot open zenoh session: zenoh.open returned nothing")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0][:300]
