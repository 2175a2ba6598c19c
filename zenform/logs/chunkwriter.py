"""The recorder's MCAP writer: the `mcap` package's `Writer`, byte for byte, with its message
path framed in bulk.

`mcap.writer.Writer.add_message` builds a `Message` record object and writes its five fields
through five `RecordBuilder` calls, each a `struct.pack` and a `BytesIO` write, then patches the
record's length; its chunk's message index is written the same way, two calls an entry. At the
recorder's rate (every message of the swarm: about 200 a round at 100 robots) that was most of
the recorder's own Python (docs/scaling.md). Here a message is one `struct.pack` of its 31-byte
head appended to the open chunk, and a chunk's message indexes one `struct.pack` each.

Everything else (header, schemas, channels, chunks, metadata and their indexes, statistics,
summary, footer, CRCs) is written with `mcap.records`, in the order and with the content the
`mcap` `Writer` gives them, for the options `McapLog` uses (zstd chunks, every index, repeated
schemas and channels, statistics, summary offsets, CRCs, the data section's CRC):
tests/zenform_tests/test_chunkwriter.py holds the two writers to the same bytes for any
sequence of calls. So every reader that opens the `mcap` package's files opens these.

Like `mcap`'s `Writer`, it hands its stream only whole records, and writes to it only when a
chunk closes, at a metadata record, and at the end (`McapLog` relies on both).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from typing import IO, Any

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
# A message record's head: opcode, record length, channel id, sequence, log time, publish time.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8  # the record length is these and the data
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, entries' length


def _zstd() -> Callable[[bytes], bytes]:
    import zstandard  # what mcap's Writer compresses with, the same call (its default level)

    return zstandard.compress


class ChunkWriter:
    """Writes an MCAP file to `stream` in zstd chunks of about `chunk_size` bytes (each closes
    once its records pass that size), as `mcap.writer.Writer(stream, chunk_size=chunk_size,
    compression=CompressionType.ZSTD, enable_data_crcs=True)` does, with the same methods for
    what the recorder writes: start, register_schema, register_channel, add_message,
    add_metadata, flush, finish."""

    def __init__(self, stream: IO[bytes] | Any, chunk_size: int) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._compress = _zstd()
        self._crc = 0  # the data section's CRC, over every byte written before the DataEnd record
        self._records = RecordBuilder()  # the records outside chunks, until they are written out
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        # The statistics over the closed chunks (every message is in one by the summary), taken
        # from each chunk as it closes rather than a message at a time.
        self._message_count = 0
        self._message_start = 0
        self._message_end = 0
        self._channel_counts: dict[int, int] = {}  # in the order of each channel's first message
        self._metadata_count = 0
        self._chunk_count = 0
        # The open chunk: its records, its message count and times, per channel its index entries
        # (log time, offset of the record in the chunk), in the order each channel's first came.
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_start = 0
        self._chunk_end = 0
        self._chunk_index: dict[int, list[int]] = {}  # channel -> [log time, offset, log time, offset, ...]

    # --- what goes out ---

    def _write_out(self) -> None:
        data = self._records.end()
        self._crc = zlib.crc32(data, self._crc)
        self._stream.write(data)

    def start(self, profile: str = "", library: str = "") -> None:
        """The magic and the header record."""
        self._stream.write(MAGIC)
        self._crc = zlib.crc32(MAGIC, self._crc)
        Header(profile, library).write(self._records)
        self._write_out()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A new schema (into the open chunk); its id."""
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas[schema.id] = schema
        self._into_chunk(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        """A new channel (into the open chunk); its id."""
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels[channel.id] = channel
        self._into_chunk(channel)
        return channel.id

    def _into_chunk(self, record: Schema | Channel) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self._chunk += builder.end()
        if len(self._chunk) > self._chunk_size:
            self._close_chunk()

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        """One message record into the open chunk (closed once past `chunk_size`). A field out of
        its range (struct.error) changes nothing."""
        head = _MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time,
                                  publish_time)
        chunk = self._chunk
        if self._chunk_messages == 0:
            self._chunk_start = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        entries = self._chunk_index.get(channel_id)
        if entries is None:
            entries = self._chunk_index[channel_id] = []
        entries += (log_time, len(chunk))
        self._chunk_messages += 1
        chunk += head
        chunk += data
        if len(chunk) > self._chunk_size:
            self._close_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record, written out at once (the open chunk stays open), and its index."""
        self._write_out()
        offset = self._stream.tell()
        self._metadata_count += 1
        Metadata(name=name, metadata=data).write(self._records)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=self._records.count, name=name))
        self._write_out()

    def _close_chunk(self) -> None:
        """The open chunk, compressed, and its message indexes, written out (nothing if it holds no message)."""
        if self._chunk_messages == 0:
            return
        self._chunk_count += 1
        if self._message_count == 0:
            self._message_start = self._chunk_start
        self._message_start = min(self._message_start, self._chunk_start)
        self._message_end = max(self._message_end, self._chunk_end)
        self._message_count += self._chunk_messages
        counts = self._channel_counts
        for channel_id, entries in self._chunk_index.items():
            counts[channel_id] = counts.get(channel_id, 0) + len(entries) // 2
        records = bytes(self._chunk)
        compressed = self._compress(records)
        chunk = Chunk(compression="zstd", data=compressed, message_start_time=self._chunk_start,
                      message_end_time=self._chunk_end, uncompressed_crc=zlib.crc32(records),
                      uncompressed_size=len(records))
        self._write_out()
        chunk_start = self._stream.tell()
        chunk.write(self._records)
        chunk_length = self._records.count
        self._write_out()
        index_start = self._stream.tell()
        offsets: dict[int, int] = {}
        parts: list[bytes] = []
        at = index_start
        for channel_id, entries in self._chunk_index.items():
            offsets[channel_id] = at
            size = 8 * len(entries)
            part = _MESSAGE_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + size, channel_id, size) + \
                struct.pack(f"<{len(entries)}Q", *entries)
            parts.append(part)
            at += len(part)
        index = b"".join(parts)
        self._crc = zlib.crc32(index, self._crc)
        self._stream.write(index)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_start, chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=len(index), compression=chunk.compression, compressed_size=len(compressed),
            uncompressed_size=chunk.uncompressed_size))
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0
        self._chunk_index = {}

    def flush(self) -> None:
        """Close the open chunk (if it holds a message), write out what is buffered, flush the stream."""
        self._close_chunk()
        self._write_out()
        flush = getattr(self._stream, "flush", None)
        if flush is not None:
            flush()

    def finish(self) -> None:
        """The open chunk, the DataEnd record, the summary section, the footer and the closing
        magic (the stream stays open)."""
        self._close_chunk()
        DataEnd(self._crc).write(self._records)
        self._write_out()
        start = self._stream.tell()
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list[Any]) -> None:
            at = summary.count
            for record in records:
                record.write(summary)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=start + at, group_length=summary.count - at))

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(Opcode.STATISTICS, [Statistics(
            message_count=self._message_count, schema_count=len(self._schemas), channel_count=len(self._channels),
            attachment_count=0, metadata_count=self._metadata_count, chunk_count=self._chunk_count,
            message_start_time=self._message_start, message_end_time=self._message_end,
            channel_message_counts=dict(self._channel_counts))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = start + summary.count
        for offset in offsets:
            offset.write(summary)
        data = summary.end()
        summary_crc = zlib.crc32(data)
        summary_crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, start if data else 0, offset_start),
                                 summary_crc)
        self._stream.write(data)
        Footer(summary_start=start if data else 0, summary_offset_start=offset_start,
               summary_crc=summary_crc).write(self._records)
        self._write_out()
        self._stream.write(MAGIC)


__all__ = ["ChunkWriter", "MAGIC"]
