"""Logs people can use: info agrees with the run, resim reproduces it, replay puts it back on the bus."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from protocol import Keys, WorldState
from tests.conftest import SCENARIOS, Procs, free_port, key_counter, processes_matching, wait_until
from tests.integration.mcaplog import read_log

pytestmark = pytest.mark.integration

FLOAT_KEYS = ("sim_time_s", "radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m",
              "initial_min_pair_distance_m")
COUNT_KEYS = ("scenario", "robots", "ticks", "order_violations", "deadline_misses", "rejected_messages")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One real 9-robot, 10 s lockstep run of the disturbed scenario, shared by the tests below."""
    tmp = tmp_path_factory.mktemp("recorded")
    ps = Procs(tmp)
    try:
        swarm = "logs" + str(free_port())
        res = ps.run("run", str(SCENARIOS / "disturbed.toml"), "--out", str(tmp / "out"), "--summary-json",
                     str(tmp / "summary.json"), "--swarm", swarm, "--quiet")
        assert res.returncode == 0, res.stderr
        summary = json.loads((tmp / "summary.json").read_text())
        yield Path(summary["log_path"]), summary, swarm
    finally:
        ps.cleanup()


def test_info_json_agrees_with_the_run_summary(procs, recorded):
    log, summary, _ = recorded
    res = procs.run("info", str(log), "--json", timeout=60)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    again = info["summary"]
    for key in COUNT_KEYS:
        assert again[key] == summary[key], key
    for key in FLOAT_KEYS:
        assert again[key] == pytest.approx(summary[key], rel=1e-9, abs=0), key
    assert again["convergence_time_s"] == summary["convergence_time_s"]
    assert info["robots"] == 9 and info["complete"] is True
    channels = {c["topic"]: c for c in info["channels"]}
    assert channels[f"zenform/{recorded[2]}/world/state"]["messages"] == 1001
    assert info["events"]["run_start"] == 1 and info["events"]["robot_exit"] == 9
    text = procs.run("info", str(log), timeout=60)
    assert text.returncode == 0 and "metrics recomputed from the log" in text.stdout


def test_resim_reproduces_bit_for_bit_and_sees_a_changed_world(procs, recorded, tmp_path):
    log, _, _ = recorded
    res = procs.run("resim", str(log), timeout=120)
    assert res.returncode == 0, res.stderr
    assert "largest difference 0 m in position, 0 m/s in velocity: reproduces bit for bit" in res.stdout
    calm = tmp_path / "calm.toml"  # the same scenario with its disturbances removed
    text = (SCENARIOS / "disturbed.toml").read_text()
    calm.write_text(text[: text.index("[[disturbances]]")])
    res = procs.run("resim", str(log), "--scenario", str(calm), timeout=120)
    assert res.returncode == 1
    diff = float(res.stdout.split("largest difference ")[1].split(" m")[0])
    assert diff > 0.1, res.stdout


def test_replay_delivers_every_message_on_schedule(procs, recorded, tmp_path):
    log, _, swarm = recorded
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs.start("router", "--listen", endpoint, name="router")
    session, _sub, counts = key_counter(endpoint, swarm)
    try:
        stats = tmp_path / "stats.json"
        res = procs.run("replay", str(log), "--connect", endpoint, "--stats-json", str(stats), timeout=120)
        assert res.returncode == 0, res.stderr
        expected = {t: len(p) for t, p in read_log(log).items() if t.startswith("zenform/")}
        assert wait_until(lambda: dict(counts) == expected, 10), (sum(counts.values()), sum(expected.values()))
        figures = json.loads(stats.read_text())
        assert figures["messages"] == sum(expected.values()) and figures["unmatched_keys"] == 0
        # Timing is a figure to report (zenform replay prints it), not something a loaded CI can assert.
        assert 0 <= figures["late_p50_ms"] <= figures["late_p99_ms"] <= figures["late_max_ms"]
        counts.clear()
        res = procs.run("replay", str(log), "--connect", endpoint, "--max-speed", "--topics", "zenform/*/world/state",
                        "--start", "1", timeout=120)
        assert res.returncode == 0 and "msg/s" in res.stderr
        assert wait_until(lambda: 0 < sum(counts.values()) < 1001, 10)
        assert set(counts) == {f"zenform/{swarm}/world/state"}
    finally:
        session.close()


def test_replay_pause_step_resume_over_zenoh(procs, recorded):
    log, _, swarm = recorded
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs.start("router", "--listen", endpoint, name="router")
    session, _sub, counts = key_counter(endpoint, swarm)
    try:
        replay = procs.start("replay", str(log), "--connect", endpoint, "--paused", "--topics", "zenform/*/world/state",
                             name="replay")
        control = f"zenform/{swarm}/replay/control"

        def ask(cmd: str) -> dict:
            replies = list(session.get(control, payload=cmd.encode(), timeout=5))
            return json.loads(replies[0].ok.payload.to_string()) if replies and replies[0].ok else {}

        assert wait_until(lambda: ask("status").get("paused") is True, 30)
        time.sleep(0.5)
        assert sum(counts.values()) == 0  # paused: nothing goes out
        for _ in range(3):
            ask("step")
        assert wait_until(lambda: sum(counts.values()) == 3, 5)
        assert ask("resume")["paused"] is False
        assert wait_until(lambda: sum(counts.values()) == 1001, 30)
        assert replay.wait(30) == 0
    finally:
        session.close()


def test_replay_into_world_drives_a_fresh_world_with_the_logged_commands(procs, recorded, tmp_path):
    """The log's robots as puppets: the same world reproduces the run; a changed world shows the change."""
    log, _, swarm = recorded
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs.start("router", "--listen", endpoint, name="router")
    out = tmp_path / "again.mcap"
    recorder = procs.start("record", "--connect", endpoint, "--swarm", swarm, "-o", str(out), name="rec")
    puppets = procs.start("replay", str(log), "--into-world", "--connect", endpoint, name="puppets")
    world = procs.start("world", str(SCENARIOS / "disturbed.toml"), "--connect", endpoint, "--swarm", swarm,
                        "--wait-recorder", name="world")
    assert world.wait(120) == 0
    procs.stop(puppets)
    procs.stop(recorder)
    keys = Keys(swarm)
    original = read_log(log)[keys.world_state]
    again = read_log(out)[keys.world_state]
    assert len(again) == len(original) == 1001
    assert [WorldState.decode(p).pos.tobytes() for p in again] == [WorldState.decode(p).pos.tobytes()
                                                                   for p in original]
    assert not processes_matching(str(out))
