"""The transport seam: the few bus operations zenform's processes use.

`ZenohBus` is production; `MemoryBus` is an in-process loop for unit tests only
(integration tests always use real Zenoh and real processes). Both implement all of
`Bus` and are context managers (`with ZenohBus(session) as bus:` closes it).
Callbacks receive `(key, payload_bytes)`; liveliness watchers receive `(key, alive)`.
A queryable's handler answers with bytes (an ok reply) or an `ErrorReply` (a Zenoh reply
error); `query` gives the ok replies, `replies` every reply with `Reply.ok` saying which it is,
and `ask` decodes each by what it is (protocol.control's typed refusals ride on reply errors).
`subscribe_typed` decodes at the wire: its `on_message` gets the decoded message and
its `on_reject` the `ProtocolError` of bytes that are not one, and no exception ever
leaves it (one is reported on stderr, and the subscription keeps receiving).
"""

from __future__ import annotations

import functools
import re
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

import zenoh

from .errors import ProtocolError
from .events import EventKind
from .keys import Keys
from .messages import Event

T = TypeVar("T")

# What a closing session waits for its last puts to leave: Zenoh drops what is still queued at
# close, and offers no flush (1.x). A process whose last put is older than this closes at once.
# Where barriers are on (below) the session waits for its router's answer to one instead.
LINGER_S = 0.2
# A barrier is a query on a key nobody serves. The router answers it at once, with no reply,
# after everything the session sent before it on the link (in order, one priority) and ahead of
# nothing it had already queued for the session: once answered, the router holds what this
# process put, and this process holds what the router had for it. It waits this long at most.
BARRIER_KEY = "zenform/_barrier"
BARRIER_S = 2.0


def barriers_allowed(secure: object | None, config_file: object | None) -> bool:
    """Barriers stay off where the router's access rules may deny their query: in secure mode,
    and with a user's Zenoh config file."""
    return secure is None and not config_file


def linger_after(last_put_s: float | None, window_s: float = LINGER_S) -> float:
    """How long a session closing now must still wait for a put made at `last_put_s`
    (time.monotonic; None: none made) to leave."""
    return 0.0 if last_put_s is None else max(0.0, window_s - (time.monotonic() - last_put_s))
Callback = Callable[[str, bytes], None]
BatchCallback = Callable[[list[tuple[str, bytes]]], None]
LivelinessCallback = Callable[[str, bool], None]
Decoder = Callable[[bytes], T]
MessageCallback = Callable[[str, T], None]
RejectCallback = Callable[[str, ProtocolError], None]  # EventLog.reject is one


@dataclass(frozen=True, slots=True)
class ErrorReply:
    """What a query handler returns to answer with a Zenoh reply error carrying `payload` (a
    typed refusal, protocol.control), instead of an ok reply."""

    payload: bytes


@dataclass(frozen=True, slots=True)
class Reply:
    """One reply to a query: `ok` (a sample on `key`) or not (a reply error, which has no key of
    its own: `key` is then the key asked)."""

    key: str
    payload: bytes
    ok: bool = True


# A query handler answers with one payload (on the query's key), with (key, payload) pairs
# (a wildcard query answered for several keys), with an ErrorReply, or None (no answer).
Answer = bytes | list[tuple[str, bytes]] | ErrorReply | None
QueryHandler = Callable[[str, str], Answer]  # (key, parameters)
PayloadQueryHandler = Callable[[str, str, bytes | None], Answer]  # (key, parameters, the query's payload)


class Publisher(Protocol):
    """Puts on one key."""

    def put(self, payload: bytes) -> None:
        """Send one payload on this publisher's key."""

    @property
    def matching(self) -> bool:
        """Whether a subscriber for this key is known (a declared Zenoh publisher drops at the
        source what nobody subscribes to)."""
        ...


