"""The recording's files: `McapLog` writes bus messages into MCAP, one schema per message
type and one channel per key, optionally split into several complete files (`split_size`,
`split_duration_s`), and on an OS error (a full disk, a read-only filesystem, a vanished
directory) cuts the file back to its last complete record instead of raising.

It writes through `chunkwriter.ChunkWriter`, which gives the bytes the `mcap` package's `Writer`
gives (every index the spec has, the message indexes too, which Foxglove's TypeScript reader
needs) with its message path framed in bulk. `zenform.logs.recorder`
feeds it from the bus; see there for the file naming of a split recording.
"""

from __future__ import annotations

import collections
import errno
import functools
import math
import os
import re
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, cast

from protocol import peek_time_ns
from protocol.errors import BadInput
from protocol.keys import message_type_of_topic
from protocol.mcap_schemas import MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING, schema_for

from .foxglove import (
    SCENE_MESSAGE_ENCODING,
    SCENE_SCHEMA_ENCODING,
    SCENE_SCHEMA_NAME,
    SCENE_TOPIC,
    scene_schema_bytes,
)
from .record_args import MIN_SPLIT_SIZE

_MAGIC = b"\x89MCAP0\r\n"
DEFAULT_CHUNK_SIZE = 512 * 1024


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


def free_path(path: str | Path, split: bool = False) -> Path:
    """`path`, or if it (or, for a split recording, any of its parts) holds a recording already,
    the first free `<stem>.restart-<k><suffix>` beside it: where a recorder that was restarted
    writes without destroying what the one before it wrote (`zenform record --keep-existing`).
    The log verbs read the files of one run together (`zenform info DIR`)."""
    path = Path(path)
    suffix = path.suffix or ".mcap"

    def taken(p: Path) -> bool:
        return p.exists() or (split and split_path(p, 0).exists())

    k, candidate = 0, path
    while taken(candidate):
        k += 1
        candidate = path.with_name(f"{path.stem}.restart-{k}{suffix}")
    return candidate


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


def failure_reason(exc: OSError) -> str:
    """What an OS error means for a recording, in the words `recorder_failed` uses."""
    code = exc.errno
    if code in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return "disk full"
    if code in (errno.EROFS, errno.EACCES, errno.EPERM):
        return "read-only"
    if code in (errno.ENOENT, errno.ENOTDIR, errno.ESTALE):
        return "log directory gone"
    if code == errno.EIO:
        return "I/O error"
    return exc.strerror or type(exc).__name__


class _RecordFile:
    """The recorder's output stream: unbuffered, each `write` all of its bytes or an OSError.

    The writer (`ChunkWriter`, as mcap's `Writer`) hands each `write` one or more whole records,
    so every offset between two writes is a record boundary: `McapLog` notes one after each operation that
    succeeded and cuts the file back to it when a write fails (a torn record would stop
    every reader there anyway; this also gives back the space a failed write took)."""

    def __init__(self, path: Path) -> None:
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        self.pos = 0
        self.closed = False

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data).cast("B")
        total = len(view)
        while view:
            n = os.write(self.fd, view)
            self.pos += n
            view = view[n:]
        return total

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass

    def cut(self, offset: int) -> bool:
        """Truncate the file to `offset` (a record boundary); False if the filesystem refuses."""
        try:
            os.ftruncate(self.fd, offset)
            self.pos = offset
            os.lseek(self.fd, offset, os.SEEK_SET)
            return True
        except OSError:
            return False

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                os.close(self.fd)
            except OSError:
                pass


@dataclass(frozen=True)
class LogFailure:
    """Why a recording stopped writing: when, the file, the reason and what the files keep."""

    reason: str  # "disk full", "log directory gone", "read-only", ... (see failure_reason)
    error: str  # the OS's words, e.g. "[Errno 28] No space left on device"
    path: Path  # the file being written when it happened
    written: int  # messages the recording's files hold
    at_unix_ns: int
    kept: str  # what became of the file: "cut to its last complete record", "finished", ...

    def line(self) -> str:
        """The failure as one line (what the recorder prints, and what `zenform record` exits with)."""
        return (f"{self.path}: {self.reason} ({self.error}); recording stopped after {self.written} messages, "
                f"file {self.kept}")


