"""`zenform recover LOG -o FIXED`: a crashed recording made whole again.

A recorder that was SIGKILLed (or lost its power or disk) leaves an MCAP file without
its summary and footer, and usually with a torn last record. Most tools refuse such a
file. `recover` reads it linearly, record by record (the `mcap` library's StreamReader,
which is what `NonSeekingReader.iter_messages(log_time_order=False)` runs on, so the
header, schemas, channels, metadata, attachments and messages come in file order),
validating chunk CRCs, until the end or the first incomplete or corrupt record. It
rewrites everything complete into a new file with the `mcap` Writer (zstd chunks,
chunk and message indexes, statistics, summary, data CRCs): the same schemas,
channels, metadata, and messages with their log times, publish times and sequence
numbers. The `mcap` Python library has no recover function of its own.

The output is written next to FIXED under a temporary name and renamed at the end,
so FIXED is either the whole recovered file or untouched; the source is never
written to (FIXED may not be the source).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..args import output_file


def _log_error(message: str) -> Exception:
    from .reader import LogError

    return LogError(message)


def _check_source(path: Path) -> None:
    from .reader import (
        check_file,  # imported late: the CLI registers this verb without loading mcap
    )

    check_file(path)


def _same_file(a: Path, b: Path) -> bool:
    if a.resolve() == b.resolve():
        return True
    try:
        return b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def recover(src: str | Path, dst: str | Path) -> dict:
    """Rewrite every complete record of `src` (complete or truncated) into a new complete,
    indexed MCAP file `dst`. Returns counts: messages, channels, schemas, metadata,
    attachments, per-topic messages, whether the source was truncated (no footer reached)
    and, if the scan stopped early, why."""
    from mcap.records import Attachment, Channel, DataEnd, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    src, dst = Path(src), Path(dst)
    _check_source(src)
    if _same_file(src, dst):
        raise _log_error(f"{dst}: is the source file; give another output path (the source is never overwritten)")
    if dst.is_dir():
        raise _log_error(f"{dst}: is a directory")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.recovering")

    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    topics: dict[int, str] = {}
    per_topic: dict[str, int] = {}
    counts = {"messages": 0, "metadata": 0, "attachments": 0}
    reached_footer = False
    in_data = True
    stopped: str | None = None
    header: Header | None = None
    writer: Writer | None = None

    def start(profile: str = "") -> Writer:
        w = Writer(out, chunk_size=1024 * 1024, compression=CompressionType.ZSTD, enable_data_crcs=True)
        w.start(profile=profile, library="zenform recover")
        return w

    try:
        with open(src, "rb") as f, open(tmp, "wb") as out:
            records = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30).records
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                except Exception as exc:  # torn tail (EndOfFile), bad CRC, garbage: keep what came before
                    stopped = f"{type(exc).__name__}: {exc}".strip().rstrip(":")
                    break
                if isinstance(record, Footer):
                    reached_footer = True
                    continue
                if not in_data:
                    continue  # the summary section repeats what the data section already gave
                if isinstance(record, Header):
                    header = record
                    if writer is None:
                        writer = start(record.profile)
                    continue
                if writer is None:
                    writer = start()
                if isinstance(record, DataEnd):
                    in_data = False
                elif isinstance(record, Schema):
                    if record.id not in schema_ids:
                        schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    if record.id not in channel_ids:
                        sid = schema_ids.get(record.schema_id, 0) if record.schema_id else 0
                        channel_ids[record.id] = writer.register_channel(
                            record.topic, record.message_encoding, sid, dict(record.metadata))
                        topics[record.id] = record.topic
                elif isinstance(record, Message):
                    cid = channel_ids.get(record.channel_id)
                    if cid is None:
                        continue  # a message whose channel record was lost: nothing can decode it
                    writer.add_message(cid, log_time=record.log_time, data=record.data,
                                       publish_time=record.publish_time, sequence=record.sequence)
                    counts["messages"] += 1
                    topic = topics[record.channel_id]
                    per_topic[topic] = per_topic.get(topic, 0) + 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                    counts["metadata"] += 1
                elif isinstance(record, Attachment):
                    writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                          record.data)
                    counts["attachments"] += 1
            if writer is None:
                writer = start()
            writer.finish()
        os.replace(tmp, dst)
    except OSError as exc:
        raise _log_error(f"{dst}: cannot write ({exc.strerror or exc})") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return {"source": str(src), "output": str(dst), "messages": counts["messages"], "channels": len(channel_ids),
            "schemas": len(schema_ids), "metadata": counts["metadata"], "attachments": counts["attachments"],
            "truncated": not reached_footer, "stopped_at": stopped, "profile": header.profile if header else None,
            "topics": per_topic}


def cmd_recover(args: argparse.Namespace) -> int:
    """`zenform recover LOG -o FIXED`: rewrite the log and print what was recovered in one line."""
    result = recover(args.log, args.output)
    state = "truncated" if result["truncated"] else "complete"
    channels = f"{result['channels']} channel{'' if result['channels'] == 1 else 's'}"
    print(f"recovered {result['messages']} messages on {channels} from {args.log} "
          f"({state}) to {args.output}")
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Adds `zenform recover LOG -o FIXED` to the `zenform` verbs."""
    p = subparsers.add_parser("recover", help="rewrite a crashed (truncated) log as a complete, indexed MCAP file")
    p.add_argument("log", help="an MCAP file, e.g. what a killed recorder left")
    p.add_argument("--output", "-o", required=True, type=output_file, metavar="FIXED", help="the recovered file (not the source)")
    p.set_defaults(func=cmd_recover)
    return p
