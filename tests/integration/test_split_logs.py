"""A real recording split by `record --split-size`, read as one run by every log verb (by its name,
its directory or its parts), each part still readable alone; `record --topics/--exclude` as Zenoh
key expressions."""

from __future__ import annotations

import json
import shutil
import signal
import time
from collections import Counter
from pathlib import Path

import pytest

from tests.conftest import SCENARIOS, Procs, free_port, key_counter, wait_until
from tests.inproc import one_clean_line, run_main
from zenform.logs.reader import read_messages
from zenform.logs.recorder import split_files, split_path

pytestmark = pytest.mark.integration
N = 9


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 1000-tick lockstep run of 9 robot processes, recorded split at 150 kB, and by a second
    recorder that keeps only the world's keys and the commands, but not world/scenario."""
    tmp = tmp_path_factory.mktemp("split")
    ps = Procs(tmp)
    try:
        swarm = "split" + str(free_port())
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        common = ["--connect", endpoint, "--swarm", swarm]
        stem, some = tmp / "rec" / "run.mcap", tmp / "some.mcap"
        ps.start("router", "--listen", endpoint, name="router")
        recorders = [ps.start("record", *common, "-o", str(stem), "--split-size", "150kB", name="rec"),
                     ps.start("record", *common, "-o", str(some), "--topics", f"zenform/{swarm}/world/**",
                              "**/cmd", "--exclude", "zenform/*/world/scenario", name="rec-some")]
        assert wait_until(lambda: split_path(stem, 0).exists() and some.exists(), 30), "a recorder did not come up"
        time.sleep(0.3)
        world = ps.start("world", str(SCENARIOS / "uniform_circle.toml"), *common, "--wait-recorder",
                         "--summary-json", str(tmp / "summary.json"), name="world")
        robots = [ps.start("robot", "--id", str(i), *common, name=f"robot{i}") for i in range(N)]
        assert world.wait(180) == 0
        for p in robots:
            assert ps.stop(p) == 0
        time.sleep(0.5)  # the robots' exit events reach the recorders
        for p in recorders:
            p.send_signal(signal.SIGINT)
            assert p.wait(30) == 0
        yield stem, some, swarm, json.loads((tmp / "summary.json").read_text())
    finally:
        ps.cleanup()


def test_the_recording_is_split_and_its_name_is_never_written(recording):
    stem, _some, _swarm, summary = recording
    assert summary["ticks"] == 1000
    assert not stem.exists() and len(split_files(stem)) >= 3


def test_resim_of_the_set_reproduces_the_whole_run(procs, recording):
    stem, _some, _swarm, _summary = recording
    for given in ([str(stem)], [str(stem.parent)], [str(p) for p in split_files(stem)]):
        res = procs.run("resim", *given, timeout=180)
        assert res.returncode == 0, res.stderr
        assert "1000 ticks re-simulated" in res.stdout and "reproduces bit for bit" in res.stdout, res.stdout


def test_info_of_the_set_and_of_each_part_alone(procs, recording):
    stem, _some, swarm, summary = recording
    parts = split_files(stem)
    res = procs.run("info", str(stem), "--json", timeout=120)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["summary"]["ticks"] == 1000 and info["robots"] == N
    channels = {c["topic"]: c["messages"] for c in info["channels"]}
    assert channels[f"zenform/{swarm}/world/state"] == 1001
    for part in parts[1:]:  # no run_start in them: the scenario comes from each file's metadata
        alone = procs.run("info", str(part), "--json", timeout=60)
        assert alone.returncode == 0, alone.stderr
        assert json.loads(alone.stdout)["robots"] == N
    plain = procs.run("info", str(parts[1]), timeout=60)
    assert plain.returncode == 0 and "uniform-circle" in plain.stdout, plain.stdout


def test_a_set_missing_a_middle_part_is_refused_naming_it(procs, recording, tmp_path):
    stem, _some, _swarm, _summary = recording
    parts = split_files(stem)
    for i, part in enumerate(parts):
        if i != 1:
            shutil.copy(part, tmp_path / part.name)
    missing = tmp_path / parts[1].name
    for verb in (["info"], ["resim"], ["plot", "--out", str(tmp_path / "p")], ["replay", "--max-speed"],
                 ["recover", "-o", str(tmp_path / "r.mcap")]):
        # in-process (zenform.cli.main): the refusal needs no process of its own
        one_clean_line(*run_main([verb[0], str(tmp_path / stem.name), *verb[1:]]), f"{missing}: missing: part 1")


def test_replay_of_the_set_puts_every_message_back(procs, recording):
    stem, _some, swarm, _summary = recording
    expected = Counter(m.topic for p in split_files(stem) for m in read_messages(p) if m.topic.startswith("zenform/"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs.start("router", "--listen", endpoint, name="router")
    session, sub, counts = key_counter(endpoint, swarm)
    try:
        res = procs.run("replay", str(stem), "--connect", endpoint, "--max-speed", timeout=180)
        assert res.returncode == 0, res.stderr
        assert f"replayed {sum(expected.values())} messages" in res.stderr
        assert wait_until(lambda: dict(counts) == dict(expected), 15), (sum(counts.values()), sum(expected.values()))
    finally:
        del sub
        session.close()


def test_recover_and_plot_take_the_set(procs, recording, tmp_path):
    stem, _some, _swarm, _summary = recording
    whole = tmp_path / "whole.mcap"
    res = procs.run("recover", str(stem), "-o", str(whole), timeout=120)
    assert res.returncode == 0 and f"({len(split_files(stem))} files)" in res.stdout, res.stdout + res.stderr
    again = procs.run("resim", str(whole), timeout=180)
    assert again.returncode == 0 and "1000 ticks re-simulated" in again.stdout, again.stdout + again.stderr
    res = procs.run("plot", str(stem), timeout=180)
    assert res.returncode == 0, res.stderr
    figures = [Path(line) for line in res.stdout.split()]
    assert figures and all(f.parent == stem.with_name("run-plots") and f.exists() for f in figures)


def test_record_topics_and_exclude_are_key_expressions(recording):
    _stem, some, swarm, _summary = recording
    topics = Counter(m.topic for m in read_messages(some))
    zenoh_keys = {t for t in topics if t.startswith("zenform/")}
    assert f"zenform/{swarm}/world/state" in zenoh_keys and topics[f"zenform/{swarm}/world/state"] == 1001
    assert sum(n for t, n in topics.items() if t.endswith("/cmd")) == N * 1000
    allowed = {f"zenform/{swarm}/world/state"} | {f"zenform/{swarm}/robot/{i}/cmd" for i in range(N)}
    assert zenoh_keys <= allowed | {f"zenform/{swarm}/world/{k}" for k in ("alive", "control")}, zenoh_keys
    assert not any(t.endswith(("/sense", "/goal", "/events", "/world/scenario")) for t in zenoh_keys)