class Bus(Protocol):
    """Everything zenform's processes do on the bus."""

    def publisher(self, key: str) -> Publisher:
        """A publisher for `key`, declared once and reused for every put."""

    def subscribe(self, key_expr: str, callback: Callback, *, inline: bool = False) -> object:
        """Call `callback(key, payload)` for every sample on `key_expr`; `inline`: in the order the
        link delivered them across every inline subscription (see ZenohBus.subscribe)."""

    def subscribe_latest(self, key_expr: str, callback: Callback, capacity: int) -> object:
        """As `subscribe`, keeping at most `capacity` samples waiting (the oldest are dropped)."""

    def subscribe_batches(self, key_expr: str, on_batch: BatchCallback, capacity: int = ...,
                          max_batch: int = ...) -> object:
        """As `subscribe`, the samples handed over in lists of up to `max_batch`, none dropped."""

    def subscribe_typed(self, key_expr: str, decode: Decoder[T], on_message: MessageCallback[T],
                        on_reject: RejectCallback, *, capacity: int | None = None, inline: bool = False) -> object:
        """Decoded messages to `on_message`, bytes that are not one to `on_reject`; nothing raises."""

    def declare_token(self, key: str) -> object:
        """Hold a liveliness token on `key` while this process lives (or until `stop_receiving`)."""

    def watch_liveliness(self, key_expr: str, callback: LivelinessCallback) -> object:
        """Call `callback(key, alive)` for every token on `key_expr`, those already there included."""

    def serve(self, key_expr: str, handler: QueryHandler | PayloadQueryHandler, *,
              with_payload: bool = False) -> object:
        """Answer queries on `key_expr` with what `handler` returns (see `ZenohBus.serve`)."""

    def query(self, key: str, timeout_s: float, params: str = "",
              payload: bytes | None = None, *, every_reply: bool = False) -> list[tuple[str, bytes]]:
        """The (key, payload) ok replies to a query on `key`, gathered for up to `timeout_s`; with
        `every_reply`, several replies on one key are all kept (not only the latest)."""

    def replies(self, key: str, timeout_s: float, params: str = "",
                payload: bytes | None = None, *, every_reply: bool = False) -> list[Reply]:
        """Every reply to a query on `key`, ok and error alike, gathered for up to `timeout_s`."""

    def stop_receiving(self) -> None:
        """Undeclare everything declared on this bus: no callback runs once it returns."""

    def barrier(self, timeout_s: float = BARRIER_S) -> bool:
        """Wait until the router holds everything put here before, and everything it had for
        this process has arrived (`BARRIER_KEY`); False if barriers are off or it did not answer."""

    def close(self, *, linger_s: float = LINGER_S) -> bool:
        """Stop receiving and release the transport, `linger_s` after the last put (see
        `LINGER_S`); False if it did not close in time."""

    def __enter__(self) -> Bus: ...
    def __exit__(self, *exc: object) -> None: ...


def report_callback_error(key_expr: str, exc: BaseException) -> None:
    """What the buses do with an exception from a callback: one line on stderr (as Zenoh does)."""
    print(f"zenform: error in the callback of {key_expr}: {type(exc).__name__}: {exc}",
          file=sys.stderr, flush=True)


def typed_delivery(key_expr: str, decode: Decoder[T], on_message: MessageCallback[T],
                   on_reject: RejectCallback,
                   report: Callable[[str, BaseException], None] = report_callback_error) -> Callback:
    """The `(key, bytes)` callback behind `subscribe_typed`: decode once, then the message or the
    rejection; nothing raises out of it (an exception goes to `report`)."""
    def deliver(key: str, payload: bytes) -> None:
        try:
            try:
                message = decode(payload)
            except ProtocolError as err:
                on_reject(key, err)
                return
            on_message(key, message)
        except Exception as exc:
            report(key_expr, exc)

    return deliver


def query_typed(bus: Bus, key: str, timeout_s: float, decode: Decoder[T], params: str = "",
                on_reject: RejectCallback | None = None, payload: bytes | None = None) -> list[tuple[str, T]]:
    """`bus.query`, each ok reply decoded: the (key, message) pairs of the good ones; a bad one's
    ProtocolError goes to `on_reject` (or nowhere). Reply errors are left out (see `ask`)."""
    out = []
    for reply_key, reply in bus.query(key, timeout_s, params, payload):
        try:
            out.append((reply_key, decode(reply)))
        except ProtocolError as err:
            if on_reject is not None:
                on_reject(reply_key, err)
    return out


E = TypeVar("E")


@dataclass(frozen=True, slots=True)
class Answered:
    """One decoded reply of `ask`: `ok` (the ok reply's message) or `err` (the reply error's)."""

    key: str
    ok: Any = None
    err: Any = None


