"""The recorder's crash safety, recovery, Foxglove scene channel and splitting, on real processes
over Zenoh on loopback and real files (plus a few in-process checks of the same code)."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from protocol import Event, Goal, Keys, WorldState, open_session, zenoh_config
from protocol.bus import MemoryBus
from tests.conftest import SCENARIOS, free_port, wait_until
from zenform.args import duration, size
from zenform.logs.foxglove import SCENE_TOPIC, SceneBuilder, scene_update_schema
from zenform.logs.reader import LogError, is_complete, read_messages
from zenform.logs.recorder import (
    MIN_SPLIT_SIZE,
    McapLog,
    Recorder,
    split_files,
    split_path,
)
from zenform.logs.recover import recover, register

pytestmark = pytest.mark.integration


# --- helpers ---

def start_recorder(procs, *args: str, name: str) -> subprocess.Popen:
    return procs.start("record", *args, name=name)


def realtime_scenario(tmp: Path) -> Path:
    """The shipped uniform circle, ticking on the wall clock, so "5 s into a 10 s run" means it."""
    text = (SCENARIOS / "uniform_circle.toml").read_text()
    assert 'mode = "lockstep"' in text
    path = tmp / "uniform_circle_realtime.toml"
    path.write_text(text.replace('mode = "lockstep"', 'mode = "realtime"'))
    return path


def messages_by_topic(paths: list[Path]) -> dict[str, list[tuple[int, int, bytes]]]:
    """(sequence, publish time, payload) per topic over files, read with the mcap library's own reader."""
    out: dict[str, list[tuple[int, int, bytes]]] = defaultdict(list)
    for path in paths:
        with open(path, "rb") as f:
            for _schema, channel, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
                out[channel.topic].append((m.sequence, m.publish_time, m.data))
    return dict(out)


def stop_all(procs, ps: list[subprocess.Popen], timeout: float = 20) -> list[int]:
    """SIGTERM each process once (a second one could land during its interpreter's shutdown), then wait."""
    for p in ps:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout
    codes = []
    for p in ps:
        try:
            codes.append(p.wait(max(0.1, deadline - time.monotonic())))
        except subprocess.TimeoutExpired:
            codes.append(procs.stop(p, 1))
    return codes


def check_against_schema(value, schema: dict, where: str = "$") -> None:
    """Every field of `value` is declared by the JSON schema, with the declared type."""
    if "oneOf" in schema:
        assert any("const" in s and s["const"] == value for s in schema["oneOf"]), f"{where}: {value!r}"
        return
    kind = schema.get("type")
    if kind == "object":
        assert isinstance(value, dict), where
        for key, item in value.items():
            assert key in schema["properties"], f"{where}.{key} is not in the schema"
            check_against_schema(item, schema["properties"][key], f"{where}.{key}")
    elif kind == "array":
        assert isinstance(value, list), where
        for i, item in enumerate(value):
            check_against_schema(item, schema["items"], f"{where}[{i}]")
    elif kind == "number":
        assert isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value), where
    elif kind == "integer":
        assert isinstance(value, int) and not isinstance(value, bool), where
        assert value >= schema.get("minimum", value) and value <= schema.get("maximum", value), where
    elif kind == "string":
        assert isinstance(value, str), where
    elif kind == "boolean":
        assert isinstance(value, bool), where


# --- SIGKILL, then recover ---

