"""An MCAP file checked, record by record, against what the MCAP spec (https://mcap.dev/spec)
requires of a complete, indexed file: `check_mcap(path)` returns the problems found (empty: none).

It reads the file with the `mcap` package's `StreamReader` (chunks whole, every CRC it knows
validated), notes where each record starts, decompresses every chunk (its CRC checked) and
then checks that the summary describes the data section exactly:

- leading and trailing magic; the Header first, the Footer last; a DataEnd between the sections
- the Statistics record: present once, its counts (messages, per channel, chunks, schemas,
  channels, metadata, attachments) and its message start and end times those of the file
- every chunk has one Chunk Index, whose offset, length, compression, sizes and times are the
  chunk's; it names a Message Index for each channel with messages in the chunk (and no other),
  at the offset of a Message Index record of that channel right after the chunk, and its
  message_index_length spans them; each Message Index lists exactly the chunk's messages on its
  channel, by their log time and their offset in the decompressed chunk
- the summary repeats every schema and channel of the data section unchanged
- Metadata and Attachment Index records point at their records
- a Summary Offset record for each group of records in the summary, pointing at exactly it
- the Footer's summary_start and summary_offset_start, and the summary CRC
"""

from __future__ import annotations

import io
import zlib
from collections import Counter, defaultdict
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LENGTH = 1 + 8 + 8 + 8 + 4  # opcode, record length, summary_start, summary_offset_start, crc


def has_footer(path: Path) -> bool:
    """Is the file meant to be complete: both magics there (a truncated file, e.g. a killed
    recorder's, is not: tests that make those check them themselves)?"""
    try:
        size = path.stat().st_size
        if size < 2 * len(MAGIC) + _FOOTER_LENGTH:
            return False
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
            f.seek(size - len(MAGIC))
            return head == MAGIC and f.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def _chunk_records(chunk) -> list[tuple[int, int, object]]:
    """The records inside a chunk: (offset in the decompressed data, opcode, record), CRC checked."""
    from mcap.opcode import Opcode
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import get_chunk_data_stream

    stream, length = get_chunk_data_stream(chunk, validate_crc=True)
    if length != chunk.uncompressed_size:
        raise ValueError(f"chunk decompresses to {length} bytes, its record says {chunk.uncompressed_size}")
    out = []
    while stream.count < length:
        at = stream.count
        opcode = stream.read1()
        size = stream.read8()
        start = stream.count
        if opcode == Opcode.MESSAGE:
            record: object = Message.read(stream, size)
        elif opcode == Opcode.CHANNEL:
            record = Channel.read(stream)
        elif opcode == Opcode.SCHEMA:
            record = Schema.read(stream)
        else:
            record = None
        rest = size - (stream.count - start)
        if rest < 0:
            raise ValueError(f"record at {at} in a chunk overruns its length")
        if rest:
            stream.read(rest)
        out.append((at, opcode, record))
    return out


