"""The recorder: every message under `<ns>/**`, payload bytes unchanged, into MCAP.

Messages wait inside Zenoh and are taken in bursts (`Bus.subscribe_batches`); each burst
is enqueued with its receive time, and a writer thread does the MCAP work off the bus's
critical path. It flushes (closes the open chunk and hands it
to the OS) at most `flush_interval_s` after the first message that is not on disk
yet, whatever the traffic, so a SIGKILL loses at most that much plus what was still
in the queue; `zenform.logs.read_messages` reads such a file and
`zenform.logs.recover.recover` rewrites it complete and indexed.

Next to the msgpack channels the recorder writes a Foxglove viewing channel,
`/foxglove/scene` (json, schema `foxglove.SceneUpdate`), derived from the world
states and the goals (see `zenform.logs.foxglove`); `scene=False` turns it off.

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
"""

from __future__ import annotations

import collections
import functools
import math
import queue
import re
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from protocol import DECODERS, Event, EventKind, Keys, peek_time_ns
from protocol.bus import Bus
from protocol.events import UnrecordedMessages
from protocol.keys import message_type_of_topic
from protocol.mcap_schemas import MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING, schema_for
from protocol.process import (
    steady_time_ns,  # log times never jump with the wall clock: replay paces by them
)

from .foxglove import (
    DEFAULT_MAX_HZ,
    SCENE_MESSAGE_ENCODING,
    SCENE_SCHEMA_ENCODING,
    SCENE_SCHEMA_NAME,
    SCENE_TOPIC,
    SceneBuilder,
    scene_schema_bytes,
)
from .record_args import MIN_SPLIT_SIZE

_STOP = object()
_MAGIC = b"\x89MCAP0\r\n"
DEFAULT_CHUNK_SIZE = 512 * 1024
# Per key and second, what is recorded unchecked; beyond it only valid messages are (see above).
# A real key carries one message a tick: a lockstep run of the shipped scenarios ticks at a few
# hundred a second, so normal traffic is never decoded here (the writer keeps up as before).
RECORD_UNCHECKED_PER_S = 1000
RECORD_NEW_KEYS_PER_S = 100  # keys seen for the first time, a second (each costs a channel)


def split_path(path: str | Path, index: int) -> Path:
    """File `index` of a split recording to `path`: `<stem>_<index><suffix>` (ros2 bag style)."""
    path = Path(path)
    return path.with_name(f"{path.stem}_{index}{path.suffix or '.mcap'}")


def split_files(path: str | Path) -> list[Path]:
    """The files of a split recording to `path`, in order (`<stem>_0`, `<stem>_1`, ... while they exist)."""
    out: list[Path] = []
    while split_path(path, len(out)).exists():
        out.append(split_path(path, len(out)))
    return out


def _remove_stale_splits(path: Path) -> None:
    pattern = re.compile(rf"^{re.escape(path.stem)}_\d+{re.escape(path.suffix or '.mcap')}$")
    if not path.parent.is_dir():
        return
    for old in path.parent.iterdir():
        if pattern.match(old.name) and old.is_file():
            try:
                with open(old, "rb") as f:
                    is_mcap = f.read(len(_MAGIC)) == _MAGIC
                if is_mcap:
                    old.unlink()
            except OSError:
                pass


@functools.cache
def _fast_writer_class():
    """A subclass of mcap's Writer whose add_message writes the Message record with one struct.pack
    instead of a dataclass and six small writes (the same bytes: tests/zenform_tests/test_recorder.py
    checks it). It relies on Writer's private state; if that is not what it expects, the stock method runs."""
    import struct

    from mcap.records import MessageIndex
    from mcap.writer import Writer

    header = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log time, publish time
    opcode = 0x05

    class FastWriter(Writer):
        def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                        sequence: int = 0) -> None:
            stats = getattr(self, "_Writer__statistics", None)
            chunk = getattr(self, "_Writer__chunk_builder", None)
            if stats is None or chunk is None or not hasattr(chunk, "record_writer"):
                return super().add_message(channel_id, log_time, data, publish_time, sequence)
            if stats.message_count == 0 or log_time < stats.message_start_time:
                stats.message_start_time = log_time
            if log_time > stats.message_end_time:
                stats.message_end_time = log_time
            stats.channel_message_counts[channel_id] += 1
            stats.message_count += 1
            if chunk.num_messages == 0 or log_time < chunk.message_start_time:
                chunk.message_start_time = log_time
            if log_time > chunk.message_end_time:
                chunk.message_end_time = log_time
            index = chunk.message_indices.get(channel_id)
            if index is None:
                index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
            buf = chunk.record_writer._buffer
            index.records.append((log_time, buf.tell()))
            chunk.num_messages += 1
            buf.write(header.pack(opcode, 22 + len(data), channel_id, sequence, log_time, publish_time))
            buf.write(data)
            # mcap's Writer.__maybe_finalize_chunk, name-mangled: private, so not in its types
            self._Writer__maybe_finalize_chunk()  # type: ignore[attr-defined]

    return FastWriter