class McapLog:
    """An MCAP writer that registers a schema per message type and a channel per key, and
    splits the recording into several complete files when asked to.

    A write that fails with an OS error (disk full, read-only, ...) does not raise: the
    log records a `LogFailure` in `failure`, cuts the file back to its last complete
    record, and from then on only counts what it is given (`unwritten`, per topic)."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, *,
                 split_size: int | None = None, split_duration_s: float | None = None) -> None:
        if split_size is not None and split_size < MIN_SPLIT_SIZE:
            raise ValueError(f"split_size must be >= {MIN_SPLIT_SIZE} bytes, got {split_size}")
        if split_duration_s is not None and not (split_duration_s > 0 and math.isfinite(split_duration_s)):
            raise ValueError(f"split_duration_s must be a finite number > 0, got {split_duration_s}")
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BadInput(f"{self.path}: cannot create its directory ({exc.strerror or exc})") from None
        self.split_size = split_size
        self.split_duration_ns = None if split_duration_s is None else int(split_duration_s * 1e9)
        self.splitting = split_size is not None or split_duration_s is not None
        self._chunk_size = DEFAULT_CHUNK_SIZE if split_size is None else max(
            4096, min(DEFAULT_CHUNK_SIZE, split_size // 4))
        self._metadata = dict(metadata or {})
        self._metadata.setdefault("recording_id", uuid.uuid4().hex)
        self._extra_metadata: dict[str, dict[str, str]] = {}  # added later, repeated in every split
        if self.splitting:
            _remove_stale_splits(self.path)
        self.paths: list[Path] = []
        self._sequence: dict[str, int] = {}  # per topic, across files
        self.counts: dict[str, int] = {}
        self.added = 0  # messages handed to the writer, every file
        self.in_files = 0  # of those, how many are in complete records on disk
        self.failure: LogFailure | None = None
        self.unwritten: collections.Counter[str] = collections.Counter()  # per topic, after a failure
        self._rotate_pending = False
        self._file: _RecordFile | None = None
        self._open_chunk: collections.Counter[str] = collections.Counter()
        self._guard(self._open_file)
        if self.failure is not None:  # not even a file: that is bad output, refused like one
            raise BadInput(f"{self.failure.path}: cannot write ({self.failure.reason}: {self.failure.error})")

    @property
    def recording_id(self) -> str:
        """This recording's id (the same in every split file's metadata)."""
        return self._metadata["recording_id"]

    # --- files ---

    def _open_file(self) -> None:
        # imported here, so that `zenform robot` (whose parser knows the record options) never loads mcap
        from .chunkwriter import ChunkWriter

        path = split_path(self.path, len(self.paths)) if self.splitting else self.path
        self._opening = path
        self._file = _RecordFile(path)
        self.paths.append(path)
        self._committed = 0  # the file's last record boundary after a successful operation
        # Per topic, the messages in the chunk the writer holds, not yet in the file: the writer
        # writes to the file only when it closes a chunk, so the file's size moving on says it did.
        self._open_chunk = collections.Counter()
        # Every index the spec has, message indexes too: Foxglove's reader (@mcap/core's
        # McapIndexedReader) refuses a chunk index without them. The writer holds every chunk's
        # index (with an offset per channel) until the summary: a long recording bounds that
        # memory by splitting (`split_size`), each file's summary then frees it.
        # The bytes of mcap's own Writer (zstd chunks, every index, CRCs), its message path framed in
        # bulk (chunkwriter). It hands the stream whole records only.
        self._writer = ChunkWriter(cast("IO[bytes]", self._file), chunk_size=self._chunk_size)
        self._writer.start(profile=PROFILE, library="zenform")
        metadata = dict(self._metadata)
        if self.splitting:
            metadata["split_index"] = str(len(self.paths) - 1)
        self._writer.add_metadata("zenform", metadata)
        for name, data in self._extra_metadata.items():
            self._writer.add_metadata(name, data)
        st = os.fstat(self._file.fd)
        self._identity = (st.st_dev, st.st_ino)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._first_log_ns: int | None = None
        self._rotate_pending = False

    def _finish_file(self) -> None:
        assert self._file is not None
        self._writer.finish()
        self._open_chunk.clear()
        self._file.close()

    def _rotate(self) -> None:
        self._finish_file()
        self._commit()
        self._open_file()

    @property
    def current_path(self) -> Path:
        """The file being written now (the last split)."""
        return self.paths[-1]

    def bytes_written(self) -> int:
        """Bytes of the current file handed to the stream so far (the open chunk excluded)."""
        return self._file.tell() if self._file is not None else 0

    # --- failures ---

    def _commit(self) -> None:
        """After an operation that succeeded: the stream is at a record boundary."""
        if self._file is not None and not self._file.closed:
            self._committed = self._file.tell()
            self.in_files = self.added - sum(self._open_chunk.values())
        else:
            self.in_files = self.added

    def _guard(self, operation: Callable[[], object]) -> bool:
        """Run a writing operation; on an OS error, fail the log (see `_fail`). True if it succeeded."""
        try:
            operation()
        except OSError as exc:
            self._fail(exc)
            return False
        self._commit()
        return True

    def _take_back_open_chunk(self) -> None:
        """The messages of the chunk that was never written (or is cut off): not in the file after all."""
        for topic, n in getattr(self, "_open_chunk", {}).items():
            self.counts[topic] -= n
            self.unwritten[topic] += n
            if self.counts[topic] <= 0:
                del self.counts[topic]
        self._open_chunk = collections.Counter()

    def _fail(self, exc: OSError, reason: str | None = None) -> None:
        file = self._file
        path = self.paths[-1] if self.paths else self.path
        kept = "not created"
        if file is not None and not file.closed:
            self._take_back_open_chunk()
            if file.cut(self._committed):
                kept = f"cut to its last complete record ({self._committed} bytes)"
            else:
                kept = "left as the filesystem has it"
            file.close()
            kept += "; zenform recover completes it"
        elif len(self.paths) > 1 or (file is not None and file.closed):
            kept = "not created; the earlier files are complete"
            path = getattr(self, "_opening", path)
        self.failure = LogFailure(reason or failure_reason(exc), str(exc), path, self.in_files, time.time_ns(),
                                  kept)

    def check_path(self) -> None:
        """Is the file still where it was written (its directory not removed, moved or unmounted)?
        If not, finish it where it now lives (the open descriptor still reaches it) and fail the log."""
        if self.failure is not None or self._file is None or self._file.closed:
            return
        path = self.paths[-1]
        try:
            st = os.stat(path)
            if (st.st_dev, st.st_ino) == self._identity:
                return
            gone = "log file replaced"
        except OSError:
            gone = "log directory gone" if not path.parent.is_dir() else "log file gone"
        error = "the path no longer leads to the file being written"
        try:
            linked = os.fstat(self._file.fd).st_nlink > 0
            self._finish_file()
            self.in_files = self.added
            kept = ("finished complete where it now is (moved away, or on a detached filesystem)" if linked
                    else "deleted (with its directory): nothing is kept")
            self.failure = LogFailure(gone, error, path, self.in_files if linked else 0, time.time_ns(), kept)
        except OSError as exc:
            self._fail(exc, gone)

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
        if self.failure is not None:
            self.unwritten[topic] += 1
            return
        handed = False
        try:
            if self.splitting:
                if self._rotate_pending or (
                        self.split_duration_ns is not None and self._first_log_ns is not None
                        and log_time_ns - self._first_log_ns >= self.split_duration_ns):
                    self._rotate()
                if self._first_log_ns is None:
                    self._first_log_ns = log_time_ns
            before = self._file.tell() if self._file is not None else 0
            cid = self._channel(topic, encoding, schema)
            if self._file is not None and self._file.tell() != before:  # a big schema closed the chunk
                self._open_chunk.clear()
                self._commit()
                before = self._file.tell()
            seq = self._sequence.get(topic, 0) + 1
            self.added += 1
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self._open_chunk[topic] += 1
            handed = True  # from here on the message is in the open chunk, even if writing that chunk fails
            self._writer.add_message(cid, log_time=log_time_ns, data=data, publish_time=publish_time_ns,
                                     sequence=seq)
        except OSError as exc:
            self._fail(exc)  # takes the open chunk's messages (this one too, if handed) back out of `counts`
            if not handed:
                self.unwritten[topic] += 1
            return
        self._sequence[topic] = seq
        if self._file is not None and self._file.tell() != before:  # the chunk went to the file: a new boundary
            self._open_chunk.clear()
            self._commit()
            self._check_size()

    def _check_size(self) -> None:
        if self.split_size is not None and self._file is not None and self._file.tell() >= self.split_size:
            self._rotate_pending = True  # the next message opens the next file: no empty file at close

    def write(self, topic: str, payload: bytes, log_time_ns: int) -> int:
        """Record one bus message (payload unchanged, msgpack); returns its publish time."""
        publish = peek_time_ns(payload)
        publish = log_time_ns if publish is None else publish
        self._add(topic, MESSAGE_ENCODING, lambda: _msgpack_schema(message_type_of_topic(topic)), payload,
                  log_time_ns, publish)
        return publish

    def write_view(self, topic: str, schema: tuple[str, str, bytes], data: bytes, log_time_ns: int,
                   publish_time_ns: int) -> None:
        """Record one Foxglove viewing message (`schema` = name, encoding, data: `protobuf` or `jsonschema`)."""
        encoding = "protobuf" if schema[1] == "protobuf" else "json"
        self._add(topic, encoding, lambda: schema, data, log_time_ns, publish_time_ns)

    def write_scene(self, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Record one Foxglove scene update on the scene topic."""
        self._add(SCENE_TOPIC, SCENE_MESSAGE_ENCODING, _scene_schema, data, log_time_ns, publish_time_ns)

    def metadata(self, name: str) -> dict[str, str] | None:
        """The metadata record `name` the current and later files carry (None if none yet)."""
        return self._extra_metadata.get(name)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record in the current file, repeated in every later split file."""
        self._extra_metadata[name] = dict(data)
        if self.failure is None:
            self._guard(lambda: self._writer.add_metadata(name, dict(data)))

    def flush(self) -> None:
        """Close the open chunk and write out everything buffered (no fsync), then see whether the file is due to split."""
        def flush() -> None:
            self._writer.flush()
            self._open_chunk.clear()

        if self.failure is None and self._guard(flush):
            self._check_size()

    def close(self, end_metadata: dict[str, str] | None = None) -> None:
        """Finish the current file (its open chunk, summary section and footer) and close it;
        `end_metadata` goes in first, as the `zenform_recorder_end` metadata record."""
        if self.failure is not None:
            return

        def finish() -> None:
            if end_metadata is not None:
                self._writer.add_metadata("zenform_recorder_end", end_metadata)
            self._finish_file()

        self._guard(finish)


@functools.cache
def _msgpack_schema(message_type: str | None) -> tuple[str, str, bytes]:
    name, data = schema_for(message_type)
    return name, SCHEMA_ENCODING, data


@functools.cache
def _scene_schema() -> tuple[str, str, bytes]:
    return SCENE_SCHEMA_NAME, SCENE_SCHEMA_ENCODING, scene_schema_bytes()
