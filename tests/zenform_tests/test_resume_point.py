"""`read_resume_point` on the file as the recorder has it: open (still being written) or truncated,
read up to its last complete world state; refused in one line when it cannot be resumed."""

from __future__ import annotations

import json

import pytest

from protocol import Keys
from tests.zenform_tests.test_multi import run_messages, scenario_json
from world.scenario.file import parse_scenario
from zenform.logs.reader import LogError, is_complete
from zenform.logs.recorder import McapLog
from zenform.logs.resume import read_resume_point

SCENARIO = parse_scenario(json.loads(scenario_json()))


def _open_log(path, messages, flushed_up_to_tick: int) -> McapLog:
    """A recorder's file still being written: flushed every 10 ticks up to `flushed_up_to_tick`'s
    commands, the rest in the open chunk (not yet on disk)."""
    log = McapLog(path, {"swarm": "m"})
    keys = Keys("m")
    for topic, payload, log_ns in messages:
        if topic == keys.world_state:
            k = _tick(payload)
            if k <= flushed_up_to_tick + 1 and k % 10 == 1:  # the chunk up to tick k - 1's commands
                log.flush()
        log.write(topic, payload, log_ns)
    return log


def _last_chunk_offset(path) -> int:
    """Where the file's last Chunk record starts (opcode 0x06; every record is an opcode, a
    uint64 length and that many bytes, after the 8-byte magic): the message indexes that
    follow a chunk are not the chunk, so a tear must fall inside the chunk itself."""
    import struct

    data, at, last = path.read_bytes(), 8, None
    while at + 9 <= len(data):
        opcode, length = data[at], struct.unpack_from("<Q", data, at + 1)[0]
        if opcode == 0x06:
            last = at
        at += 9 + length
    assert last is not None
    return last


def _tick(payload: bytes) -> int:
    from protocol import WorldState

    return WorldState.decode(payload).tick


def test_an_open_log_resumes_at_its_last_flushed_state(tmp_path):
    path = tmp_path / "live.mcap"
    log = _open_log(path, run_messages(ticks=100, run_end=False), 60)
    try:
        assert not is_complete(path)
        point = read_resume_point(path, SCENARIO, "m", settle_s=0.0)
        assert point.tick == 60 and point.log == str(path)
        # Cut inside what was flushed: the torn tail is left out, the last whole state is taken.
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(path.read_bytes()[:_last_chunk_offset(path) + 40])
        assert read_resume_point(cut, SCENARIO, "m", settle_s=0.0).tick == 50
    finally:
        log.close()
    assert read_resume_point(path, SCENARIO, "m").tick == 100  # closed: every state is in it


def test_an_open_log_is_refused_when_its_run_ended_or_it_is_of_another_swarm(tmp_path):
    path = tmp_path / "ended.mcap"
    log = _open_log(path, run_messages(ticks=20, run_end=True), 20)
    try:
        log.flush()
        with pytest.raises(LogError, match="its run ended"):
            read_resume_point(path, SCENARIO, "m", settle_s=0.0)
        with pytest.raises(LogError, match="a run of swarm 'm', not of 'x'"):
            read_resume_point(path, SCENARIO, "x", settle_s=0.0)
    finally:
        log.close()


def test_an_open_log_without_a_world_state_is_refused(tmp_path):
    path = tmp_path / "early.mcap"
    log = _open_log(path, run_messages(ticks=5, run_end=False)[:1], 0)  # run_start only
    try:
        log.flush()
        with pytest.raises(LogError, match="no world state"):
            read_resume_point(path, SCENARIO, "m", settle_s=0.0)
    finally:
        log.close()
