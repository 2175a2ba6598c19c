"""`zenform run` end to end: router, recorder, world and one OS process per robot over real Zenoh."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from protocol import Keys, open_session, zenoh_config
from tests.conftest import SCENARIOS, free_port, processes_matching, wait_until
from tests.integration.mcaplog import events, read_log, summary_counts
from world import load_scenario, reference_run

pytestmark = pytest.mark.integration

SUMMARY_KEYS = ["scenario", "robots", "ticks", "sim_time_s", "radial_error_max_m", "spacing_error_max_rad",
                "min_pair_distance_m", "initial_min_pair_distance_m", "order_violations", "convergence_time_s",
                "deadline_misses", "rejected_messages", "wall_time_s", "log_path"]


def run_scenario(procs, tmp: Path, scenario: str, swarm: str, *extra: str) -> tuple[dict, Path]:
    out = tmp / "out"
    summary_path = tmp / "summary.json"
    res = procs.run("run", str(SCENARIOS / scenario), "--out", str(out), "--summary-json", str(summary_path),
                    "--swarm", swarm, "--quiet", *extra)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "Traceback" not in res.stderr
    summary = json.loads(summary_path.read_text())
    assert list(summary)[:len(SUMMARY_KEYS)] == SUMMARY_KEYS
    assert not processes_matching(swarm), "a process of the run outlived it"
    return summary, Path(summary["log_path"])


def assert_paper_bounds(s: dict, radial_m: float = 0.07, spacing_rad: float = 0.10) -> None:
    assert s["radial_error_max_m"] <= radial_m, s
    assert s["spacing_error_max_rad"] <= spacing_rad, s
    assert s["order_violations"] == 0, s
    assert s["min_pair_distance_m"] >= 0.5 * s["initial_min_pair_distance_m"], s
    assert s["deadline_misses"] == 0, s
    assert s["ticks"] == 1000 and s["sim_time_s"] == pytest.approx(10.0)


@pytest.mark.parametrize("seed", [1, 3])
def test_uniform_circle_meets_paper_bounds(procs, tmp_path, swarm, seed):
    """The equality of real processes and reference_run, once a topology: on which the bounds of every
    scenario and seed are checked (tests/world/test_paper_bounds.py). Seed 3 runs in the old
    topology, a zenform router between all the others (the world is the router otherwise)."""
    extra = ["--separate-router"] if seed == 3 else []
    summary, log = run_scenario(procs, tmp_path, "uniform_circle.toml", swarm, "--seed", str(seed), *extra)
    assert (log.parent / "uniform-circle.logs" / "router.log").exists() == (seed == 3)
    assert_paper_bounds(summary)
    assert summary["robots"] == 9 and summary["rejected_messages"] == 0
    # the distributed run computes exactly what the same code computes in one process
    reference, _ = reference_run(load_scenario(SCENARIOS / "uniform_circle.toml", seed=seed))
    for key, value in reference.items():
        assert summary[key] == value, key
    if seed == 1:
        _assert_log_is_whole(log, swarm, summary)


def _assert_log_is_whole(log: Path, swarm: str, summary: dict) -> None:
    keys = Keys(swarm)
    msgs = read_log(log)
    counts = summary_counts(log)
    assert counts == {topic: len(p) for topic, p in msgs.items()}  # summary section agrees with the data
    evs = events(msgs, swarm)
    end = [e for e in evs if e.kind == "run_end"]
    assert len(end) == 1
    published = end[0].data["published"]
    assert sum(len(msgs.get(keys.sense(i), [])) for i in range(9)) == published["sense"] == 9 * 1000
    assert sum(len(msgs.get(keys.goal(i), [])) for i in range(9)) == published["goal"] == 9
    assert len(msgs[keys.world_state]) == published["world_state"] == 1001
    world_events = [e for e in evs if e.source == "world"]
    assert len(world_events) == published["event"]
    exits = {e.robot: e.data["published"]["cmd"] for e in evs if e.kind == "robot_exit"}
    assert sorted(exits) == list(range(9)), "every robot announced its exit before the recorder stopped"
    for i in range(9):
        assert len(msgs[keys.cmd(i)]) == exits[i] == 1000
    assert end[0].data["summary"]["radial_error_max_m"] == summary["radial_error_max_m"]


def test_lockstep_is_deterministic(procs, tmp_path, swarm, monkeypatch):
    """Two runs of one seed, robots exec'd in one and forked from the fork server in the other."""
    keys = Keys(swarm)
    logs = []
    for run, spawn in (("a", "exec"), ("b", "forkserver")):
        monkeypatch.setenv("ZENFORM_SPAWN", spawn)
        (tmp_path / run).mkdir()
        _, log = run_scenario(procs, tmp_path / run, "uniform_circle.toml", swarm, "--seed", "7", "--duration", "3")
        logs.append(read_log(log))
    a, b = logs
    compared = 0
    for topic in sorted(a):
        if topic.endswith(("/sense", "/cmd")) or topic == keys.world_state:
            assert a[topic] == b[topic], f"{topic} differs between two runs of one seed"
            compared += len(a[topic])
    assert compared == 9 * 300 * 2 + 301


