"""The recorder when its file can no longer be written, in-process (the real processes, a real
full tmpfs, a vanished and a read-only directory are in tests/integration/test_recorder_faults.py):
what the file keeps is a clean prefix, counted exactly, and the one event says so."""

from __future__ import annotations

import errno
import os
import shutil
import time

import numpy as np
import pytest

from protocol import Event, Keys, WorldState, decode_event
from protocol.bus import MemoryBus
from protocol.errors import BadInput
from zenform.logs import mcaplog as recorder_module  # McapLog and its stream live there
from zenform.logs.reader import is_complete, read_messages
from zenform.logs.recorder import McapLog, Recorder, failure_reason
from zenform.logs.recover import recover


def state(tick: int, rng: np.random.Generator) -> bytes:
    return WorldState(tick=tick, t_ns=tick * 10_000_000, pos=rng.normal(size=(9, 2)), vel=rng.normal(size=(9, 2)),
                      alive=np.ones(9, bool), target=(0.0, 0.0, 0.0, 0.0)).encode()


@pytest.fixture
def disk_of(monkeypatch):
    """The recorder's files on a disk of `budget` bytes: a write past it fails with ENOSPC, as
    write(2) does on a full filesystem (the bytes that fit are written, then the error)."""
    def make(budget: int) -> None:
        real = recorder_module._RecordFile.write

        def write(self, data):
            room = budget - self.pos
            if len(data) > room:
                if room > 0:
                    real(self, memoryview(data)[:room])
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return real(self, data)

        monkeypatch.setattr(recorder_module._RecordFile, "write", write)
    return make


@pytest.mark.parametrize("budget", [30_000, 200_000, 700_000])
def test_a_full_disk_leaves_a_clean_prefix_counted_exactly(tmp_path, disk_of, budget, capsys):
    disk_of(budget)
    bus, keys = MemoryBus(), Keys("full")
    events: list[bytes] = []
    bus.subscribe(keys.events, lambda _key, payload: events.append(payload))
    path = tmp_path / "full.mcap"
    rec = Recorder(bus, keys, path, flush_interval_s=0.05, ask_scenario=False)
    rng = np.random.default_rng(1)
    sent = 0
    while rec.failure is None and sent < 20_000:
        for _ in range(50):
            bus.put(keys.world_state, state(sent, rng))
            sent += 1
        time.sleep(0.005)
    for _ in range(100):  # after the failure the recorder stays up and counts
        bus.put(keys.world_state, state(sent, rng))
        sent += 1
    counts = rec.close()
    failure = rec.failure
    assert failure is not None and failure.reason == "disk full"
    kept = list(read_messages(path))
    assert not is_complete(path) and path.stat().st_size <= budget
    assert failure.written == len(kept) == sum(counts.values())
    states = [WorldState.decode(m.data).tick for m in kept if m.topic == keys.world_state]
    assert states == list(range(len(states)))  # a gapless prefix
    unwritten = sum(rec.log.unwritten.values())
    assert counts.get(keys.world_state, 0) + rec.log.unwritten[keys.world_state] == sent
    assert f"the file keeps {failure.written} messages; {unwritten} were not written" in str(rec.error)
    (announced,) = [decode_event(e) for e in events]
    assert announced.kind == "recorder_failed" and announced.source == "recorder"
    assert announced.data["reason"] == "disk full" and announced.data["written"] == failure.written
    assert announced.data["path"] == str(path) and announced.data["recording_id"] == rec.recording_id
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"zenform record: error: {path}: disk full")
    fixed = recover(path, tmp_path / "fixed.mcap")
    assert fixed["messages"] == failure.written and fixed["stopped_at"] in (None, "EndOfFile")


def test_a_full_disk_while_splitting_keeps_the_finished_files(tmp_path, monkeypatch):
    real = recorder_module._RecordFile.__init__
    opened: list[str] = []

    def open_third_fails(self, path):
        opened.append(str(path))
        if len(opened) == 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(self, path)

    monkeypatch.setattr(recorder_module._RecordFile, "__init__", open_third_fails)
    log = McapLog(tmp_path / "run.mcap", {"swarm": "s"}, split_size=5_000)
    rng = np.random.default_rng(2)
    tick = 0
    while log.failure is None:
        log.write("zenform/s/world/state", state(tick, rng), 1_000 + tick)
        tick += 1
    log.write("zenform/s/world/state", state(tick, rng), 1_000 + tick)
    log.close()
    assert log.failure.reason == "disk full" and "earlier files are complete" in log.failure.kept
    assert all(is_complete(p) for p in log.paths[:2])
    assert sum(len(list(read_messages(p))) for p in log.paths[:2]) == log.failure.written == sum(log.counts.values())
    assert log.unwritten["zenform/s/world/state"] == tick + 1 - log.failure.written


@pytest.mark.parametrize("how", ["moved", "removed"])
def test_a_vanished_directory_is_noticed_and_a_moved_file_finished(tmp_path, how, capsys):
    logdir = tmp_path / "logs"
    logdir.mkdir()
    bus, keys = MemoryBus(), Keys("gone")
    events: list[bytes] = []
    bus.subscribe(keys.events, lambda _key, payload: events.append(payload))
    rec = Recorder(bus, keys, logdir / "x.mcap", flush_interval_s=0.05, ask_scenario=False, path_check_s=0.05)
    rng = np.random.default_rng(3)
    for tick in range(50):
        bus.put(keys.world_state, state(tick, rng))
    time.sleep(0.2)
    if how == "moved":
        logdir.rename(tmp_path / "elsewhere")
    else:
        shutil.rmtree(logdir)
    deadline = time.monotonic() + 10
    tick = 50
    while rec.failure is None and time.monotonic() < deadline:
        bus.put(keys.world_state, state(tick, rng))
        tick += 1
        time.sleep(0.002)
    rec.close()
    assert rec.failure is not None and rec.failure.reason == "log directory gone"
    (announced,) = [Event.decode(e) for e in events]
    assert announced.kind == "recorder_failed" and announced.data["reason"] == "log directory gone"
    assert len(capsys.readouterr().err.splitlines()) == 1
    if how == "moved":  # finished complete where it now lives
        moved = tmp_path / "elsewhere" / "x.mcap"
        assert is_complete(moved)
        assert len(list(read_messages(moved))) == rec.failure.written > 50
    else:
        assert rec.failure.written == 0 and "deleted" in rec.failure.kept


def test_failure_reasons_and_an_unwritable_output_refused(tmp_path):
    assert failure_reason(OSError(errno.ENOSPC, "x")) == "disk full"
    assert failure_reason(OSError(errno.EDQUOT, "x")) == "disk full"
    assert failure_reason(OSError(errno.EROFS, "x")) == "read-only"
    assert failure_reason(OSError(errno.ENOENT, "x")) == "log directory gone"
    assert failure_reason(OSError(errno.EIO, "x")) == "I/O error"
    (tmp_path / "file").write_text("")
    with pytest.raises(BadInput, match="cannot create its directory"):
        McapLog(tmp_path / "file" / "x.mcap")
    with pytest.raises(BadInput, match="cannot write"):
        McapLog(tmp_path)  # a directory
