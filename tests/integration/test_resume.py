"""A world that crashes and comes back: SIGKILL the world mid-run, a new one resumes from the
last state its log holds (`zenform world --resume`, `zenform run --restart-world on-failure`),
and the robots, never restarted, carry on to the formation."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SCENARIOS, processes_matching, wait_until
from zenform.logs.reader import load_run, read_messages
from zenform.logs.resim import resimulate

pytestmark = pytest.mark.integration


def _world_pid(swarm: str) -> int | None:
    for line in processes_matching(swarm):
        pid, _, cmd = line.partition(" ")
        if re.search(r"-m zenform world ", cmd):
            return int(pid)
    return None


def _last_tick(log: Path) -> int:
    """The newest world state the (still open) recording has on disk; -1 if none yet."""
    tick = -1
    try:
        for msg in read_messages(log):
            if msg.topic.endswith("/world/state"):
                tick += 1
    except Exception:  # the recorder has not written the file's head yet
        return -1
    return tick


def _kill_world_at(swarm: str, log: Path, tick: int, timeout: float = 60.0) -> int:
    """SIGKILL the run's world once its log holds tick `tick`; its pid."""
    assert wait_until(lambda: _world_pid(swarm) is not None and _last_tick(log) >= tick, timeout, 0.2), \
        f"the run never reached tick {tick}"
    pid = _world_pid(swarm)
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    return pid


def _start_run(procs, tmp: Path, scenario: Path, swarm: str, *extra: str) -> tuple[subprocess.Popen, Path]:
    out = tmp / "out"
    p = procs.start("run", str(scenario), "--out", str(out), "--summary-json", str(tmp / "summary.json"),
                    "--swarm", swarm, "--quiet", "--restart-world", "on-failure", *extra, name="run")
    return p, out


def _finish(procs, p: subprocess.Popen, tmp: Path, swarm: str) -> tuple[dict, str]:
    assert p.wait(180) == 0, (tmp / "run-0.log").read_text()[-3000:]
    stderr = (tmp / "run-0.log").read_text()
    assert "Traceback" not in stderr
    assert not processes_matching(swarm), "a process of the run outlived it"
    return json.loads((tmp / "summary.json").read_text()), stderr


def test_lockstep_world_killed_mid_run_resumes_and_both_logs_resim(procs, tmp_path, swarm):
    # 30 s of the paper's uniform circle, lockstep: the world is SIGKILLed at tick 600 or later.
    p, out = _start_run(procs, tmp_path, SCENARIOS / "uniform_circle.toml", swarm, "--duration", "30")
    first_log = out / "uniform-circle.mcap"
    _kill_world_at(swarm, first_log, 600)
    summary, stderr = _finish(procs, p, tmp_path, swarm)
    assert "the world died (exit code -9)" in stderr
    resumed_log = out / "uniform-circle.resumed-1.mcap"
    assert summary["log_paths"] == [str(first_log), str(resumed_log)]
    assert summary["ticks"] == 3000 and summary["resumed_at_tick"] >= 600
    assert summary["radial_error_max_m"] <= 0.07 and summary["spacing_error_max_rad"] <= 0.10, summary
    assert summary["order_violations"] == 0 and summary["deadline_misses"] == 0

    a, b = load_run(first_log, cmds=True), load_run(resumed_log, cmds=True)
    assert a.complete and b.complete  # the launcher stopped the first recorder cleanly
    assert not a.events_of("run_end")  # the killed world never ended its run
    start = b.events_of("run_start")[0].data["resumed_from"]
    k = start["tick"]
    assert start["log"] == str(first_log) and start["gap_s"] > 0
    # It takes over at the last state the log holds, exactly: positions and velocities.
    assert k == a.states[-1].tick >= 600 and b.states[0].tick == k
    assert np.array_equal(a.states[-1].pos, b.states[0].pos)
    assert np.array_equal(a.states[-1].vel, b.states[0].vel)
    # The same robot processes carry on: the slots' holders are those of the first world.
    holders = {e.robot: e.data["inc"] for e in a.events_of("robot_ready")}
    assert {e.robot: e.data["inc"] for e in b.events_of("robot_ready")} == holders
    assert b.states[-1].tick == 3000 and len(b.events_of("run_end")) == 1
    # Nothing diverged across the gap: every robot stays near its circle from the resume on.
    # (The kill lands at tick 600 or a little later, where the radial error is still 1-1.6 m: the
    # bound is what it was at the resume, never more, and the run ends converged.)
    err = np.abs(np.linalg.norm(np.stack([s.pos for s in b.states]), axis=2) - 100.0)
    assert np.max(err) <= max(1.0, 1.2 * np.max(err[0])), (float(np.max(err)), float(np.max(err[0])))
    assert np.max(err[-1]) < 0.01, float(np.max(err[-1]))
    # Each lockstep log reproduces bit for bit: the first from the scenario's start, the
    # resumed one from its first state, with the resumed segment of the random streams.
    for run in (a, b):
        res = resimulate(run)
        assert res.identical, (run.path, res)