def test_sigkill_loses_at_most_a_second_and_recover_makes_the_file_whole(procs, tmp_path, swarm):
    keys = Keys(swarm)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm]
    log_path = tmp_path / "killed.mcap"
    procs.start("router", "--listen", endpoint, name="router")
    seen: list[tuple[int, int]] = []  # (receive time, tick) of every state this outside client got
    started = threading.Event()
    # This client subscribes before the world exists, so it cannot miss the run's first events.
    with open_session(zenoh_config(connect=[endpoint])) as session:
        def on_event(sample) -> None:
            if Event.decode(sample.payload.to_bytes()).kind == "run_start":
                started.set()

        def on_state(sample) -> None:
            seen.append((time.time_ns(), WorldState.decode(sample.payload.to_bytes()).tick))

        session.declare_subscriber(keys.events, on_event)
        session.declare_subscriber(keys.world_state, on_state)
        recorder = procs.start("record", *common, "-o", str(log_path), name="recorder")
        world = procs.start("world", str(realtime_scenario(tmp_path)), *common, "--robots", "4", "--duration",
                            "10", "--wait-recorder", name="world")
        robots = [procs.start("robot", "--id", str(i), *common, name=f"robot{i}") for i in range(4)]
        assert started.wait(60), "the run never started"
        time.sleep(5.0)
        kill_ns = time.time_ns()
        os.killpg(recorder.pid, signal.SIGKILL)
        assert recorder.wait(10) == -signal.SIGKILL
        time.sleep(0.3)
    assert world.poll() is None, "the 10 s run should still be going when the recorder is killed"
    stop_all(procs, [world, *robots])

    assert not is_complete(log_path)
    with open(log_path, "rb") as f, pytest.raises(Exception):  # noqa: B017 - any reader error: no footer
        make_reader(f).get_summary()
    scanned = list(read_messages(log_path))
    states = [m for m in scanned if m.topic == keys.world_state]
    ticks = [WorldState.decode(m.data).tick for m in states]
    assert ticks == list(range(len(ticks))), "the states read are a gapless prefix of the run"
    last_s_before_kill = (kill_ns - states[-1].log_time_ns) * 1e-9
    sent_before_kill = sum(1 for t, _ in seen if t < kill_ns)
    lost = sent_before_kill - len(states)
    print(f"\nSIGKILL: {len(scanned)} messages readable, {len(states)} states; last state read "
          f"{last_s_before_kill:.3f} s before the kill; {lost} of {sent_before_kill} states sent before it lost")
    assert 0 <= last_s_before_kill <= 1.0
    assert lost <= 100  # 1 s of a 100 Hz world

    fixed = tmp_path / "fixed.mcap"
    result = recover(log_path, fixed)
    assert result["truncated"] is True and result["messages"] == len(scanned)
    assert result["channels"] == len({m.topic for m in scanned})
    with open(fixed, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(scanned)
        rewritten = list(reader.iter_messages(log_time_order=False))
    assert [(c.topic, m.log_time, m.publish_time, m.data) for _s, c, m in rewritten] == [
        (m.topic, m.log_time_ns, m.publish_time_ns, m.data) for m in scanned]
    sequences: dict[str, list[int]] = defaultdict(list)
    for _s, c, m in rewritten:
        sequences[c.topic].append(m.sequence)
    assert all(seq == list(range(1, len(seq) + 1)) for seq in sequences.values())
    with open(fixed, "rb") as f:
        names = [m.name for m in make_reader(f).iter_metadata()]
    # (zenform_scenario: if the world answered the recorder's question before its run_start passed)
    assert names in (["zenform"], ["zenform", "zenform_scenario"])
    assert is_complete(fixed)
    again = recover(fixed, tmp_path / "again.mcap")  # a complete file goes through unchanged
    assert again["truncated"] is False and again["messages"] == len(scanned)


# --- a clean run: the scene channel, and splitting by size and by duration against an unsplit recorder ---

def test_scene_channel_and_split_files_match_an_unsplit_recorder(procs, tmp_path, swarm):
    keys = Keys(swarm)
    n = 9
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm]
    ref, by_size, by_time = tmp_path / "ref.mcap", tmp_path / "size" / "run.mcap", tmp_path / "time" / "run.mcap"
    procs.start("router", "--listen", endpoint, name="router")
    recorders = [
        start_recorder(procs, *common, "-o", str(ref), "--scene", "json", name="rec-ref"),
        start_recorder(procs, *common, "-o", str(by_size), "--split-size", "200kB", "--scene", "json",
                       name="rec-size"),
        start_recorder(procs, *common, "-o", str(by_time), "--split-duration", "1s", "--scene", "json",
                       name="rec-time"),
    ]
    files = [ref, split_path(by_size, 0), split_path(by_time, 0)]
    assert wait_until(lambda: all(f.exists() for f in files), 30), "a recorder did not come up"
    time.sleep(0.3)  # each recorder opens its file once its session is up, then subscribes
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), *common, "--duration", "6",
                        "--wait-recorder", "--summary-json", str(tmp_path / "s.json"), name="world")
    robots = [procs.start("robot", "--id", str(i), *common, name=f"robot{i}") for i in range(n)]
    assert world.wait(120) == 0, (tmp_path / "world-4.log").read_text()[-2000:]
    assert stop_all(procs, robots) == [0] * n
    time.sleep(0.5)  # the robots' exit events reach every recorder
    assert stop_all(procs, recorders) == [0, 0, 0]

    reference = messages_by_topic([ref])
    assert len(reference[keys.world_state]) == 601
    assert sum(len(v) for t, v in reference.items() if t.endswith("/cmd")) == n * 600

    # the scene channel
    with open(ref, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    scene_channels = [c for c in summary.channels.values() if c.topic == SCENE_TOPIC]
    assert len(scene_channels) == 1
    channel = scene_channels[0]
    assert channel.message_encoding == "json"
    assert summary.schemas[channel.schema_id].name == "foxglove.SceneUpdate"
    assert summary.schemas[channel.schema_id].encoding == "jsonschema"
    schema = json.loads(summary.schemas[channel.schema_id].data)
    assert schema["title"] == "foxglove.SceneUpdate"
    state_log = [m.log_time_ns for m in read_messages(ref) if m.topic == keys.world_state]
    scenes = [m for m in read_messages(ref) if m.topic == SCENE_TOPIC]
    span_s = (state_log[-1] - state_log[0]) * 1e-9
    expected = min(len(state_log), 20 * span_s + 1)
    sizes = [len(m.data) for m in scenes]
    print(f"\nscene: {len(scenes)} messages (states {len(state_log)} over {span_s:.2f} s -> expected ~{expected:.0f}),"
          f" {np.mean(sizes):.0f} B each, {sum(sizes)} B in all; reference file {ref.stat().st_size} B")
    assert len(scenes) == len({t // 50_000_000 for t in state_log})  # one per 50 ms of receive time with a state
    assert 0.7 * expected <= len(scenes) <= expected + 1  # fewer only where the lockstep world paused > 50 ms
    goals = {i: Goal.decode(reference[keys.goal(i)][-1][2]) for i in range(n)}
    for m in scenes:
        update = json.loads(m.data)
        check_against_schema(update, schema)
        entities = update["entities"]
        assert all(e["frame_id"] == "world" for e in entities)
        assert sum(len(e["spheres"]) for e in entities) == n + 1  # robots + target
        assert sorted(t["text"] for e in entities for t in e["texts"]) == sorted(str(i) for i in range(n))
        loops = [line for e in entities for line in e["lines"]]
        assert len(loops) == 1 and loops[0]["type"] == 1 and len(loops[0]["points"]) == n
        points = [sp["pose"]["position"] for e in entities for sp in e["spheres"]] + loops[0]["points"]
        assert all(p["z"] == 0.0 for p in points)
        target = next(e for e in entities if e["id"] == "target")["spheres"][0]["pose"]["position"]
        radii = [math.hypot(p["x"] - target["x"], p["y"] - target["y"]) for p in loops[0]["points"]]
        assert radii == pytest.approx([goals[i].radius_m for i in range(n)], abs=1e-3)
    assert scenes[0].log_time_ns in state_log  # a scene carries its state's log time

    # splitting: more than one complete file, and together exactly what the unsplit recorder wrote
    for split, name in ((by_size, "size"), (by_time, "duration")):
        paths = split_files(split)
        assert len(paths) > 1, name
        assert not split.exists()
        for p in paths:
            with open(p, "rb") as f:
                s = make_reader(f).get_summary()
            assert s is not None and s.statistics.message_count > 0, p
        print(f"split by {name}: {len(paths)} files, sizes {[p.stat().st_size for p in paths]} B")
        got = messages_by_topic(paths)
        assert set(got) == set(reference), name
        for topic, msgs in got.items():
            assert [seq for seq, _, _ in msgs] == list(range(1, len(msgs) + 1)), f"{name}: {topic} gap or duplicate"
            if topic == SCENE_TOPIC:  # scenes follow each recorder's own receive clock
                continue
            # the same payloads; in the same order too, except where several processes publish on one key
            mine, theirs = [d for _, _, d in msgs], [d for _, _, d in reference[topic]]
            assert sorted(mine) == sorted(theirs), f"{name}: {topic}"
            if topic != keys.events:
                assert mine == theirs, f"{name}: {topic}"
    size_paths = split_files(by_size)
    assert all(p.stat().st_size < 200_000 + 60_000 for p in size_paths)  # a file passes the size by <= one chunk
    assert all(p.stat().st_size >= 200_000 for p in size_paths[:-1])
    for p in split_files(by_time):
        log_times = [m.log_time_ns for m in read_messages(p)]
        assert (max(log_times) - min(log_times)) * 1e-9 < 1.05, p


# --- in-process: flush timing under steady traffic, bad data, units, recover's refusals ---

def test_writer_flushes_on_time_under_steady_traffic(tmp_path):
    bus, keys = MemoryBus(), Keys("flush")
    path = tmp_path / "steady.mcap"
    rec = Recorder(bus, keys, path, flush_interval_s=0.5)
    state = WorldState(tick=0, t_ns=0, pos=np.zeros((4, 2)), vel=np.zeros((4, 2)), alive=np.ones(4, bool),
                       target=(0.0, 0.0, 0.0, 0.0))
    lags = []
    t0 = time.monotonic()
    tick = 0
    while time.monotonic() - t0 < 2.5:
        for _ in range(20):  # ~2000 messages/s, never a pause for the writer to time out on
            bus.put(keys.world_state, WorldState(tick=tick, t_ns=tick * 10_000_000, pos=state.pos, vel=state.vel,
                                                 alive=state.alive, target=state.target).encode())
            tick += 1
        time.sleep(0.01)
        if time.monotonic() - t0 > 1.0 and tick % 200 == 0:
            on_disk = list(read_messages(path))
            lags.append((time.time_ns() - on_disk[-1].log_time_ns) * 1e-9 if on_disk else 99.0)
    counts = rec.close()
    assert rec.error is None and counts[keys.world_state] == tick
    print(f"\nsteady traffic: {tick} messages, {rec.flushes} flushes, on-disk lag max {max(lags):.3f} s")
    assert lags and max(lags) < 0.8, lags  # never more than the flush interval (+ scheduling) behind
    assert rec.flushes >= 3
    assert len([m for m in read_messages(path) if m.topic == keys.world_state]) == tick


def test_a_scenario_answer_that_comes_after_the_run_start_is_not_a_second_record(tmp_path):
    """The recorder asks the world for its scenario until a run_start passes; an answer still on
    its way when the run_start is written (seen under load: two `zenform_scenario` records) adds
    nothing, since the run_start already named the scenario."""
    from world import load_scenario

    bus, keys = MemoryBus(), Keys("asked")
    text = json.dumps(load_scenario(SCENARIOS / "uniform_circle.toml").to_dict(), sort_keys=True)
    path = tmp_path / "asked.mcap"
    holder: list[Recorder] = []

    def answer_late(_key: str, _params: str = "") -> bytes:  # runs in the recorder's asking thread
        assert wait_until(lambda: bool(holder), 10)
        bus.put(keys.events, Event(1, "run_start", "world", None, "", {"scenario_json": text}).encode())
        assert wait_until(lambda: holder[0].log.metadata("zenform_scenario") is not None, 10)
        return text.encode()

    bus.serve(keys.world_scenario, answer_late)
    holder.append(Recorder(bus, keys, path))
    time.sleep(0.3)  # the answer reaches the writer's queue after the run_start's note
    holder[0].close()
    with open(path, "rb") as f:
        records = [(m.name, m.metadata.get("from")) for m in make_reader(f).iter_metadata()]
    assert records == [("zenform", None), ("zenform_scenario", "run_start"), ("zenform_recorder_end", None)], records


def test_bad_world_state_is_recorded_unchanged_and_not_drawn(tmp_path):
    bus, keys = MemoryBus(), Keys("bad")
    path = tmp_path / "bad.mcap"
    rec = Recorder(bus, keys, path, scene_format="json")
    goal = Goal(seq=1, t_ns=0, radius_m=10.0, gap_next_rad=math.pi, gap_prev_rad=math.pi)
    bus.put(keys.goal(0), goal.encode())
    bus.put(keys.goal(1), b"\xc1 not a goal")
    garbage = [b"\x00\xffnot msgpack", b"\x81\xa1v\x01", WorldState(
        tick=0, t_ns=0, pos=np.zeros((2, 2)), vel=np.zeros((2, 2)), alive=np.ones(2, bool),
        target=(0.0, 0.0, 0.0, 0.0)).encode()[:-3]]
    for payload in garbage:
        bus.put(keys.world_state, payload)
        time.sleep(0.06)  # a new 50 ms bucket each: only decoding can stop these from being drawn
    good = WorldState(tick=1, t_ns=10_000_000, pos=np.array([[10.0, 0.0], [-10.0, 0.0]]), vel=np.zeros((2, 2)),
                      alive=np.array([True, False]), target=(0.0, 0.0, 0.0, 0.0))
    bus.put(keys.world_state, good.encode())
    rec.close()
    msgs = list(read_messages(path))
    assert [m.data for m in msgs if m.topic == keys.world_state] == [*garbage, good.encode()]
    scenes = [json.loads(m.data) for m in msgs if m.topic == SCENE_TOPIC]
    assert len(scenes) == 1 and rec.scene.skipped == 4  # 3 states + 1 goal that do not decode
    robots = next(e for e in scenes[0]["entities"] if e["id"] == "robots")
    assert [s["color"]["r"] for s in robots["spheres"]] == [0.12, 0.84]  # alive, lost
    assert next(e for e in scenes[0]["entities"] if e["id"] == "formation")["lines"] == []  # goal 1 unknown


def test_scene_builder_decimates_on_the_receive_clock():
    keys = Keys("dec")
    sb = SceneBuilder(20.0)
    state = WorldState(tick=0, t_ns=0, pos=np.ones((3, 2)), vel=np.zeros((3, 2)), alive=np.ones(3, bool),
                       target=(0.0, 0.0, 0.0, 0.0)).encode()
    drawn = [sb.observe(keys.world_state, state, t_ms * 1_000_000) is not None for t_ms in range(0, 1000, 5)]
    assert sum(drawn) == 20
    assert sb.observe(keys.cmd(0), b"whatever", 0) is None
    check_against_schema(json.loads(sb.observe(keys.world_state, state, 5 * 10**9)[0]), scene_update_schema())


def test_split_options_parse_units_and_refuse_nonsense():
    parse_size, parse_duration = size(MIN_SPLIT_SIZE), duration(0, strict=True)  # as add_record_arguments
    assert parse_size("200000") == 200_000 and parse_size("200kB") == 200_000 and parse_size("50MB") == 50_000_000
    assert parse_size("1GiB") == 1 << 30 and parse_size("1.5k") == 1500
    assert parse_duration("30") == 30 and parse_duration("30s") == 30 and parse_duration("500ms") == 0.5
    assert parse_duration("2min") == 120 and parse_duration("1h") == 3600
    for bad in ("", "abc", "-5MB", "10 parsecs", "12", "0"):
        with pytest.raises(argparse.ArgumentTypeError) as err:
            parse_size(bad)
        assert "\n" not in str(err.value)
    for bad in ("", "soon", "0", "0s", "-1s", "1e999", "nan"):
        with pytest.raises(argparse.ArgumentTypeError) as err:
            parse_duration(bad)
        assert "\n" not in str(err.value)
    with pytest.raises(ValueError):
        McapLog(Path("/nonexistent-dir-never/x.mcap"), split_size=10)


def test_recover_refuses_missing_non_mcap_and_its_own_source(tmp_path, capsys):
    with pytest.raises(LogError) as err:
        recover(tmp_path / "missing.mcap", tmp_path / "out.mcap")
    assert "no such file" in str(err.value) and "\n" not in str(err.value)
    text = tmp_path / "notes.mcap"
    text.write_text("not an mcap file at all\n")
    with pytest.raises(LogError) as err:
        recover(text, tmp_path / "out.mcap")
    assert "not an MCAP file" in str(err.value) and "\n" not in str(err.value)
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogError) as err:  # a directory is read as one run's files: it has none
        recover(tmp_path / "empty", tmp_path / "out.mcap")
    assert "directory" in str(err.value)
    # a file torn mid-chunk, through the verb
    log = McapLog(tmp_path / "whole.mcap", {"swarm": "x"})
    for i in range(300):
        log.write("zenform/x/events", Event(t_ns=i, kind="k", source="s").encode(), 1_000 + i)
        if i % 100 == 99:
            log.flush()
    log.close()
    data = (tmp_path / "whole.mcap").read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError) as err:
        recover(torn, torn)
    assert "source" in str(err.value) and torn.read_bytes() == data[: len(data) // 2]
    parser = argparse.ArgumentParser(prog="zenform")
    register(parser.add_subparsers(dest="verb"))
    args = parser.parse_args(["recover", str(torn), "-o", str(tmp_path / "fixed.mcap")])
    assert args.func(args) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("recovered ") and "(truncated)" in line and "\n" not in line
    readable = len(list(read_messages(torn)))
    assert 0 < readable < 300 and f"recovered {readable} messages on 1 channel from" in line
    with open(tmp_path / "fixed.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == readable


def test_keep_existing_picks_the_first_free_name_beside_a_recording(tmp_path):
    from zenform.logs.recorder import free_path

    path = tmp_path / "run.mcap"
    assert free_path(path) == path  # nothing there: the file itself
    path.write_bytes(b"x")
    assert free_path(path) == tmp_path / "run.restart-1.mcap"
    (tmp_path / "run.restart-1.mcap").write_bytes(b"x")
    assert free_path(path) == tmp_path / "run.restart-2.mcap"
    # A split recording is taken when its first part is there (the name itself is never written).
    split = tmp_path / "split.mcap"
    split_path(split, 0).write_bytes(b"x")
    assert free_path(split) == split and free_path(split, split=True) == tmp_path / "split.restart-1.mcap"
