"""The recorder: every message under `<ns>/**`, payload bytes unchanged, into MCAP.

Messages wait inside Zenoh and are taken in bursts (`Bus.subscribe_batches`); each burst
is enqueued with its receive time, and a writer thread does the MCAP work off the bus's
critical path. It flushes (closes the open chunk and hands it
to the OS) at most `flush_interval_s` after the first message that is not on disk
yet, whatever the traffic, so a SIGKILL loses at most that much plus what was still
in the queue; `zenform.logs.read_messages` reads such a file and
`zenform.logs.recover.recover` rewrites it complete and indexed. The files themselves
are written by `zenform.logs.mcaplog.McapLog` (re-exported here).

Next to the msgpack channels the recorder writes Foxglove's viewing channels, derived
from the world states, goals, commands and events: with foxglove-sdk installed
(`scene_format` "auto" or "protobuf"), the channels `zenform foxglove` serves live,
built by the same code (`zenform.viz.scene.LogViews`): `/foxglove/scene` as the SDK's
protobuf `foxglove.SceneUpdate`, and `/zenform/errors`, `/zenform/latency`,
`/zenform/events` as json; without it (or "json"), `/foxglove/scene` alone as json
with a JSON Schema (`zenform.logs.foxglove`). `scene=False` turns them off.

Splitting (`split_size` bytes and/or `split_duration_s` seconds), named as ros2 bag
names its files: recording to `runs/run.mcap` writes `runs/run_0.mcap`,
`runs/run_1.mcap`, `runs/run_2.mcap`, ... (the given name itself is not written; any
earlier `run_<n>.mcap` MCAP files there are removed first, as a recording overwrites).
A file ends, finished with its summary and index, once its size on disk passes
`split_size` (the open chunk is kept at a quarter of that or less, so a file
overshoots by at most one chunk and the summary) or once a message arrives more than
`split_duration_s` (receive time) after the file's first message; that message opens
the next file. Each file registers again the schemas and channels it uses and
carries the recording's metadata plus `split_index`; sequence numbers continue per
channel across files, so no message is lost or written twice at a seam. Use
`split_files(path)` to list a split recording in order.

A flood of garbage must not fill the disk: on each key, the first
`RECORD_UNCHECKED_PER_S` messages of every second are recorded as they came, whatever
they are; beyond that, only messages that decode as the key's message type are (no
valid message is ever left out). The same holds for keys never seen before beyond
`RECORD_NEW_KEYS_PER_S` of them a second (a flood on random keys). What is left out is counted per key, announced once a
second in an `unrecorded_messages` event (source `recorder`), and the remainder is
written into the log as such an event at close.

When the file can no longer be written (the disk is full, the log directory is gone, the
filesystem turned read-only), the recorder keeps what it has and stops writing: it cuts
the file back to the end of its last complete record (a clean prefix that every log verb
reads and `zenform recover` completes), or, if the directory merely vanished from its
path (moved, lazily unmounted), finishes the file complete where it now lives. It says
so in one line on stderr and in one `recorder_failed` event on the bus (the world acts
on the scenario's `recorder.on_failure`), then stays up, counting per key what it no
longer writes, until it is stopped (`Recorder.error` is then the failure).

What a file is, for reading several files of one run together (`zenform.logs.multi`):
the `zenform` metadata record names the swarm, the recording (`recording_id`), its start
time, host and pid; `zenform_scenario` holds the scenario the world answered on
`world/scenario` when the recorder came up (a recorder started mid-run has no
`run_start` event); a clean close adds `zenform_recorder_end` with the per-key counts
written.
"""

from __future__ import annotations

import collections
import functools
import json
import os
import queue
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from protocol import DECODERS, Event, EventKind, Keys
from protocol.bus import Bus
from protocol.control import FAULT_DECODERS
from protocol.errors import BadInput, ZenformError
from protocol.events import RecorderFailed, UnrecordedMessages
from protocol.keys import message_type_of_topic
from protocol.process import (
    steady_time_ns,  # log times never jump with the wall clock: replay paces by them
)