def ask(bus: Bus, key: str, timeout_s: float, decode_ok: Decoder[T], decode_err: Decoder[E], params: str = "",
        payload: bytes | None = None, on_reject: RejectCallback | None = None) -> list[Answered]:
    """`bus.replies`, each decoded by what it is: an ok reply by `decode_ok`, a reply error by
    `decode_err` (never told apart by their bytes). A reply that does not decode is left out, its
    ProtocolError to `on_reject` (or nowhere)."""
    out = []
    for reply in bus.replies(key, timeout_s, params, payload):
        try:
            out.append(Answered(reply.key, ok=decode_ok(reply.payload)) if reply.ok
                       else Answered(reply.key, err=decode_err(reply.payload)))
        except ProtocolError as err:
            if on_reject is not None:
                on_reject(reply.key, err)
    return out


def fixed_key(key_expr: str) -> str | None:
    """The key itself if `key_expr` has no wildcard (every sample then has exactly that key), else None."""
    return None if "*" in key_expr else key_expr


class _Closing:
    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()  # type: ignore[attr-defined]


class _ZenohPublisher:
    """A declared Zenoh publisher; `put` is Zenoh's own (no Python frame in between)."""

    __slots__ = ("_pub", "put")

    def __init__(self, pub: zenoh.Publisher) -> None:
        self._pub = pub
        self.put = pub.put

    @property
    def matching(self) -> bool:
        # zenoh's stub says matching_status is a bool; it is a MatchingStatus (zenoh 1.10)
        return self._pub.matching_status.matching  # type: ignore[attr-defined]


_zenoh_opened = False  # a ZenohBus was made in this process


def zenoh_was_opened() -> bool:
    """Whether this process made a ZenohBus: Zenoh's runtime threads then hold Python objects
    (the callbacks), and may let go of one after the interpreter began to finalize, which aborts
    the process (see zenform.cli.main, which leaves before that)."""
    return _zenoh_opened


