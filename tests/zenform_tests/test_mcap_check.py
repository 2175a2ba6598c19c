"""tests/mcap_check.py, the spec checker every test's MCAP files go through, finds what it is for."""

from __future__ import annotations

import shutil

import pytest

from tests.conftest import ROOT
from tests.mcap_check import check_mcap, has_footer
from zenform.logs.recorder import McapLog

OLD_LOG = ROOT / "tests" / "data" / "point_before_models_81ade67.mcap"


def _recording(path, split_size=None) -> list:
    log = McapLog(path, {"swarm": "s"}, split_size=split_size)
    for i in range(3000):
        log.write(f"zenform/s/robot/{i % 7}/state", bytes([0x93, i % 128, 2, 3]) * (i % 9 + 1), 1000 + i)
        if i % 500 == 0:
            log.flush()
    log.add_metadata("zenform_x", {"a": "b"})
    log.close({"end": "1"})
    return log.paths


def test_the_recorders_files_meet_the_spec_whole_or_split(tmp_path):
    (one,) = _recording(tmp_path / "one.mcap")
    parts = _recording(tmp_path / "split.mcap", split_size=20_000)
    assert len(parts) > 2
    for path in [one, *parts]:
        assert check_mcap(path) == [], path


def test_a_log_without_message_indexes_is_found_out():
    # what the recorder wrote before: chunk indexes that name no message index (@mcap/core refuses them)
    problems = check_mcap(OLD_LOG)
    assert problems and "message indexes for channels []" in problems[0]


@pytest.mark.broken_mcap
def test_a_wrong_count_and_a_wrong_summary_crc_are_found_out(tmp_path):
    import struct

    (path,) = _recording(tmp_path / "a.mcap")
    data = bytearray(path.read_bytes())
    # the Footer (29 bytes before the magic) gives the Summary Offset records (26 bytes each), one of
    # which gives the Statistics record (opcode 0x0b): its first field is message_count
    summary_offset_start = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 17)[0]
    at = summary_offset_start
    while data[at + 9] != 0x0B:
        at += 26
    stats_at = struct.unpack_from("<Q", data, at + 10)[0]
    count = struct.unpack_from("<Q", data, stats_at + 9)[0]
    struct.pack_into("<Q", data, stats_at + 9, count + 1)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    problems = "\n".join(check_mcap(bad))
    assert f"Statistics.message_count is {count + 1}, the file holds {count}" in problems
    assert "summary CRC" in problems


def test_a_torn_file_is_not_taken_for_a_complete_one(tmp_path):
    (path,) = _recording(tmp_path / "a.mcap")
    torn = tmp_path / "torn.bin"
    torn.write_bytes(path.read_bytes()[:-100])
    assert has_footer(path) and not has_footer(torn)
    shutil.copy(OLD_LOG, tmp_path / "old.bin")  # (not *.mcap: the teardown check leaves it alone)
