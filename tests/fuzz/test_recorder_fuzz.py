"""The recorder's receive path, fuzzed: any key, any bytes; it never stops recording and loses
nothing valid, and a flood of garbage on one key costs at most its unchecked budget."""

from __future__ import annotations

import string
import tempfile
from collections import Counter
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from protocol import Cmd, Event, Keys
from protocol.bus import MemoryBus
from tests.fuzz import CASES
from tests.fuzz.payloads import (
    ID_CHUNKS,
    cmd_messages,
    event_messages,
    fuzz_settings,
    goal_messages,
    is_bad,
    payloads,
    sense_messages,
)
from zenform.logs.reader import read_messages
from zenform.logs.recorder import RECORD_UNCHECKED_PER_S, Recorder

KEYS = Keys("fuzzrec")
# Zenoh keys: UTF-8 chunks without '*', '$', '?', '#' and none empty.
CHUNK = st.text(string.ascii_letters + string.digits + "_-.~+=@:é²", min_size=1, max_size=8)
MESSAGES = st.one_of(
    st.tuples(ID_CHUNKS.map(lambda c: f"{KEYS.ns}/robot/{c}/cmd"), payloads("cmd", cmd_messages())),
    st.tuples(ID_CHUNKS.map(lambda c: f"{KEYS.ns}/robot/{c}/sense"), payloads("sense", sense_messages())),
    st.tuples(ID_CHUNKS.map(lambda c: f"{KEYS.ns}/robot/{c}/goal"), payloads("goal", goal_messages())),
    st.tuples(st.just(KEYS.events), payloads("event", event_messages())),
    st.tuples(st.just(KEYS.world_state), st.binary(max_size=64)),
    st.tuples(st.lists(CHUNK, min_size=1, max_size=4).map(lambda cs: "/".join([KEYS.ns, *cs])),
              st.binary(max_size=300)),
)


def _recorded(path: Path) -> list[tuple[str, bytes]]:
    return [(m.topic, m.data) for m in read_messages(path) if m.topic.startswith(KEYS.ns)]


@fuzz_settings(60)
@given(st.lists(MESSAGES, min_size=1, max_size=40))
def test_recorder_records_whatever_arrives(messages):
    CASES["recorder receive path (batches)"] += 1
    CASES["recorder receive path (messages)"] += len(messages)
    with tempfile.TemporaryDirectory() as tmp:
        bus = MemoryBus()
        path = Path(tmp) / "fuzz.mcap"
        recorder = Recorder(bus, KEYS, path, scene=True)
        for key, payload in messages:
            bus.put(key, payload)
        counts = recorder.close()
        assert recorder.error is None
        # Under the per-key budget every message is in the log, bytes unchanged, in order.
        assert _recorded(path) == messages
        assert sum(counts.values()) >= len(messages)


def test_recorder_flood_on_one_key_is_capped_and_counted():
    CASES["recorder receive path (flood)"] += 20_000
    with tempfile.TemporaryDirectory() as tmp:
        bus = MemoryBus()
        path = Path(tmp) / "flood.mcap"
        recorder = Recorder(bus, KEYS, path, scene=False)
        key = KEYS.cmd(3)
        good = []
        for i in range(20_000):
            bus.put(key, b"\xc1garbage" + i.to_bytes(4, "little") * 8)
            if i % 100 == 0:
                good.append(Cmd(i, i, (1.0, 2.0), "3.0").encode())
                bus.put(key, good[-1])
        recorder.close()
        assert recorder.error is None
        messages = list(read_messages(path))
        on_key = [m for m in messages if m.topic == key]
        assert [m.data for m in on_key if not is_bad("cmd", m.data)] == good  # no valid message lost
        garbage = Counter(m.log_time_ns // 1_000_000_000 for m in on_key if is_bad("cmd", m.data))
        assert all(n <= RECORD_UNCHECKED_PER_S for n in garbage.values())  # per key and second
        assert sum(garbage.values()) + recorder.unrecorded[key] == 20_000
        events = [Event.decode(m.data) for m in messages if m.topic == KEYS.events]
        told = [e for e in events if e.kind == "unrecorded_messages"]
        assert told and sum(e.data["count"] for e in told) == recorder.unrecorded[key]
        assert all(e.source == "recorder" for e in told)


def test_recorder_flood_on_random_keys_is_capped_and_counted():
    from zenform.logs.recorder import RECORD_NEW_KEYS_PER_S

    CASES["recorder receive path (random-key flood)"] += 5_000
    with tempfile.TemporaryDirectory() as tmp:
        bus = MemoryBus()
        path = Path(tmp) / "keys.mcap"
        recorder = Recorder(bus, KEYS, path, scene=False)
        for i in range(5_000):
            bus.put(f"{KEYS.ns}/junk/{i}", b"garbage")
        good = Cmd(1, 1, (1.0, 2.0), "3.0").encode()
        bus.put(f"{KEYS.ns}/robot/77/cmd", good)  # a valid message on a new key: always recorded
        recorder.close()
        messages = list(read_messages(path))
        junk = Counter(m.log_time_ns // 1_000_000_000 for m in messages if "/junk/" in m.topic)
        assert all(n <= RECORD_NEW_KEYS_PER_S for n in junk.values())
        assert sum(junk.values()) + sum(recorder.unrecorded.values()) == 5_000
        assert len(recorder.unrecorded) == 1  # counted under one name, not one entry per key
        assert [m.data for m in messages if m.topic.endswith("/robot/77/cmd")] == [good]