def check_mcap(path: str | Path) -> list[str]:  # noqa: C901 - one pass over the spec's rules
    """What in the file at `path` breaks the MCAP spec's rules for a complete, indexed file."""
    from mcap.opcode import Opcode
    from mcap.records import (
        Attachment,
        Channel,
        Chunk,
        DataEnd,
        Footer,
        Header,
        Message,
        MessageIndex,
        Metadata,
        Schema,
    )
    from mcap.stream_reader import StreamReader

    data = Path(path).read_bytes()
    problems: list[str] = []

    def bad(text: str) -> None:
        if len(problems) < 20:
            problems.append(text)

    if not data.startswith(MAGIC) or not data.endswith(MAGIC):
        return ["no MCAP magic at its start or end"]
    f = io.BytesIO(data)
    reader = StreamReader(f, emit_chunks=True, validate_crcs=True, record_size_limit=None)
    records: list[tuple[int, int, object]] = []  # (start, end, record)
    try:
        for record in reader.records:
            end = f.tell()
            records.append((-1, end, record))
    except Exception as exc:  # noqa: BLE001 - a bad CRC, a torn record: the file is not valid
        return [f"cannot read it record by record: {type(exc).__name__}: {exc}"]
    # record starts: each record begins where the one before ended (the first after the magic)
    starts = [len(MAGIC)] + [end for _, end, _ in records[:-1]]
    records = [(s, e, r) for s, (_, e, r) in zip(starts, records, strict=True)]
    if not records or not isinstance(records[0][2], Header):
        bad("the first record is not a Header")
    footer_at, footer_end, footer = records[-1]
    if not isinstance(footer, Footer) or footer_end != len(data) - len(MAGIC):
        return problems + ["the last record is not a Footer followed by the magic"]
    data_end = [i for i, (_, _, r) in enumerate(records) if isinstance(r, DataEnd)]
    if len(data_end) != 1:
        return problems + [f"{len(data_end)} DataEnd records, not 1"]
    split = data_end[0]
    data_section, summary = records[:split], records[split + 1:-1]
    at_offset = {start: (end, r) for start, end, r in records}

    # --- the data section ---
    schemas: dict[int, object] = {}
    channels: dict[int, object] = {}
    chunks: list[tuple[int, int, object, list]] = []  # start, end, chunk, its messages [(offset, message)]
    messages: list = []
    metadata: list[tuple[int, int, object]] = []
    attachments: list[tuple[int, int, object]] = []
    message_indexes: dict[int, tuple[int, object]] = {}  # start -> (end, record)

    def note(record) -> None:
        table = schemas if isinstance(record, Schema) else channels
        old = table.get(record.id)
        if old is not None and old != record:
            bad(f"{type(record).__name__} id {record.id} registered twice, differently")
        table[record.id] = record

    for start, end, record in data_section:
        if isinstance(record, (Schema, Channel)):
            note(record)
        elif isinstance(record, Message):
            messages.append(record)
        elif isinstance(record, Chunk):
            try:
                inner = _chunk_records(record)
            except Exception as exc:  # noqa: BLE001
                bad(f"chunk at {start}: {type(exc).__name__}: {exc}")
                continue
            in_chunk = []
            for offset, _opcode, r in inner:
                if isinstance(r, (Schema, Channel)):
                    note(r)
                elif isinstance(r, Message):
                    in_chunk.append((offset, r))
                    messages.append(r)
            chunks.append((start, end, record, in_chunk))
            if in_chunk:
                times = [m.log_time for _, m in in_chunk]
                if (record.message_start_time, record.message_end_time) != (min(times), max(times)):
                    bad(f"chunk at {start}: its times are not those of its messages")
        elif isinstance(record, MessageIndex):
            message_indexes[start] = (end, record)
        elif isinstance(record, Metadata):
            metadata.append((start, end, record))
        elif isinstance(record, Attachment):
            attachments.append((start, end, record))
    for m in messages:
        if m.channel_id not in channels:
            bad(f"a message on channel {m.channel_id}, which no Channel record registers")
            break
    for c in channels.values():
        if c.schema_id != 0 and c.schema_id not in schemas:
            bad(f"channel {c.id} ({c.topic}) names schema {c.schema_id}, which no Schema record registers")

    # --- the summary section ---
    groups: dict[int, list[tuple[int, int, object]]] = defaultdict(list)
    for start, end, record in summary:
        opcode = _opcode_of(record)
        groups[opcode].append((start, end, record))
    summary_offsets = [r for _, _, r in groups.get(Opcode.SUMMARY_OFFSET, [])]

    stats = [r for _, _, r in groups.get(Opcode.STATISTICS, [])]
    if len(stats) != 1:
        bad(f"{len(stats)} Statistics records in the summary, not 1")
    else:
        s = stats[0]
        per_channel = Counter(m.channel_id for m in messages)
        times = [m.log_time for m in messages]
        expected = {
            "message_count": len(messages), "chunk_count": len(chunks), "schema_count": len(schemas),
            "channel_count": len(channels), "metadata_count": len(metadata),
            "attachment_count": len(attachments),
            "message_start_time": min(times) if times else 0, "message_end_time": max(times) if times else 0,
        }
        for name, value in expected.items():
            if getattr(s, name) != value:
                bad(f"Statistics.{name} is {getattr(s, name)}, the file holds {value}")
        counted = {k: v for k, v in s.channel_message_counts.items() if v}
        if counted != dict(per_channel):
            bad(f"Statistics.channel_message_counts {counted} are not the messages per channel {dict(per_channel)}")

    for record in [r for _, _, r in groups.get(Opcode.SCHEMA, [])]:
        if schemas.get(record.id) != record:
            bad(f"the summary's schema {record.id} is not the data section's")
    for record in [r for _, _, r in groups.get(Opcode.CHANNEL, [])]:
        if channels.get(record.id) != record:
            bad(f"the summary's channel {record.id} is not the data section's")

    # chunk indexes: one per chunk, pointing at it; message indexes for its channels
    chunk_indexes = [r for _, _, r in groups.get(Opcode.CHUNK_INDEX, [])]
    by_start = {ci.chunk_start_offset: ci for ci in chunk_indexes}
    if len(by_start) != len(chunk_indexes):
        bad("two Chunk Index records point at the same offset")
    used_message_indexes: set[int] = set()
    for start, end, chunk, in_chunk in chunks:
        ci = by_start.pop(start, None)
        if ci is None:
            bad(f"the chunk at {start} has no Chunk Index")
            continue
        if ci.chunk_length != end - start:
            bad(f"chunk index for {start}: chunk_length {ci.chunk_length}, the record is {end - start} bytes")
        if (ci.compression, ci.compressed_size, ci.uncompressed_size) != (
                chunk.compression, len(chunk.data), chunk.uncompressed_size):
            bad(f"chunk index for {start}: compression or sizes are not the chunk's")
        if (ci.message_start_time, ci.message_end_time) != (chunk.message_start_time, chunk.message_end_time):
            bad(f"chunk index for {start}: times are not the chunk's")
        wanted: dict[int, list[tuple[int, int]]] = defaultdict(list)
        for offset, m in in_chunk:
            wanted[m.channel_id].append((m.log_time, offset))
        if set(ci.message_index_offsets) != set(wanted):
            bad(f"chunk index for {start}: message indexes for channels {sorted(ci.message_index_offsets)}, "
                f"the chunk has messages on {sorted(wanted)}")
        span_end = end
        for cid, offset in ci.message_index_offsets.items():
            found = message_indexes.get(offset)
            if found is None:
                bad(f"chunk index for {start}: channel {cid}'s message index offset {offset} is no Message Index record")
                continue
            mi_end, mi = found
            used_message_indexes.add(offset)
            span_end = max(span_end, mi_end)
            if mi.channel_id != cid:
                bad(f"message index at {offset} is for channel {mi.channel_id}, its chunk index says {cid}")
            if sorted(mi.records) != sorted(wanted.get(cid, [])):
                bad(f"message index at {offset} (channel {cid}): its entries are not the chunk's messages")
        if ci.message_index_offsets and min(ci.message_index_offsets.values()) != end:
            bad(f"chunk at {start}: its message indexes do not follow it")
        if ci.message_index_length != span_end - end:
            bad(f"chunk index for {start}: message_index_length {ci.message_index_length}, "
                f"its message indexes span {span_end - end} bytes")
    if by_start:
        bad(f"Chunk Index records point at no chunk: offsets {sorted(by_start)[:5]}")
    for offset in sorted(set(message_indexes) - used_message_indexes):
        bad(f"the Message Index at {offset} is named by no Chunk Index")
        break

    for index in [r for _, _, r in groups.get(Opcode.METADATA_INDEX, [])]:
        hit = at_offset.get(index.offset)
        if hit is None or not isinstance(hit[1], Metadata) or hit[1].name != index.name or \
                hit[0] - index.offset != index.length:
            bad(f"metadata index {index.name!r} does not point at its Metadata record")
    if groups.get(Opcode.METADATA_INDEX) is not None and len(groups[Opcode.METADATA_INDEX]) != len(metadata):
        bad(f"{len(groups[Opcode.METADATA_INDEX])} metadata indexes for {len(metadata)} Metadata records")
    for index in [r for _, _, r in groups.get(Opcode.ATTACHMENT_INDEX, [])]:
        hit = at_offset.get(index.offset)
        if hit is None or not isinstance(hit[1], Attachment) or hit[1].name != index.name or \
                hit[0] - index.offset != index.length:
            bad(f"attachment index {index.name!r} does not point at its Attachment record")

    # summary offsets: one per group, covering exactly it
    covered = {so.group_opcode: so for so in summary_offsets}
    for opcode, members in groups.items():
        if opcode == Opcode.SUMMARY_OFFSET:
            continue
        so = covered.pop(opcode, None)
        if so is None:
            bad(f"no Summary Offset for the summary's group of opcode {opcode:#x}")
            continue
        first, last = members[0][0], members[-1][1]
        if (so.group_start, so.group_length) != (first, last - first):
            bad(f"Summary Offset for opcode {opcode:#x}: {so.group_start}+{so.group_length}, "
                f"the group is at {first}+{last - first}")
        contiguous = all(a[1] == b[0] for a, b in zip(members, members[1:], strict=False))
        if not contiguous:
            bad(f"the summary's records of opcode {opcode:#x} are not one group")
    for opcode, so in covered.items():
        if so.group_length != 0:
            bad(f"a Summary Offset for opcode {opcode:#x}, which the summary does not hold")

    # footer
    summary_start = summary[0][0] if summary else 0
    if footer.summary_start != summary_start:
        bad(f"Footer.summary_start {footer.summary_start}, the summary starts at {summary_start}")
    so_records = groups.get(Opcode.SUMMARY_OFFSET, [])
    so_start = so_records[0][0] if so_records else 0
    if footer.summary_offset_start != so_start:
        bad(f"Footer.summary_offset_start {footer.summary_offset_start}, the summary offsets start at {so_start}")
    if so_records and so_records[-1][1] != footer_at:
        bad("the Summary Offset records are not last before the Footer")
    if footer.summary_crc != 0 and summary_start:
        crc = zlib.crc32(data[summary_start:footer_at + 1 + 8 + 8 + 8])
        if crc != footer.summary_crc:
            bad(f"summary CRC {crc}, the Footer says {footer.summary_crc}")
    return problems


