"""The transport seam: the few bus operations zenform's processes use.

`ZenohBus` is production; `MemoryBus` is an in-process loop for unit tests only
(integration tests always use real Zenoh and real processes). Callbacks receive
`(key, payload_bytes)`; liveliness watchers receive `(key, alive)`.
"""

from __future__ import annotations

import re
import sys
import threading
import time
from collections.abc import Callable
from typing import Protocol

import zenoh

from .errors import ProtocolError
from .keys import Keys
from .messages import Event

Callback = Callable[[str, bytes], None]
BatchCallback = Callable[[list[tuple[str, bytes]]], None]
LivelinessCallback = Callable[[str, bool], None]
# A query handler answers with one payload (on the query's key), with (key, payload) pairs
# (a wildcard query answered for several keys), or None (no answer).
QueryHandler = Callable[[str, str], "bytes | list[tuple[str, bytes]] | None"]  # (key, parameters)


class Publisher(Protocol):
    def put(self, payload: bytes) -> None: ...


class Bus(Protocol):
    def publisher(self, key: str) -> Publisher: ...
    def subscribe(self, key_expr: str, callback: Callback) -> object: ...
    def declare_token(self, key: str) -> object: ...
    def watch_liveliness(self, key_expr: str, callback: LivelinessCallback) -> object: ...
    def serve(self, key_expr: str, handler: QueryHandler) -> object: ...
    def query(self, key: str, timeout_s: float, params: str = "") -> list[tuple[str, bytes]]: ...
    def close(self) -> None: ...