def test_realtime_robots_wait_out_the_gap(procs, tmp_path, swarm):
    sc = (SCENARIOS / "uniform_circle.toml").read_text()
    sc = sc.replace('mode = "lockstep"', 'mode = "realtime"').replace("tick_hz = 100", "tick_hz = 50")
    scenario = tmp_path / "rt.toml"
    scenario.write_text(sc)
    p, out = _start_run(procs, tmp_path, scenario, swarm)
    first_log = out / "uniform-circle.mcap"
    _kill_world_at(swarm, first_log, 200)
    summary, stderr = _finish(procs, p, tmp_path, swarm)
    assert summary["ticks"] == 500 and summary["order_violations"] == 0
    assert summary["radial_error_max_m"] <= 0.07 and summary["spacing_error_max_rad"] <= 0.10, summary
    a, b = load_run(first_log, cmds=True), load_run(out / "uniform-circle.resumed-1.mcap", cmds=True)
    last_a = a.state_log_ns[-1]
    # While no world ran, no robot sent a command (they get no sensing, they send nothing) ...
    for cmds in b.cmds.values():
        assert all(c.tick >= b.states[0].tick for c in cmds)
    assert max(a.last_log_ns.get(f"zenform/{swarm}/robot/{i}/cmd", 0) for i in range(9)) <= last_a + 200_000_000
    # ... and each robot's process, never restarted, answers the resumed world.
    assert {e.robot for e in b.events_of("robot_ready")} == set(range(9))
    assert len(b.events_of("robot_exit")) == 9


def test_resume_refuses_logs_it_cannot_take_over(procs, tmp_path, swarm):
    out = tmp_path / "out"
    res = procs.run("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(out), "--swarm", swarm,
                    "--duration", "1", "--quiet")
    assert res.returncode == 0, res.stderr
    log = out / "uniform-circle.mcap"
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    sc = str(SCENARIOS / "uniform_circle.toml")
    cases = [
        ((sc, "--duration", "1", "--resume", str(truncated), "--swarm", swarm), "truncated"),
        ((sc, "--duration", "1", "--resume", str(log), "--swarm", "another"), f"a run of swarm '{swarm}'"),
        ((sc, "--duration", "1", "--resume", str(log), "--swarm", swarm, "--seed", "7"),
         "a run of another scenario (seed: 1 there, 7 here)"),
        ((str(SCENARIOS / "spiral.toml"), "--resume", str(log), "--swarm", swarm), "a run of another scenario"),
        ((sc, "--duration", "1", "--resume", str(log), "--swarm", swarm), "its run ended"),
        ((sc, "--resume", str(tmp_path / "nothing.mcap"), "--swarm", swarm), "no such file"),
    ]
    for argv, expected in cases:
        # Refused before connecting: no router is given, and none is needed to say no.
        r = procs.run("world", *argv, "--connect", "tcp/127.0.0.1:1", timeout=30)
        assert r.returncode == 2, (argv, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], (argv, r.stderr)