class McapLog:
    """An MCAP writer that registers a schema per message type and a channel per key, and
    splits the recording into several complete files when asked to."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, *,
                 split_size: int | None = None, split_duration_s: float | None = None) -> None:
        if split_size is not None and split_size < MIN_SPLIT_SIZE:
            raise ValueError(f"split_size must be >= {MIN_SPLIT_SIZE} bytes, got {split_size}")
        if split_duration_s is not None and not (split_duration_s > 0 and math.isfinite(split_duration_s)):
            raise ValueError(f"split_duration_s must be a finite number > 0, got {split_duration_s}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.split_size = split_size
        self.split_duration_ns = None if split_duration_s is None else int(split_duration_s * 1e9)
        self.splitting = split_size is not None or split_duration_s is not None
        self._chunk_size = DEFAULT_CHUNK_SIZE if split_size is None else max(
            4096, min(DEFAULT_CHUNK_SIZE, split_size // 4))
        self._metadata = dict(metadata or {})
        if self.splitting:
            self._metadata.setdefault("recording_id", uuid.uuid4().hex)
            _remove_stale_splits(self.path)
        self.paths: list[Path] = []
        self._sequence: dict[str, int] = {}  # per topic, across files
        self.counts: dict[str, int] = {}
        self._rotate_pending = False
        self._open_file()

    # --- files ---

    def _open_file(self) -> None:
        # imported here, so that `zenform robot` (whose parser knows the record options) never loads mcap
        from mcap.writer import CompressionType

        Writer = _fast_writer_class()  # noqa: N806

        path = split_path(self.path, len(self.paths)) if self.splitting else self.path
        self._file = open(path, "wb")  # noqa: SIM115 - closed in _finish_file()
        self.paths.append(path)
        self._writer = Writer(self._file, chunk_size=self._chunk_size, compression=CompressionType.ZSTD,
                              enable_data_crcs=True)
        self._writer.start(profile=PROFILE, library="zenform")
        metadata = dict(self._metadata)
        if self.splitting:
            metadata["split_index"] = str(len(self.paths) - 1)
        if metadata:
            self._writer.add_metadata("zenform", metadata)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._first_log_ns: int | None = None
        self._rotate_pending = False

    def _finish_file(self) -> None:
        self._writer.finish()
        self._file.close()

    def _rotate(self) -> None:
        self._finish_file()
        self._open_file()

    @property
    def current_path(self) -> Path:
        """The file being written now (the last split)."""
        return self.paths[-1]

    def bytes_written(self) -> int:
        """Bytes of the current file handed to the stream so far (the open chunk excluded)."""
        return self._file.tell()

    # --- writing ---

    def _channel(self, topic: str, encoding: str, schema: Callable[[], tuple[str, str, bytes]]) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            schema_name, schema_encoding, schema_data = schema()
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._schemas[schema_name] = self._writer.register_schema(
                    schema_name, schema_encoding, schema_data)
            cid = self._channels[topic] = self._writer.register_channel(topic, encoding, sid)
        return cid

    def _add(self, topic: str, encoding: str, schema: Callable[[], tuple[str, str, bytes]], data: bytes,
             log_time_ns: int, publish_time_ns: int) -> None:
        if self.splitting:
            if self._rotate_pending or (
                    self.split_duration_ns is not None and self._first_log_ns is not None
                    and log_time_ns - self._first_log_ns >= self.split_duration_ns):
                self._rotate()
            if self._first_log_ns is None:
                self._first_log_ns = log_time_ns
        cid = self._channel(topic, encoding, schema)
        seq = self._sequence[topic] = self._sequence.get(topic, 0) + 1
        self._writer.add_message(cid, log_time=log_time_ns, data=data, publish_time=publish_time_ns,
                                 sequence=seq)
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self._check_size()

    def _check_size(self) -> None:
        if self.split_size is not None and self._file.tell() >= self.split_size:
            self._rotate_pending = True  # the next message opens the next file: no empty file at close

    def write(self, topic: str, payload: bytes, log_time_ns: int) -> int:
        """Record one bus message (payload unchanged, msgpack); returns its publish time."""
        publish = peek_time_ns(payload)
        publish = log_time_ns if publish is None else publish
        self._add(topic, MESSAGE_ENCODING, lambda: _msgpack_schema(message_type_of_topic(topic)), payload,
                  log_time_ns, publish)
        return publish

    def write_scene(self, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Record one Foxglove scene update on the scene topic."""
        self._add(SCENE_TOPIC, SCENE_MESSAGE_ENCODING, _scene_schema, data, log_time_ns, publish_time_ns)

    def flush(self) -> None:
        """Close the open chunk and write out everything buffered (no fsync), then see whether the file is due to split."""
        self._writer.flush()
        self._check_size()

    def close(self) -> None:
        """Finish the current file (its open chunk, summary section and footer) and close it."""
        self._finish_file()