class ZenohBus:
    """A Bus over a zenoh session; publishers are declared and reliable-blocking so nothing is
    dropped between the world, the robots and the recorder."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._keep: list[object] = []
        self._takers: list[tuple[threading.Event, threading.Thread]] = []  # who empties each FIFO

    def publisher(self, key: str) -> Publisher:
        return self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)

    def subscribe(self, key_expr: str, callback: Callback) -> object:
        if "*" in key_expr or "$" in key_expr:
            def on_sample(sample: zenoh.Sample) -> None:
                callback(str(sample.key_expr), sample.payload.to_bytes())
        else:  # one key: no KeyExpr to string per sample (a robot takes hundreds a second)
            def on_sample(sample: zenoh.Sample) -> None:
                callback(key_expr, sample.payload.to_bytes())

        sub = self.session.declare_subscriber(key_expr, on_sample)
        self._keep.append(sub)
        return sub

    def subscribe_latest(self, key_expr: str, callback: Callback, capacity: int) -> object:
        """Like `subscribe`, but samples wait for the callback in a ring of `capacity` inside Zenoh
        (Rust, no GIL), taken by a thread of their own. When they arrive faster than the callback
        takes them (a flood of garbage), the oldest are dropped there, unseen: what the callback
        gets is never more than `capacity` messages old, and the link never backs up into a
        queue of seconds that real messages would wait behind."""
        sub = self.session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(capacity))

        def take() -> None:
            while True:
                try:
                    sample = sub.recv()
                except Exception:  # undeclared: the session is closing
                    return
                try:
                    callback(str(sample.key_expr), sample.payload.to_bytes())
                except Exception as exc:  # as Zenoh does for a callback: report it, keep receiving
                    print(f"zenform: error in the callback of {key_expr}: {type(exc).__name__}: {exc}",
                          file=sys.stderr, flush=True)

        threading.Thread(target=take, name=f"ring {key_expr}", daemon=True).start()
        self._keep.append(sub)
        return sub

    def subscribe_batches(self, key_expr: str, on_batch: BatchCallback, capacity: int = 1 << 16,
                          max_batch: int = 4096, idle_s: float = 0.002) -> object:
        """Like `subscribe`, for a receiver of many messages (the recorder): samples wait in a FIFO
        inside Zenoh (Rust, no GIL) and a thread of its own takes them in bursts, so a burst costs
        one Python wake-up and one callback instead of one each. A full FIFO holds Zenoh's delivery
        back (and with it the publishers, which block): nothing is dropped. The thread looks again
        `idle_s` after finding the FIFO empty; `stop_receiving` lets it empty the FIFO first."""
        sub = self.session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity))
        closing = threading.Event()

        def take() -> None:
            while True:
                batch = []
                try:
                    while len(batch) < max_batch:
                        sample = sub.try_recv()
                        if sample is None:
                            break
                        batch.append((str(sample.key_expr), sample.payload.to_bytes()))
                except Exception:  # undeclared: the session is closing
                    return
                if batch:
                    try:
                        on_batch(batch)
                    except Exception as exc:  # as Zenoh does for a callback: report it, keep receiving
                        print(f"zenform: error in the callback of {key_expr}: {type(exc).__name__}: {exc}",
                              file=sys.stderr, flush=True)
                    if len(batch) == max_batch:
                        continue
                if closing.wait(idle_s):
                    return  # the FIFO was empty after the close began: everything was handed over

        thread = threading.Thread(target=take, name=f"batches {key_expr}", daemon=True)
        thread.start()
        self._takers.append((closing, thread))
        self._keep.append(sub)
        return sub

    def declare_token(self, key: str) -> object:
        token = self.session.liveliness().declare_token(key)
        self._keep.append(token)
        return token

    def watch_liveliness(self, key_expr: str, callback: LivelinessCallback) -> object:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        self._keep.append(sub)
        return sub

    def serve(self, key_expr: str, handler: QueryHandler) -> object:
        def on_query(query: zenoh.Query) -> None:
            key = str(query.key_expr)
            answer = handler(key, str(query.parameters))
            if isinstance(answer, list):
                for reply_key, payload in answer:
                    query.reply(reply_key, payload)
            elif answer is not None:
                query.reply(key, answer)

        q = self.session.declare_queryable(key_expr, on_query)
        self._keep.append(q)
        return q

    def query(self, key: str, timeout_s: float, params: str = "") -> list[tuple[str, bytes]]:
        out = []
        selector = zenoh.Selector(key, params) if params else key
        for reply in self.session.get(selector, timeout=timeout_s):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    def stop_receiving(self) -> None:
        """Undeclare every subscriber, queryable and token: no callback runs after this (what
        waited in a `subscribe_batches` FIFO has been handed to its callback when this returns)."""
        # What waits in a FIFO is handed over first: its thread ends once it finds the FIFO empty.
        for closing, _ in self._takers:
            closing.set()
        for _, thread in self._takers:
            thread.join(10.0)
        self._takers.clear()
        for entity in reversed(self._keep):
            try:
                entity.undeclare()  # type: ignore[attr-defined]
            except Exception:
                pass
        self._keep.clear()

    def close(self, timeout_s: float = 5.0) -> bool:
        """Close the session; False if Zenoh did not finish within `timeout_s` (the caller may
        then exit hard rather than hang at interpreter shutdown)."""
        self.stop_receiving()
        time.sleep(0.2)  # Zenoh drops what is still queued at close: let the last puts leave first
        done = threading.Event()

        def close_session() -> None:
            try:
                self.session.close()
            except Exception:
                pass
            done.set()

        threading.Thread(target=close_session, name="zenoh-close", daemon=True).start()
        return done.wait(timeout_s)


def key_matches(key_expr: str, key: str) -> bool:
    """Zenoh key-expression matching for `*` (one chunk) and `**` (any chunks)."""
    pattern = "/".join(
        "(?:[^/]+(?:/[^/]+)*)?" if chunk == "**" else "[^/]+" if chunk == "*" else re.escape(chunk)
        for chunk in key_expr.split("/")
    )
    pattern = pattern.replace("/(?:[^/]+(?:/[^/]+)*)?", "(?:/[^/]+)*")
    return re.fullmatch(pattern, key) is not None


class _MemPublisher:
    def __init__(self, bus: MemoryBus, key: str) -> None:
        self.bus, self.key = bus, key

    def put(self, payload: bytes) -> None:
        self.bus.put(self.key, payload)


class MemoryBus:
    """Synchronous in-memory bus for unit tests: a put runs matching callbacks inline."""

    def __init__(self) -> None:
        self.subs: list[tuple[str, Callback]] = []
        self.tokens: set[str] = set()
        self.watchers: list[tuple[str, LivelinessCallback]] = []
        self.queryables: list[tuple[str, QueryHandler]] = []
        self.log: list[tuple[str, bytes]] = []

    def publisher(self, key: str) -> Publisher:
        return _MemPublisher(self, key)

    def put(self, key: str, payload: bytes) -> None:
        self.log.append((key, payload))
        for expr, cb in list(self.subs):
            if key_matches(expr, key):
                cb(key, payload)

    def subscribe(self, key_expr: str, callback: Callback) -> object:
        self.subs.append((key_expr, callback))
        return callback

    def subscribe_latest(self, key_expr: str, callback: Callback, capacity: int) -> object:
        return self.subscribe(key_expr, callback)  # synchronous: nothing ever waits

    def subscribe_batches(self, key_expr: str, on_batch: BatchCallback, capacity: int = 1 << 16,
                          max_batch: int = 4096) -> object:
        return self.subscribe(key_expr, lambda key, payload: on_batch([(key, payload)]))

    def declare_token(self, key: str) -> object:
        self.tokens.add(key)
        for expr, cb in list(self.watchers):
            if key_matches(expr, key):
                cb(key, True)
        return key

    def drop_token(self, key: str) -> None:
        self.tokens.discard(key)
        for expr, cb in list(self.watchers):
            if key_matches(expr, key):
                cb(key, False)

    def watch_liveliness(self, key_expr: str, callback: LivelinessCallback) -> object:
        self.watchers.append((key_expr, callback))
        for key in sorted(self.tokens):
            if key_matches(key_expr, key):
                callback(key, True)
        return callback

    def serve(self, key_expr: str, handler: QueryHandler) -> object:
        self.queryables.append((key_expr, handler))
        return handler

    def query(self, key: str, timeout_s: float, params: str = "") -> list[tuple[str, bytes]]:
        out = []
        for expr, handler in list(self.queryables):
            if key_matches(expr, key) or key_matches(key, expr):
                answer = handler(key, params)
                if isinstance(answer, list):
                    out.extend(answer)
                elif answer is not None:
                    out.append((key, answer))
        return out

    def close(self) -> None:
        pass


class EventLog:
    """Publishes events on `<ns>/events`; rejections are counted exactly but announced at most
    `max_per_s` times a second, so a flood of garbage cannot fill the disk."""

    def __init__(self, bus: Bus, keys: Keys, source: str, max_per_s: float = 20.0) -> None:
        self._pub = bus.publisher(keys.events)
        self.source = source
        self.rejected = 0
        self.published = 0
        self._unannounced = 0
        self._max_per_s = max_per_s
        self._window_start = 0.0
        self._in_window = 0
        self._lock = threading.Lock()
        self.sim_time_ns = 0  # the owner keeps this current so events carry sim time

    def emit(self, kind: str, robot: int | None = None, detail: str = "", **data: object) -> None:
        try:
            self._pub.put(Event(self.sim_time_ns, kind, self.source, robot, detail[:4096], dict(data)).encode())
            self.published += 1
        except Exception:
            pass  # an event must never take its publisher down

    def reject(self, key: str, error: ProtocolError | str, robot: int | None = None) -> None:
        """Count one rejected message; announce it unless the announcement budget is spent."""
        with self._lock:
            self.rejected += 1
            self._unannounced += 1
            now = time.monotonic()
            if now - self._window_start >= 1.0:
                self._window_start, self._in_window = now, 0
            if self._in_window >= self._max_per_s:
                return
            self._in_window += 1
            count, self._unannounced = self._unannounced, 0
        self.emit("rejected_message", robot, f"{key}: {error}", key=key, count=count)

    def flush_rejections(self) -> None:
        """Announce rejections still unannounced (called before a process stops)."""
        with self._lock:
            count, self._unannounced = self._unannounced, 0
        if count:
            self.emit("rejected_message", None, f"{count} more rejected messages", count=count)
