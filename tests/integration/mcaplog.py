"""Reading a run's MCAP file in tests with the `mcap` library's own reader (independent of zenform)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

from mcap.reader import make_reader

from protocol import Event


def read_log(path: Path) -> dict[str, list[bytes]]:
    """Payloads per topic, in log order."""
    out: dict[str, list[bytes]] = defaultdict(list)
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out[channel.topic].append(message.data)
    return dict(out)


def events(log: dict[str, list[bytes]], swarm: str) -> list[Event]:
    return [Event.decode(p) for p in log.get(f"zenform/{swarm}/events", [])]


def summary_counts(path: Path) -> dict[str, int]:
    """Message count per topic from the file's summary section (channels + statistics)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    return {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