def _opcode_of(record) -> int:
    from mcap.opcode import Opcode
    from mcap.records import (
        AttachmentIndex,
        Channel,
        ChunkIndex,
        MetadataIndex,
        Schema,
        Statistics,
        SummaryOffset,
    )

    for cls, opcode in ((Schema, Opcode.SCHEMA), (Channel, Opcode.CHANNEL), (Statistics, Opcode.STATISTICS),
                        (ChunkIndex, Opcode.CHUNK_INDEX), (AttachmentIndex, Opcode.ATTACHMENT_INDEX),
                        (MetadataIndex, Opcode.METADATA_INDEX), (SummaryOffset, Opcode.SUMMARY_OFFSET)):
        if isinstance(record, cls):
            return int(opcode)
    return -1


_checked: dict[tuple[str, int, int], list[str]] = {}
_exempt: set[Path] = set()


def exempt(root: Path) -> None:
    """Never check the files under `root` (a test's tmp_path that holds broken files on purpose)."""
    _exempt.add(root.resolve())


def check_files_under(root: Path) -> list[str]:
    """Every complete MCAP file (`has_footer`) under `root` not checked yet in this session (a file
    rewritten since counts as new) checked: one line per problem, naming the file."""
    out: list[str] = []
    if not root.is_dir():
        return out
    for path in sorted(root.rglob("*.mcap")):
        try:
            st = path.stat()
        except OSError:
            continue
        if not path.is_file() or not has_footer(path) or any(e in path.resolve().parents for e in _exempt):
            continue
        key = (str(path), st.st_size, st.st_mtime_ns)
        if key not in _checked:  # (a file already checked, and any problem reported then: not again)
            _checked[key] = check_mcap(path)
            out += [f"{path}: {p}" for p in _checked[key]]
    return out


__all__ = ["check_mcap", "check_files_under", "exempt", "has_footer"]
