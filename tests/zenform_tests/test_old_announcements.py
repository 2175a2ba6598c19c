"""Logs from before the typed process-fault messages still read: their `world/announcements`
channel held a copy of the world's fault events (Event bytes, schema zenform.Unknown), which the
key now types as FaultAnnouncement. `zenform info` and `zenform resim` read such a log as before."""

from __future__ import annotations

from pathlib import Path

from mcap.writer import Writer

from protocol import Event
from zenform.cli import main
from zenform.logs.reader import load_run, read_messages
from zenform.logs.resim import resimulate

LOG = Path(__file__).resolve().parents[1] / "data" / "point_63b980a.mcap"


def _with_old_announcements(out: Path) -> Path:
    """The fixture log, every message kept, plus an old-style announcement (the Event bytes)."""
    messages = list(read_messages(LOG))
    swarm = messages[0].topic.split("/")[1]
    with open(out, "wb") as f:
        w = Writer(f)
        w.start(profile="zenform")
        schema = w.register_schema("zenform.Unknown", "jsonschema", b"{}")
        channels: dict[str, int] = {}
        old = Event(0, "fault_start", "world", None, "kill robots [1]", {"fault": 0, "fault_kind": "kill",
                                                                        "robots": [1]}).encode()
        rows = [(m.topic, m.data, m.log_time_ns) for m in messages]
        rows.insert(len(rows) // 2, (f"zenform/{swarm}/world/announcements", old, rows[len(rows) // 2][2]))
        for topic, data, t in rows:
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "msgpack", schema)
            w.add_message(channels[topic], t, data, t)
        w.finish()
    return out


def test_an_old_log_with_event_bytes_on_the_announcements_key_still_reads(tmp_path, capsys):
    log = _with_old_announcements(tmp_path / "old.mcap")
    before, after = load_run(LOG, cmds=True), load_run(log, cmds=True)
    assert after.undecodable == before.undecodable and len(after.events) == len(before.events)
    assert after.counts[f"zenform/{after.swarm}/world/announcements"] == 1
    assert resimulate(after).identical == resimulate(before).identical
    assert main(["info", str(log)]) == 0
    assert "radial error" in capsys.readouterr().out
