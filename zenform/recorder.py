"""The recorder: every message under `<ns>/**`, payload bytes unchanged, into one MCAP file.

The Zenoh callback only enqueues (key, bytes, receive time); a writer thread does
the MCAP work off the bus's critical path and flushes at least every
`flush_interval_s`, so a SIGKILL loses at most that much.
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from protocol import Keys, peek_time_ns
from protocol.bus import Bus
from protocol.keys import message_type_of_topic
from protocol.mcap_schemas import MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING, schema_for

_STOP = object()


class McapLog:
    """An MCAP writer that registers a schema per message type and a channel per key."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, chunk_size=512 * 1024, compression=CompressionType.ZSTD,
                              enable_data_crcs=True)
        self._writer.start(profile=PROFILE, library="zenform")
        if metadata:
            self._writer.add_metadata("zenform", metadata)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.counts: dict[str, int] = {}

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name, data = schema_for(message_type_of_topic(topic))
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._schemas[name] = self._writer.register_schema(name, SCHEMA_ENCODING, data)
            cid = self._channels[topic] = self._writer.register_channel(topic, MESSAGE_ENCODING, sid)
            self._sequence[cid] = 0
        return cid

    def write(self, topic: str, payload: bytes, log_time_ns: int) -> None:
        cid = self._channel(topic)
        publish = peek_time_ns(payload)
        seq = self._sequence[cid] = self._sequence[cid] + 1
        self._writer.add_message(cid, log_time=log_time_ns, data=payload,
                                 publish_time=log_time_ns if publish is None else publish, sequence=seq)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


class Recorder:
    """Subscribes to the whole namespace and writes it to MCAP from a thread of its own."""

    def __init__(self, bus: Bus, keys: Keys, path: str | Path, flush_interval_s: float = 0.5) -> None:
        self.log = McapLog(path, {"swarm": keys.swarm, "started_unix_ns": str(time.time_ns())})
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._flush_interval_s = flush_interval_s
        self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
        self._thread.start()
        self.error: BaseException | None = None
        put = self._queue.put
        bus.subscribe(keys.all, lambda key, payload: put((key, payload, time.time_ns())))
        bus.declare_token(keys.alive_recorder)

    def _drain(self) -> None:
        last_flush = time.monotonic()
        try:
            while True:
                try:
                    item = self._queue.get(timeout=self._flush_interval_s)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    self.log.write(*item)
                now = time.monotonic()
                if now - last_flush >= self._flush_interval_s:
                    self.log.flush()
                    last_flush = now
        except BaseException as exc:  # a disk error must surface, not vanish in a thread
            self.error = exc

    def close(self) -> dict[str, int]:
        """Stop after everything already received is written; returns counts per topic."""
        self._queue.put(_STOP)
        self._thread.join()
        self.log.close()
        return dict(self.log.counts)