def _bad_payloads() -> list[bytes]:
    import msgpack

    good_cmd = {"v": 1, "tick": 5, "t_ns": 0, "u": [0.0, 0.0]}
    good_sense = {"v": 1, "tick": 5, "t_ns": 0, "target": [1.0, 1.0, 0.0, 0.0], "next": None, "prev": None,
                  "target_vel": None}
    return [
        b"\x00\xffnot msgpack at all",
        msgpack.packb({**good_cmd, "u": [float("nan"), 0.0]}),
        msgpack.packb({**good_cmd, "tick": "five"}),
        msgpack.packb({**good_cmd, "v": 42}),
    ], [
        b"\x00\xffnot msgpack at all",
        msgpack.packb({**good_sense, "target": [float("nan"), 0.0, 0.0, 0.0]}),
        msgpack.packb({**good_sense, "tick": [5]}),
        msgpack.packb({**good_sense, "v": 42}),
    ]


def test_malformed_messages_from_outside_are_rejected_counted_logged(procs, tmp_path, swarm):
    """An outside client publishes garbage on robot 3's cmd and sense keys during a run."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "out"
    summary_path = tmp_path / "summary.json"
    run = procs.start("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(out), "--listen", endpoint,
                      "--summary-json", str(summary_path), "--swarm", swarm, "--quiet", "--duration", "20",
                      name="run")
    keys = Keys(swarm)
    states: list[int] = []
    bad_cmds, bad_senses = _bad_payloads()
    with open_session(zenoh_config(connect=[endpoint])) as session:
        # world/state flows only while the run is on (this client may connect after run_start)
        session.declare_subscriber(keys.world_state, lambda s: states.append(1))
        assert wait_until(lambda: len(states) > 10, 60), "the run never started"
        cmd_pub = session.declare_publisher(keys.cmd(3))
        sense_pub = session.declare_publisher(keys.sense(3))
        for payload in bad_cmds:
            cmd_pub.put(payload)
        for payload in bad_senses:
            sense_pub.put(payload)
        time.sleep(0.5)
    assert run.wait(120) == 0, (tmp_path / "run-0.log").read_text()[-3000:]
    summary = json.loads(summary_path.read_text())
    assert summary["rejected_messages"] == len(bad_cmds) + len(bad_senses)
    assert summary["radial_error_max_m"] <= 0.07 and summary["order_violations"] == 0
    log = read_log(Path(summary["log_path"]))
    rejected = [e for e in events(log, swarm) if e.kind == "rejected_message"]
    assert sum(e.data["count"] for e in rejected) == 8
    assert {e.source for e in rejected} == {"world", "robot-3"}
    assert any("cmd.u[0]: not finite" in e.detail for e in rejected)
    assert any("unknown version 42" in e.detail for e in rejected if e.source == "robot-3")
    # the garbage itself is in the log too: a recorder loses nothing
    assert sum(p in log[keys.cmd(3)] for p in bad_cmds) == len(bad_cmds)


def test_a_world_that_dies_ends_the_run_without_hanging(procs, tmp_path, swarm):
    """The world is the run's router: SIGKILLed mid-run, it takes the links down, and the launcher
    must still stop the robots and the recorder, say what happened, and leave no process behind."""
    import os
    import signal

    out = tmp_path / "out"
    run = procs.start("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(out), "--duration", "120",
                      "--swarm", swarm, "--quiet", name="run")
    mcap = out / "uniform-circle.mcap"
    assert wait_until(lambda: mcap.exists() and mcap.stat().st_size > 100_000, 120), "the run never started"
    (world,) = [int(ln.split()[0]) for ln in processes_matching(swarm) if " world " in ln]
    os.kill(world, signal.SIGKILL)
    assert run.wait(60) == 1
    err = (tmp_path / "run-0.log").read_text()
    assert "zenform: error: the world failed" in err and "Traceback" not in err
    assert wait_until(lambda: not processes_matching(swarm), 10), processes_matching(swarm)
