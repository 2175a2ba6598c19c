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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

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


def recover(src: str | Path | Sequence[str | Path], dst: str | Path, *, quiet: bool = True) -> dict:
    """Rewrite every complete record of `src` (complete or truncated) into a new complete,
    indexed MCAP file `dst`. Returns counts: messages, channels, schemas, metadata,
    attachments, per-topic messages, whether the source was truncated (no footer reached)
    and, if the scan stopped early, why.

    `src` may name several files of one run (a split recording's name, a directory, files: see
    `zenform.logs.multi.resolve_logs`): they are rewritten, in order, into the one file `dst`,
    with the schemas and channels they share registered once. A bar of the bytes read is drawn
    on a terminal unless `quiet`."""
    from mcap.writer import CompressionType, Writer

    from ..progress import bar
    from .multi import resolve_logs

    sources = resolve_logs([src] if isinstance(src, (str, Path)) else list(src))
    dst = Path(dst)
    for one in sources:
        _check_source(one)
        if _same_file(one, dst):
            raise _log_error(f"{dst}: is the source file; give another output path (the source is never overwritten)")
    if dst.is_dir():
        raise _log_error(f"{dst}: is a directory")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.recovering")
    state = _Rewrite()

    try:
        with open(tmp, "wb") as out, bar("recover", sum(p.stat().st_size for p in sources), unit="bytes",
                                          quiet=quiet) as shown:
            def start(profile: str = "") -> Writer:
                w = Writer(out, chunk_size=1024 * 1024, compression=CompressionType.ZSTD, enable_data_crcs=True)
                w.start(profile=profile, library="zenform recover")
                return w

            for one in sources:
                state.copy(one, start, shown)
            if state.writer is None:
                state.writer = start()
            state.writer.finish()
        os.replace(tmp, dst)
    except OSError as exc:
        raise _log_error(f"{dst}: cannot write ({exc.strerror or exc})") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    label = str(sources[0]) if len(sources) == 1 else " + ".join(map(str, sources))
    return {"source": label, "output": str(dst), "messages": state.messages, "channels": len(state.channels),
            "schemas": len(state.schemas), "metadata": state.metadata, "attachments": state.attachments,
            "truncated": state.truncated, "stopped_at": state.stopped,
            "profile": state.header.profile if state.header else None, "topics": state.per_topic,
            "files": len(sources)}


class _Rewrite:
    """What `recover` has written so far, over one or several source files."""

    def __init__(self) -> None:
        self.writer: Any = None
        self.header: Any = None
        self.schemas: dict[tuple, int] = {}  # (name, encoding, data) -> id in the output
        self.channels: dict[tuple, int] = {}  # (topic, encoding, schema id, metadata) -> id in the output
        self.per_topic: dict[str, int] = {}
        self.messages = self.metadata = self.attachments = 0
        self.truncated = False
        self.stopped: str | None = None
        self._metadata_seen: set[tuple] = set()

    def copy(self, src: Path, start, shown) -> None:
        """Every complete record of `src`, up to its end or its first torn or corrupt one."""
        from mcap.records import (
            Attachment,
            Channel,
            DataEnd,
            Footer,
            Header,
            Message,
            Metadata,
            Schema,
        )
        from mcap.stream_reader import StreamReader

        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        topics: dict[int, str] = {}
        reached_footer = False
        in_data = True
        read = 0
        with open(src, "rb") as f:
            records = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30).records
            n = 0
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                except Exception as exc:  # torn tail (EndOfFile), bad CRC, garbage: keep what came before
                    self.stopped = f"{type(exc).__name__}: {exc}".strip().rstrip(":")
                    break
                n += 1
                if n % 256 == 0:
                    pos = f.tell()
                    shown.advance(pos - read)
                    read = pos
                if isinstance(record, Footer):
                    reached_footer = True
                    continue
                if not in_data:
                    continue  # the summary section repeats what the data section already gave
                if isinstance(record, Header):
                    self.header = self.header or record
                    if self.writer is None:
                        self.writer = start(record.profile)
                    continue
                if self.writer is None:
                    self.writer = start()
                writer = self.writer
                if isinstance(record, DataEnd):
                    in_data = False
                elif isinstance(record, Schema):
                    if record.id not in schema_ids:
                        skey = (record.name, record.encoding, bytes(record.data))
                        if skey not in self.schemas:
                            self.schemas[skey] = writer.register_schema(record.name, record.encoding, record.data)
                        schema_ids[record.id] = self.schemas[skey]
                elif isinstance(record, Channel):
                    if record.id not in channel_ids:
                        sid = schema_ids.get(record.schema_id, 0) if record.schema_id else 0
                        ckey = (record.topic, record.message_encoding, sid, tuple(sorted(record.metadata.items())))
                        if ckey not in self.channels:
                            self.channels[ckey] = writer.register_channel(
                                record.topic, record.message_encoding, sid, dict(record.metadata))
                        channel_ids[record.id] = self.channels[ckey]
                        topics[record.id] = record.topic
                elif isinstance(record, Message):
                    cid = channel_ids.get(record.channel_id)
                    if cid is None:
                        continue  # a message whose channel record was lost: nothing can decode it
                    writer.add_message(cid, log_time=record.log_time, data=record.data,
                                       publish_time=record.publish_time, sequence=record.sequence)
                    self.messages += 1
                    topic = topics[record.channel_id]
                    self.per_topic[topic] = self.per_topic.get(topic, 0) + 1
                elif isinstance(record, Metadata):
                    mkey = (record.name, tuple(sorted(record.metadata.items())))
                    if mkey not in self._metadata_seen:  # the parts of a split recording repeat some
                        self._metadata_seen.add(mkey)
                        writer.add_metadata(record.name, dict(record.metadata))
                        self.metadata += 1
                elif isinstance(record, Attachment):
                    writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                          record.data)
                    self.attachments += 1
            shown.advance(src.stat().st_size - read)
        self.truncated = self.truncated or not reached_footer


def cmd_recover(args: argparse.Namespace) -> int:
    """`zenform recover LOG -o FIXED`: rewrite the log and print what was recovered in one line."""
    result = recover(args.log, args.output, quiet=args.quiet)
    state = "truncated" if result["truncated"] else "complete"
    channels = f"{result['channels']} channel{'' if result['channels'] == 1 else 's'}"
    files = f" ({result['files']} files)" if result["files"] > 1 else ""
    print(f"recovered {result['messages']} messages on {channels} from {' + '.join(args.log)}{files} "
          f"({state}) to {args.output}")
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Adds `zenform recover LOG -o FIXED` to the `zenform` verbs."""
    p = subparsers.add_parser("recover", help="rewrite a crashed (truncated) log as a complete, indexed MCAP file")
    p.add_argument("log", nargs="+", help="an MCAP file, e.g. what a killed recorder left; or a split recording's "
                   "name (runs/run.mcap for run_0.mcap, ...), a directory, or several files of one run: "
                   "rewritten into one file")
    p.add_argument("--output", "-o", required=True, type=output_file, metavar="FIXED", help="the recovered file (not the source)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar (one is drawn only when stderr is a terminal)")
    p.set_defaults(func=cmd_recover)
    return p