from .foxglove import (
    DEFAULT_MAX_HZ,
    SceneBuilder,
)
from .mcaplog import (  # noqa: F401 - the file writer, re-exported: what `zenform.logs.recorder` offered
    DEFAULT_CHUNK_SIZE,
    LogFailure,
    McapLog,
    failure_reason,
    free_path,
    split_files,
    split_path,
)
from .record_args import MIN_SPLIT_SIZE  # noqa: F401 - re-exported

_STOP = object()
# Per key and second, what is recorded unchecked; beyond it only valid messages are (see above).
# A real key carries one message a tick: a lockstep run of the shipped scenarios ticks at a few
# hundred a second, so normal traffic is never decoded here (the writer keeps up as before).
RECORD_UNCHECKED_PER_S = 1000
RECORD_NEW_KEYS_PER_S = 100  # keys seen for the first time, a second (each costs a channel)


TRIM_INTERVAL_S = 10.0  # how often the writer hands freed heap back to the OS (see _release_free_heap)


@functools.cache
def _libc():
    import ctypes
    import ctypes.util

    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None


def _malloc_trim():
    lib = _libc()
    return getattr(lib, "malloc_trim", None) if lib is not None else None  # not glibc: nothing to trim


# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_ARENA_MAX = -1, -3, -8
HEAP_MMAP_THRESHOLD = 128 * 1024  # glibc's default starting value, held fixed
HEAP_TRIM_THRESHOLD = 256 * 1024
HEAP_ARENAS = 2


def bound_heap() -> bool:
    """Set glibc's allocator for a process that lives as long as the run and takes bursts: call
    it before the Zenoh session opens (its threads then share `HEAP_ARENAS` arenas). False where
    the C library is not glibc (nothing set).

    The recorder allocates large short-lived buffers (a chunk being built and compressed, a
    burst of payloads queued for the writer) among long-lived small objects, from several
    threads. glibc raises its mmap threshold each time it frees a large mmapped block, after
    which such buffers are carved from the heap instead, where the long-lived objects around
    them keep the freed space from going back: with every burst (a router restart releasing a
    backlog) the heap grew and stayed, up to 10 MiB free in it after `malloc_trim`, and a
    30-minute chaos soak measured +4.9 % RSS over its second half. Held fixed, the threshold keeps
    every large buffer mmapped, unmapped when freed; free heap then stayed near 1 MiB."""
    lib = _libc()
    mallopt = getattr(lib, "mallopt", None) if lib is not None else None
    if mallopt is None:
        return False
    ok = True
    for param, value in ((_M_ARENA_MAX, HEAP_ARENAS), (_M_MMAP_THRESHOLD, HEAP_MMAP_THRESHOLD),
                         (_M_TRIM_THRESHOLD, HEAP_TRIM_THRESHOLD)):
        ok = bool(mallopt(param, value)) and ok
    return ok