class ZenohBus(_Closing):
    """A Bus over a zenoh session; publishers are declared and reliable-blocking so nothing is
    dropped between the world, the robots and the recorder."""

    def __init__(self, session: zenoh.Session, *, barriers: bool = True) -> None:
        """`barriers` False where the router's access rules may deny the barrier's query (secure
        mode, a user's Zenoh config): a closing session then waits `LINGER_S` as before."""
        global _zenoh_opened
        _zenoh_opened = True
        self.session = session
        self.barriers = barriers
        self._keep: list[object] = []
        self._takers: list[tuple[threading.Event, threading.Thread]] = []  # who empties each FIFO

    def publisher(self, key: str) -> Publisher:
        """A Zenoh publisher on `key` that blocks rather than drops when the link is congested."""
        return _ZenohPublisher(self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK))

    def subscribe(self, key_expr: str, callback: Callback, *, inline: bool = False) -> object:
        """A Zenoh callback subscriber. By default Zenoh hands each subscription's samples to a
        thread of that subscription's own, so two subscriptions' samples may be handled in another
        order than they came (a robot's new goal after the sense that followed it). `inline`: the
        callback runs on Zenoh's receive thread itself, in the order the link delivered the samples,
        across every inline subscription; it must be short and never block."""
        return self._declare(key_expr, callback, None, inline)

    def subscribe_latest(self, key_expr: str, callback: Callback, capacity: int) -> object:
        """Like `subscribe`, but samples wait for the callback in a ring of `capacity` inside Zenoh
        (Rust, no GIL), taken by a thread of their own. When they arrive faster than the callback
        takes them (a flood of garbage), the oldest are dropped there, unseen: what the callback
        gets is never more than `capacity` messages old, and the link never backs up into a
        queue of seconds that real messages would wait behind."""
        return self._declare(key_expr, callback, capacity)

    def subscribe_typed(self, key_expr: str, decode: Decoder[T], on_message: MessageCallback[T],
                        on_reject: RejectCallback, *, capacity: int | None = None, inline: bool = False) -> object:
        """Decoded messages to `on_message(key, message)`, bad bytes' ProtocolError to
        `on_reject(key, error)`; through a ring of `capacity` as `subscribe_latest` if given;
        `inline` as for `subscribe`."""
        return self._declare(key_expr, typed_delivery(key_expr, decode, on_message, on_reject), capacity, inline)

    def _declare(self, key_expr: str, callback: Callback, capacity: int | None, inline: bool = False) -> object:
        key = fixed_key(key_expr)  # no str(sample.key_expr) a sample when every sample has this key
        if key is None:
            def on_sample(sample: zenoh.Sample) -> None:
                callback(str(sample.key_expr), sample.payload.to_bytes())
        else:
            def on_sample(sample: zenoh.Sample) -> None:
                callback(key, sample.payload.to_bytes())

        sub: object
        if capacity is None:
            sub = self.session.declare_subscriber(
                key_expr, zenoh.handlers.Callback(on_sample, indirect=False) if inline else on_sample)
        else:
            sub = ring = self.session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(capacity))

            def take() -> None:
                while True:
                    try:
                        sample = ring.recv()
                    except Exception:  # undeclared: the session is closing
                        return
                    try:
                        on_sample(sample)
                    except Exception as exc:  # as Zenoh does for a callback: report it, keep receiving
                        report_callback_error(key_expr, exc)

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
                batch: list[tuple[str, bytes]] = []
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
        """A Zenoh liveliness token on `key`, withdrawn when the session closes or the process dies."""
        token = self.session.liveliness().declare_token(key)
        self._keep.append(token)
        return token

    def watch_liveliness(self, key_expr: str, callback: LivelinessCallback) -> object:
        """A liveliness subscriber with history: the tokens present now, then every change."""
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        self._keep.append(sub)
        return sub

    def serve(self, key_expr: str, handler: QueryHandler | PayloadQueryHandler, *,
              with_payload: bool = False) -> object:
        """Answer queries on `key_expr` with `handler(key, parameters)`, or with
        `handler(key, parameters, payload)` (the query's bytes, or None) if `with_payload`."""
        def on_query(query: zenoh.Query) -> None:
            key = str(query.key_expr)
            if with_payload:
                payload = query.payload.to_bytes() if query.payload is not None else None
                answer = handler(key, str(query.parameters), payload)  # type: ignore[call-arg]
            else:
                answer = handler(key, str(query.parameters))  # type: ignore[call-arg]
            if isinstance(answer, list):
                for reply_key, reply in answer:
                    query.reply(reply_key, reply)
            elif isinstance(answer, ErrorReply):
                query.reply_err(answer.payload)
            elif answer is not None:
                query.reply(key, answer)

        q = self.session.declare_queryable(key_expr, on_query)
        self._keep.append(q)
        return q

    def query(self, key: str, timeout_s: float, params: str = "",
              payload: bytes | None = None, *, every_reply: bool = False) -> list[tuple[str, bytes]]:
        """The ok replies of a Zenoh get on `key` (with `params` and `payload`), within `timeout_s`;
        `every_reply`: no consolidation (Zenoh's default keeps one reply a key)."""
        return [(r.key, r.payload) for r in self.replies(key, timeout_s, params, payload, every_reply=every_reply)
                if r.ok]

    def replies(self, key: str, timeout_s: float, params: str = "",
                payload: bytes | None = None, *, every_reply: bool = False) -> list[Reply]:
        """Every reply of a Zenoh get on `key`: its ok samples and its reply errors (`Reply.ok`
        False, told apart by Zenoh, never by their bytes), within `timeout_s`; `every_reply` as
        for `query`."""
        out = []
        selector = zenoh.Selector(key, params) if params else key
        consolidation = zenoh.ConsolidationMode.NONE if every_reply else None  # None: Zenoh's default
        for reply in self.session.get(selector, timeout=timeout_s, payload=payload, consolidation=consolidation):
            sample = reply.ok
            if sample is not None:
                out.append(Reply(str(sample.key_expr), sample.payload.to_bytes()))
            elif reply.err is not None:
                out.append(Reply(key, reply.err.payload.to_bytes(), ok=False))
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

    def barrier(self, timeout_s: float = BARRIER_S) -> bool:
        """A query on `BARRIER_KEY`, answered by the router (see there); False if barriers are off,
        the query failed or no answer came within `timeout_s`."""
        if not self.barriers:
            return False
        start = time.monotonic()
        try:
            for _reply in self.session.get(BARRIER_KEY, timeout=timeout_s):
                pass
        except Exception:  # a session closing: nothing to wait for
            return False
        return time.monotonic() - start < timeout_s

    def close(self, *, linger_s: float = LINGER_S, timeout_s: float = 5.0) -> bool:
        """Close the session once its last puts have left: a barrier (without barriers, a pause
        of `linger_s`), skipped when `linger_s` is 0 (a caller that knows when it last put passes
        `linger_after(...)`); False if Zenoh did not finish within `timeout_s` (the caller may
        then exit hard rather than hang at interpreter shutdown)."""
        self.stop_receiving()
        if linger_s > 0:
            # Zenoh drops what is still queued at close: the last puts leave first
            if self.barriers:
                self.barrier()
            else:
                time.sleep(linger_s)
        done = threading.Event()

        def close_session() -> None:
            try:
                self.session.close()
            except Exception:
                pass
            done.set()

        threading.Thread(target=close_session, name="zenoh-close", daemon=True).start()
        return done.wait(timeout_s)