@functools.cache
def _msgpack_schema(message_type: str | None) -> tuple[str, str, bytes]:
    name, data = schema_for(message_type)
    return name, SCHEMA_ENCODING, data


@functools.cache
def _scene_schema() -> tuple[str, str, bytes]:
    return SCENE_SCHEMA_NAME, SCENE_SCHEMA_ENCODING, scene_schema_bytes()


class Recorder:
    """Subscribes to the whole namespace and writes it to MCAP from a thread of its own."""

    def __init__(self, bus: Bus, keys: Keys, path: str | Path, flush_interval_s: float = 0.5, *,
                 split_size: int | None = None, split_duration_s: float | None = None,
                 scene: bool = True, scene_max_hz: float = DEFAULT_MAX_HZ, sensing: bool = True) -> None:
        self.log = McapLog(path, {"swarm": keys.swarm, "started_unix_ns": str(time.time_ns())},
                           split_size=split_size, split_duration_s=split_duration_s)
        self.scene = SceneBuilder(scene_max_hz) if scene else None
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._flush_interval_s = flush_interval_s
        self.flushes = 0
        self.error: BaseException | None = None
        self.keys = keys
        self._events_pub = bus.publisher(keys.events)
        self._window: dict[str, tuple[int, int]] = {}  # key -> (second, messages seen in it)
        self._new_keys = [0, 0]  # second, keys first seen in it
        self.unrecorded: collections.Counter[str] = collections.Counter()  # per key, whole recording
        self._unannounced: collections.Counter[str] = collections.Counter()
        self._announce_due = 0.0
        self._own_events: set[bytes] = set()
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

    @property
    def paths(self) -> list[Path]:
        """The files written so far (one unless splitting)."""
        return list(self.log.paths)

    def describe_output(self) -> str:
        """Where the recording went, for a one-line report: the file, or `N files FIRST ... LAST`."""
        paths = self.log.paths
        return str(paths[0]) if len(paths) == 1 else f"{len(paths)} files {paths[0]} ... {paths[-1].name}"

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
            DECODERS[kind](payload)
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

    def _announce(self) -> None:
        now = time.monotonic()
        if self._unannounced and now >= self._announce_due:
            self._announce_due = now + 1.0
            event = self._unrecorded_event()
            # Into the log directly (exact, even if the bus closes now), and on the bus for the
            # world and monitors; the copy that comes back from the bus is not recorded again.
            self.log.write(self.keys.events, event, steady_time_ns())
            self._own_events.add(event)
            try:
                self._events_pub.put(event)
            except Exception:
                pass

    def _write(self, key: str, payload: bytes, log_time_ns: int) -> None:
        if key == self.keys.events and payload in self._own_events:
            self._own_events.discard(payload)
            return
        admitted = self._admit(key, payload, log_time_ns)
        if self._unannounced:
            self._announce()
        if not admitted:
            return
        self.log.write(key, payload, log_time_ns)
        if self.scene is not None:
            scene = self.scene.observe(key, payload, log_time_ns)
            if scene is not None:
                self.log.write_scene(scene[0], log_time_ns, scene[1])

    def _drain(self) -> None:
        interval = self._flush_interval_s
        flush_due: float | None = None  # when the oldest message not yet on disk must be flushed
        try:
            while True:
                timeout = None if flush_due is None else max(0.0, flush_due - time.monotonic())
                try:
                    item = self._queue.get(timeout=timeout)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    batch, log_time_ns = item
                    write = self._write
                    for key, payload in batch:
                        write(key, payload, log_time_ns)
                    if flush_due is None:
                        flush_due = time.monotonic() + interval
                if flush_due is not None and time.monotonic() >= flush_due:
                    self.log.flush()
                    self.flushes += 1
                    flush_due = None
        except BaseException as exc:  # a disk error must surface, not vanish in a thread
            self.error = exc

    def close(self) -> dict[str, int]:
        """Stop after everything already received is written; returns counts per topic."""
        self._queue.put(_STOP)
        self._thread.join()
        if self._unannounced and self.error is None:  # the bus is closed by now: into the log directly
            self.log.write(self.keys.events, self._unrecorded_event(), steady_time_ns())
        self.log.close()
        return dict(self.log.counts)