def _release_free_heap() -> None:
    """Glibc's `malloc_trim(0)`: the heap a reconnection or a burst freed goes back to the OS. A
    recorder lives as long as the run and sees every process come and go; without it glibc kept
    130-200 kB of freed heap per restarted process or router restart (a 10-minute soak: +29 % RSS)."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)



def _log_views(keys: Keys, max_hz: float, scene_format: str):
    """The SDK's viewing channels (`LogViews`), or None for the JSON scene ("json", or "auto"
    without foxglove-sdk); "protobuf" without the SDK is refused in one line."""
    if scene_format == "json":
        return None
    try:
        from ..viz.scene import LogViews
    except ImportError:
        if scene_format == "protobuf":
            raise BadInput("--scene protobuf needs foxglove-sdk: pip install 'zenform[foxglove]'") from None
        return None
    return LogViews(keys, max_hz)


class RecordingFailed(ZenformError):
    """The recording stopped writing before the recorder was stopped (see `LogFailure`)."""


@dataclass(frozen=True)
class _Metadata:
    """A queue item: a metadata record for the writer thread to add."""

    name: str
    data: dict[str, str]


SCENARIO_ASK_INTERVAL_S = 1.0  # how often a recorder without the run's scenario asks the world for it


class Recorder:
    """Subscribes to the whole namespace and writes it to MCAP from a thread of its own."""

    def __init__(self, bus: Bus, keys: Keys, path: str | Path, flush_interval_s: float = 0.5, *,
                 split_size: int | None = None, split_duration_s: float | None = None,
                 scene: bool = True, scene_max_hz: float = DEFAULT_MAX_HZ, sensing: bool = True,
                 ask_scenario: bool = True, path_check_s: float = 0.5, scene_format: str = "auto",
                 select: Callable[[str], bool] | None = None) -> None:
        self._select = select  # `record --topics/--exclude`: the keys to record (None: all)
        self.log = McapLog(path, {"swarm": keys.swarm, "started_unix_ns": str(time.time_ns()),
                                  "host": socket.gethostname(), "pid": str(os.getpid()),
                                  "sensing": "true" if sensing else "false"},
                           split_size=split_size, split_duration_s=split_duration_s)
        # Foxglove's channels: the SDK's protobuf scene and the plot channels of `zenform foxglove`
        # (zenform.viz.scene.LogViews) when foxglove-sdk is installed, else the JSON scene alone.
        self.scene: SceneBuilder | None = None
        self.views = None
        if scene:
            self.views = _log_views(keys, scene_max_hz, scene_format)
            if self.views is None:
                self.scene = SceneBuilder(scene_max_hz)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._flush_interval_s = flush_interval_s
        self._path_check_s = path_check_s
        self.flushes = 0
        self.error: BaseException | None = None
        self.failure: LogFailure | None = None  # set (and announced) once the log stops writing
        self.keys = keys
        self._bus = bus
        self._events_pub = bus.publisher(keys.events)
        self._window: dict[str, tuple[int, int]] = {}  # key -> (second, messages seen in it)
        self._new_keys = [0, 0]  # second, keys first seen in it
        self.unrecorded: collections.Counter[str] = collections.Counter()  # per key, whole recording
        self._unannounced: collections.Counter[str] = collections.Counter()
        self._announce_due = 0.0
        self._own_events: set[bytes] = set()
        self.last_put_s: float | None = None  # time.monotonic of its last own event put (see linger_after)
        self._closing = threading.Event()
        self._run_started = threading.Event()  # a run_start passed: the file names its scenario itself
        self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
        self._thread.start()
        put = self._queue.put

        def on_batch(batch: list[tuple[str, bytes]]) -> None:
            put((batch, steady_time_ns()))  # one queue item a burst: the writer takes a burst at a time

        if sensing:
            bus.subscribe_batches(keys.all, on_batch)
        else:
            # Everything but the robots' sensing, which then never crosses to this host for the
            # recorder (with sensing relays it is computed on the robots' hosts): `resim` and
            # `info` need only the states and commands. Zenoh cannot subscribe to "all but", so
            # the key space is named part by part.
            for expr in (f"{keys.ns}/*", f"{keys.ns}/world/**", f"{keys.ns}/robot/*/cmd",
                         f"{keys.ns}/robot/*/goal", f"{keys.ns}/alive/**", f"{keys.ns}/replay/**"):
                bus.subscribe_batches(expr, on_batch)
        bus.declare_token(keys.alive_recorder)
        if ask_scenario:
            threading.Thread(target=self._ask_scenario, name="ask-scenario", daemon=True).start()

    @property
    def paths(self) -> list[Path]:
        """The files written so far (one unless splitting)."""
        return list(self.log.paths)

    @property
    def recording_id(self) -> str:
        """This recording's id, in every file's `zenform` metadata."""
        return self.log.recording_id

    def describe_output(self) -> str:
        """Where the recording went, for a one-line report: the file, or `N files FIRST ... LAST`."""
        paths = self.log.paths
        return str(paths[0]) if len(paths) == 1 else f"{len(paths)} files {paths[0]} ... {paths[-1].name}"

    def _ask_scenario(self) -> None:
        """Ask the world which scenario runs, until it answers or a run_start passes (a recorder
        started mid-run has no run_start: the answer lets its file be read, and matched, alone)."""
        while not (self._closing.is_set() or self._run_started.is_set()):
            try:
                answers = self._bus.query(self.keys.world_scenario, 2.0)
            except Exception:  # a session closing, a denied query: nothing to record
                answers = []
            for _key, payload in answers:
                try:
                    text = payload.decode("utf-8")
                    if isinstance(json.loads(text), dict):
                        self._queue.put(_Metadata("zenform_scenario", {
                            "scenario_json": text, "asked_unix_ns": str(time.time_ns())}))
                        return
                except (UnicodeDecodeError, ValueError):
                    continue
            self._closing.wait(SCENARIO_ASK_INTERVAL_S)

    def _admit(self, key: str, payload: bytes, log_time_ns: int) -> bool:
        """Record this message? Yes within the key's unchecked budget, else only if it is valid.

        A key never seen costs a channel in the file: beyond RECORD_NEW_KEYS_PER_S new keys a
        second (a flood on random keys), a message on a new key is recorded only if valid."""
        second = log_time_ns // 1_000_000_000
        window = self._window.get(key)
        if window is None:
            if self._new_keys[0] != second:
                self._new_keys = [second, 0]
            if self._new_keys[1] >= RECORD_NEW_KEYS_PER_S and not self._valid(key, payload):
                self._left_out("(new keys beyond the budget)")  # not per key: they are unbounded
                return False
            self._new_keys[1] += 1
            self._window[key] = (second, 1)
            return True
        seen = 1 if window[0] != second else window[1] + 1
        self._window[key] = (second, seen)
        if seen <= RECORD_UNCHECKED_PER_S or self._valid(key, payload):
            return True
        self._left_out(key)
        return False

    @staticmethod
    def _valid(key: str, payload: bytes) -> bool:
        kind = message_type_of_topic(key)
        if kind is None:
            return False
        try:
            (DECODERS.get(kind) or FAULT_DECODERS[kind])(payload)
            return True
        except Exception:  # ProtocolError, and whatever else: the recording must go on
            return False

    def _left_out(self, key: str) -> None:
        self.unrecorded[key] += 1
        self._unannounced[key] += 1

    def _unrecorded_event(self) -> bytes:
        counts, self._unannounced = self._unannounced, collections.Counter()
        total = sum(counts.values())
        top = dict(counts.most_common(10))
        return Event(steady_time_ns(), EventKind.UNRECORDED_MESSAGES, "recorder", None,
                     f"{total} invalid messages beyond {RECORD_UNCHECKED_PER_S}/s on a key not recorded "
                     f"on {len(counts)} keys", UnrecordedMessages(total, top).to_data()).encode()

    def _publish_own(self, event: bytes) -> None:
        """Put one of the recorder's own events on the bus; the copy that comes back is not recorded."""
        self._own_events.add(event)
        try:
            self._events_pub.put(event)
            self.last_put_s = time.monotonic()
        except Exception:
            self._own_events.discard(event)

    def _announce(self) -> None:
        now = time.monotonic()
        if self._unannounced and now >= self._announce_due:
            self._announce_due = now + 1.0
            event = self._unrecorded_event()
            # Into the log directly (exact, even if the bus closes now), and on the bus for the
            # world and monitors.
            self.log.write(self.keys.events, event, steady_time_ns())
            self._publish_own(event)

    def _check_failure(self) -> None:
        """Once the log has stopped writing: one line on stderr, one recorder_failed event on the bus."""
        failure = self.log.failure
        if failure is None or self.failure is not None:
            return
        self.failure = failure
        print(f"zenform record: error: {failure.line()}; the recorder stays up and counts what it cannot write",
              file=sys.stderr, flush=True)
        payload = RecorderFailed(failure.reason, str(failure.path), failure.written, failure.error,
                                 self.recording_id)
        self._publish_own(Event(time.time_ns(), EventKind.RECORDER_FAILED, "recorder", None,
                                f"recording to {failure.path} stopped: {failure.reason}", payload.to_data()).encode())

    def _write(self, key: str, payload: bytes, log_time_ns: int) -> None:
        if key == self.keys.events:
            if payload in self._own_events:
                self._own_events.discard(payload)
                return
            if b"run_start" in payload:
                self._run_started.set()  # (a false positive only stops asking the world for the scenario)
                self._note_scenario(payload)
        if self._select is not None and not self._select(key):
            return
        admitted = self._admit(key, payload, log_time_ns)
        if self._unannounced:
            self._announce()
        if not admitted:
            return
        self.log.write(key, payload, log_time_ns)
        if self.views is not None and self.failure is None:
            for topic, schema, data, publish_ns in self.views.observe(key, payload, log_time_ns):
                self.log.write_view(topic, schema, data, log_time_ns, publish_ns)
        if self.scene is not None and self.failure is None:
            scene = self.scene.observe(key, payload, log_time_ns)
            if scene is not None:
                self.log.write_scene(scene[0], log_time_ns, scene[1])

    def _note_scenario(self, payload: bytes) -> None:
        """A run_start's scenario into the metadata, so that every later split file names it too
        (a file after the first holds no run_start, and is read alone by its metadata)."""
        from protocol import decode_event

        try:
            event = decode_event(payload)
            scenario_json = event.data.get("scenario_json") if event.kind == EventKind.RUN_START else None
        except Exception:  # noqa: BLE001 - recorded garbage: nothing to note
            return
        noted = self.log.metadata("zenform_scenario")
        if isinstance(scenario_json, str) and (noted is None or noted.get("scenario_json") != scenario_json):
            self.log.add_metadata("zenform_scenario", {"scenario_json": scenario_json, "from": "run_start",
                                                       "noted_unix_ns": str(time.time_ns())})

    def _drain(self) -> None:
        interval = self._flush_interval_s
        flush_due: float | None = None  # when the oldest message not yet on disk must be flushed
        check_due = time.monotonic() + self._path_check_s  # when to see the file is still where it was
        trim_due = time.monotonic() + TRIM_INTERVAL_S
        try:
            while True:
                now = time.monotonic()
                wake = check_due if flush_due is None else min(flush_due, check_due)
                try:
                    item = self._queue.get(timeout=max(0.0, wake - now))
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if isinstance(item, _Metadata):
                    # The world's answer to the scenario question, unless a run_start named the
                    # scenario first (an answer still on its way when the run_start passed): one
                    # record of it, not two.
                    if self.log.metadata(item.name) is None:
                        self.log.add_metadata(item.name, item.data)
                elif item is not None:
                    batch, log_time_ns = item
                    write = self._write
                    for key, payload in batch:
                        write(key, payload, log_time_ns)
                    if flush_due is None:
                        flush_due = time.monotonic() + interval
                now = time.monotonic()
                if flush_due is not None and now >= flush_due:
                    self.log.flush()
                    self.flushes += 1
                    flush_due = None
                if now >= check_due:
                    check_due = now + self._path_check_s
                    self.log.check_path()
                    if now >= trim_due:
                        trim_due = now + TRIM_INTERVAL_S
                        _release_free_heap()
                if self.failure is None and self.log.failure is not None:
                    self._check_failure()
        except BaseException as exc:  # not an OS error (the log handles those): a bug must surface
            self.error = exc

    def close(self) -> dict[str, int]:
        """Stop after everything already received is written; returns counts per topic.

        If the log stopped writing before (see `failure`), `error` is then a RecordingFailed
        saying what the files keep and how many messages were not written."""
        self._closing.set()
        self._queue.put(_STOP)
        self._thread.join()
        if self.error is None:
            if self._unannounced and self.log.failure is None:  # the bus is closed by now: into the log directly
                self.log.write(self.keys.events, self._unrecorded_event(), steady_time_ns())
            self.log.check_path()
            counts = dict(self.log.counts)
            self.log.close({"stopped_unix_ns": str(time.time_ns()), "messages": str(sum(counts.values())),
                            "counts_json": json.dumps(counts, sort_keys=True),
                            "unrecorded": str(sum(self.unrecorded.values()))})
            self._check_failure()
        failure = self.failure
        if failure is not None and self.error is None:
            unwritten = sum(self.log.unwritten.values())
            at = time.strftime("%H:%M:%S", time.localtime(failure.at_unix_ns / 1e9))
            self.error = RecordingFailed(
                f"{failure.reason} ({failure.error}) at {at}: the file keeps {failure.written} messages; "
                f"{unwritten} were not written")
        return dict(self.log.counts)
