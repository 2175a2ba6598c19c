"""Every kind of log zenform writes opens in Foxglove's TypeScript reader, `@mcap/core`'s
McapIndexedReader (the one Foxglove's app opens a file with), and it finds there what the
Python reader finds: a demo run's log (`zenform run scenarios/uniform_circle.toml`, as `make
demo`), a split recording (`zenform record --split-size`), the file `zenform recover` makes of
a SIGKILLed recorder's, and a world's resumed log (`zenform run --restart-world on-failure`).

The node script, tests/mcap_ts/read.mjs, checks each file's summary, data section and chunk
CRCs and reads every message through the message indexes; `make` installs its pinned packages
(tests/mcap_ts/package-lock.json, `npm ci`). Each file also meets the MCAP spec's record-level
rules (tests/mcap_check.py)."""

from __future__ import annotations

import json
import os
import signal
import time
from collections import Counter
from pathlib import Path

import pytest

from tests import ts_reader
from tests.conftest import ROOT, SCENARIOS, free_port, wait_until
from tests.integration.test_resume import _finish, _kill_world_at, _start_run
from tests.mcap_check import check_mcap
from zenform.logs.reader import read_messages
from zenform.logs.recorder import split_files, split_path

pytestmark = pytest.mark.integration
READER = ROOT / "tests" / "mcap_ts"


@pytest.fixture(scope="module")
def node_reader() -> list[str]:
    return ts_reader.node_reader()


def ts_read(node_reader: list[str], *paths: Path) -> list[dict]:
    return ts_reader.ts_read(*paths)


def python_counts(path: Path) -> dict:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    return {"topics": dict(Counter(m.topic for m in read_messages(path))), "channels": len(summary.channels),
            "schemas": len(summary.schemas), "chunks": len(summary.chunk_indexes),
            "statistics": summary.statistics}


def assert_both_readers_agree(node_reader: list[str], *paths: Path) -> list[dict]:
    """Each file: @mcap/core reads it whole (every CRC checked) and counts what the Python reader
    counts, and what the file's statistics say; the file meets the spec's rules. The node readings."""
    readings = ts_read(node_reader, *paths)
    assert len(readings) == len(paths)
    for path, ts in zip(paths, readings, strict=True):
        py = python_counts(path)
        stats = py["statistics"]
        assert ts["topics"] == py["topics"], path
        assert ts["messages"] == sum(py["topics"].values()) == stats.message_count > 0, path
        assert (ts["channels"], ts["schemas"], ts["chunks"]) == (py["channels"], py["schemas"], py["chunks"]), path
        assert ts["statistics"]["message_count"] == stats.message_count
        assert ts["statistics"]["chunk_count"] == stats.chunk_count == ts["chunks"]
        assert ts["channel_messages"] == {str(k): v for k, v in stats.channel_message_counts.items() if v}
        # every CRC the file carries was checked: the data section's and each chunk's
        assert ts["data_crc_checked"] and ts["chunk_crcs_checked"] == ts["chunks"], ts
        assert check_mcap(path) == [], path
    return readings


def test_a_demo_run_log(procs, tmp_path, node_reader):
    """What `make demo` writes: `zenform run scenarios/uniform_circle.toml`, its whole 10 s."""
    res = procs.run("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(tmp_path / "runs"),
                    "--swarm", "mcapts" + str(free_port()), "--quiet", timeout=180)
    assert res.returncode == 0, res.stderr
    log = tmp_path / "runs" / "uniform-circle.mcap"
    (ts,) = assert_both_readers_agree(node_reader, log)
    assert ts["topics"][ts_topic(ts, "/world/state")] == 1001  # ticks 0..1000
    assert ts["profile"] == "zenform" and ts["metadata"] >= 2
    print("\n@mcap/core on a demo log: " + json.dumps({k: v for k, v in ts.items() if k != "channel_messages"}))


def ts_topic(reading: dict, suffix: str) -> str:
    (topic,) = [t for t in reading["topics"] if t.endswith(suffix)]
    return topic


def test_a_world_killed_and_resumed(procs, tmp_path, swarm, node_reader):
    """`zenform run --restart-world on-failure`: the first log (the world SIGKILLed mid-run, its
    recorder stopped by the launcher) and the resumed world's log."""
    p, out = _start_run(procs, tmp_path, SCENARIOS / "uniform_circle.toml", swarm, "--duration", "4")
    first = out / "uniform-circle.mcap"
    _kill_world_at(swarm, first, 150)
    summary, _ = _finish(procs, p, tmp_path, swarm)
    resumed = out / "uniform-circle.resumed-1.mcap"
    assert summary["log_paths"] == [str(first), str(resumed)]
    a, b = assert_both_readers_agree(node_reader, first, resumed)
    assert a["topics"][ts_topic(a, "/world/state")] + b["topics"][ts_topic(b, "/world/state")] >= 401


def test_a_split_recording_and_a_killed_recorders_recovered_file(procs, tmp_path, node_reader):
    """A lockstep run recorded twice: split at 150 kB (`zenform record --split-size`), and by a
    recorder SIGKILLed mid-run whose file `zenform recover` completes."""
    swarm = "mcapsplit" + str(free_port())
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm]
    stem, killed = tmp_path / "split" / "run.mcap", tmp_path / "killed.mcap"
    procs.start("router", "--listen", endpoint, name="router")
    split_rec = procs.start("record", *common, "-o", str(stem), "--split-size", "150kB", name="rec-split")
    doomed = procs.start("record", *common, "-o", str(killed), name="rec-killed")
    assert wait_until(lambda: split_path(stem, 0).exists() and killed.exists(), 30), "a recorder did not come up"
    time.sleep(0.3)
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), *common, "--wait-recorder",
                        "--duration", "5", name="world")
    robots = [procs.start("robot", "--id", str(i), *common, name=f"robot{i}") for i in range(9)]
    assert wait_until(lambda: killed.stat().st_size > 200_000 or world.poll() is not None, 120)
    assert world.poll() is None, "the run ended before the recorder could be killed mid-run"
    os.killpg(doomed.pid, signal.SIGKILL)
    assert doomed.wait(10) == -signal.SIGKILL
    assert world.wait(180) == 0
    for r in robots:
        assert procs.stop(r) == 0
    split_rec.send_signal(signal.SIGINT)
    assert split_rec.wait(30) == 0

    parts = split_files(stem)
    assert len(parts) >= 3
    readings = assert_both_readers_agree(node_reader, *parts)
    states = sum(r["topics"].get(f"zenform/{swarm}/world/state", 0) for r in readings)
    assert states == 501  # ticks 0..500, each in exactly one part

    fixed = tmp_path / "fixed.mcap"
    rec = procs.run("recover", str(killed), "-o", str(fixed), timeout=60)
    assert rec.returncode == 0, rec.stderr
    scanned = sum(1 for _ in read_messages(killed))  # the truncated file, read linearly
    (ts,) = assert_both_readers_agree(node_reader, fixed)
    assert ts["messages"] == scanned > 0 and f"recovered {scanned} messages" in rec.stdout
    with pytest.raises(AssertionError, match="@mcap/core refused"):  # the torn file itself has no summary
        ts_read(node_reader, killed)