@functools.lru_cache(maxsize=4096)
def _key_pattern(key_expr: str) -> re.Pattern[str]:
    pattern = "/".join(
        "(?:[^/]+(?:/[^/]+)*)?" if chunk == "**" else "[^/]+" if chunk == "*" else re.escape(chunk)
        for chunk in key_expr.split("/")
    )
    return re.compile(pattern.replace("/(?:[^/]+(?:/[^/]+)*)?", "(?:/[^/]+)*"))


# A pure function of two strings, asked for the same few pairs at every put of a memory swarm
# (each subscription against each key): its answers are kept, a bounded number of them.
@functools.lru_cache(maxsize=1 << 16)
def key_matches(key_expr: str, key: str) -> bool:
    """Zenoh key-expression matching for `*` (one chunk) and `**` (any chunks)."""
    return _key_pattern(key_expr).fullmatch(key) is not None


class _MemPublisher:
    def __init__(self, bus: MemoryBus, key: str) -> None:
        self.bus, self.key = bus, key

    def put(self, payload: bytes) -> None:
        self.bus.put(self.key, payload)

    @property
    def matching(self) -> bool:
        return any(key_matches(expr, self.key) for expr, _cb in self.bus.subs)


class MemoryBus(_Closing):
    """Synchronous in-memory bus for unit tests: a put runs matching callbacks inline.

    An exception in a `subscribe_typed` callback does not reach the putter (as over Zenoh):
    it is reported on stderr and kept in `errors`, for tests to assert there were none."""

    def __init__(self) -> None:
        self.subs: list[tuple[str, Callback]] = []
        self.tokens: set[str] = set()
        self.watchers: list[tuple[str, LivelinessCallback]] = []
        self.queryables: list[tuple[str, QueryHandler | PayloadQueryHandler, bool]] = []
        self.log: list[tuple[str, bytes]] = []
        self.errors: list[BaseException] = []

    def publisher(self, key: str) -> Publisher:
        """A publisher whose puts go straight to `put`."""
        return _MemPublisher(self, key)

    def put(self, key: str, payload: bytes) -> None:
        """Deliver one payload on `key` to every matching subscription, inline."""
        self.log.append((key, payload))
        for expr, cb in list(self.subs):
            if key_matches(expr, key):
                cb(key, payload)

    def subscribe(self, key_expr: str, callback: Callback, *, inline: bool = False) -> object:
        """Register `callback` for every later put on a key matching `key_expr` (always inline)."""
        self.subs.append((key_expr, callback))
        return callback

    def subscribe_latest(self, key_expr: str, callback: Callback, capacity: int) -> object:
        """As `subscribe`: delivery is synchronous, so nothing waits and nothing is dropped."""
        return self.subscribe(key_expr, callback)  # synchronous: nothing ever waits

    def subscribe_batches(self, key_expr: str, on_batch: BatchCallback, capacity: int = 1 << 16,
                          max_batch: int = 4096) -> object:
        """As `subscribe`, each put handed over as a batch of one."""
        return self.subscribe(key_expr, lambda key, payload: on_batch([(key, payload)]))

    def subscribe_typed(self, key_expr: str, decode: Decoder[T], on_message: MessageCallback[T],
                        on_reject: RejectCallback, *, capacity: int | None = None, inline: bool = False) -> object:
        """As ZenohBus.subscribe_typed (the ring is moot: delivery is synchronous, always inline)."""
        return self.subscribe(key_expr, typed_delivery(key_expr, decode, on_message, on_reject, self._report))

    def _report(self, key_expr: str, exc: BaseException) -> None:
        self.errors.append(exc)
        report_callback_error(key_expr, exc)

    def declare_token(self, key: str) -> object:
        """Add a liveliness token, telling the watchers of matching keys at once."""
        self.tokens.add(key)
        for expr, cb in list(self.watchers):
            if key_matches(expr, key):
                cb(key, True)
        return key

    def drop_token(self, key: str) -> None:
        """Withdraw a liveliness token, as a process that dies does."""
        self.tokens.discard(key)
        for expr, cb in list(self.watchers):
            if key_matches(expr, key):
                cb(key, False)

    def watch_liveliness(self, key_expr: str, callback: LivelinessCallback) -> object:
        """Register `callback` for token changes; it is called at once for matching tokens held now."""
        self.watchers.append((key_expr, callback))
        for key in sorted(self.tokens):
            if key_matches(key_expr, key):
                callback(key, True)
        return callback

    def serve(self, key_expr: str, handler: QueryHandler | PayloadQueryHandler, *,
              with_payload: bool = False) -> object:
        """Register `handler` for the queries on keys that `key_expr` matches."""
        self.queryables.append((key_expr, handler, with_payload))
        return handler

    def query(self, key: str, timeout_s: float, params: str = "",
              payload: bytes | None = None, *, every_reply: bool = True) -> list[tuple[str, bytes]]:
        """The ok answers of every queryable whose key expression meets `key`, asked inline (every
        reply, always)."""
        return [(r.key, r.payload) for r in self.replies(key, timeout_s, params, payload) if r.ok]

    def replies(self, key: str, timeout_s: float, params: str = "",
                payload: bytes | None = None, *, every_reply: bool = True) -> list[Reply]:
        """Every answer of the queryables whose key expression meets `key`, errors included."""
        out: list[Reply] = []
        for expr, handler, with_payload in list(self.queryables):
            if key_matches(expr, key) or key_matches(key, expr):
                answer = handler(key, params, payload) if with_payload else handler(key, params)  # type: ignore[call-arg]
                if isinstance(answer, list):
                    out.extend(Reply(k, p) for k, p in answer)
                elif isinstance(answer, ErrorReply):
                    out.append(Reply(key, answer.payload, ok=False))
                elif answer is not None:
                    out.append(Reply(key, answer))
        return out

    def stop_receiving(self) -> None:
        """Forget every subscription, watcher, queryable and token declared on this bus."""
        self.subs.clear()
        self.watchers.clear()
        self.queryables.clear()
        self.tokens.clear()

    def barrier(self, timeout_s: float = BARRIER_S) -> bool:
        """Every put was delivered when it was made: nothing to wait for."""
        return True

    def close(self, *, linger_s: float = LINGER_S) -> bool:
        """Forget everything declared (see `stop_receiving`); closing in memory always succeeds
        (nothing is queued, so nothing lingers)."""
        self.stop_receiving()
        return True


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
        self.last_put_s: float | None = None  # time.monotonic of the last event put (see linger_after)

    def emit(self, kind: EventKind | str, robot: int | None = None, detail: str = "", **data: object) -> None:
        """Publish one event stamped with the owner's sim time; never raises (an event must not stop its publisher)."""
        try:
            self._pub.put(Event(self.sim_time_ns, kind, self.source, robot, detail[:4096], dict(data)).encode())
            self.published += 1
            self.last_put_s = time.monotonic()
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
        self.emit(EventKind.REJECTED_MESSAGE, robot, f"{key}: {error}", key=key, count=count)

    def flush_rejections(self) -> None:
        """Announce rejections still unannounced (called before a process stops)."""
        with self._lock:
            count, self._unannounced = self._unannounced, 0
        if count:
            self.emit(EventKind.REJECTED_MESSAGE, None, f"{count} more rejected messages", count=count)
