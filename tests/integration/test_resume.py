"""A world that crashes and comes back: SIGKILL the world mid-run, a new one resumes from the
last state its log holds (`zenform world --resume`, `zenform run --restart-world on-failure`),
and the robots, never restarted, carry on to the formation."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SCENARIOS, free_port, processes_matching, wait_until
from tests.inproc import one_clean_line, run_main
from world.scenario.file import load_scenario
from zenform.logs.multi import load_runs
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
    # 15 s of the paper's uniform circle, lockstep: the world is SIGKILLed at tick 600 or later.
    p, out = _start_run(procs, tmp_path, SCENARIOS / "uniform_circle.toml", swarm, "--duration", "15")
    first_log = out / "uniform-circle.mcap"
    _kill_world_at(swarm, first_log, 600)
    summary, stderr = _finish(procs, p, tmp_path, swarm)
    assert "the world died (exit code -9)" in stderr
    resumed_log = out / "uniform-circle.resumed-1.mcap"
    assert summary["log_paths"] == [str(first_log), str(resumed_log)]
    assert summary["ticks"] == 1500 and summary["resumed_at_tick"] >= 600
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
    assert b.states[-1].tick == 1500 and len(b.events_of("run_end")) == 1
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
    sc = str(SCENARIOS / "uniform_circle.toml")
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("not a recording\n")
    cases = [
        ((sc, "--duration", "1", "--resume", str(not_mcap), "--swarm", swarm), "not an MCAP file"),
        ((sc, "--duration", "1", "--resume", str(log), "--swarm", "another"), f"a run of swarm '{swarm}'"),
        ((sc, "--duration", "1", "--resume", str(log), "--swarm", swarm, "--seed", "7"),
         "a run of another scenario (seed: 1 there, 7 here)"),
        ((str(SCENARIOS / "spiral.toml"), "--resume", str(log), "--swarm", swarm), "a run of another scenario"),
        ((sc, "--duration", "1", "--resume", str(log), "--swarm", swarm), "its run ended"),
        ((sc, "--resume", str(tmp_path / "nothing.mcap"), "--swarm", swarm), "no such file"),
    ]
    for argv, expected in cases:
        # Refused before connecting: no router is given, and none is needed to say no. In-process
        # (zenform.cli.main): the real run above made the log; the refusals need no process of their own.
        one_clean_line(*run_main(["world", *argv, "--connect", "tcp/127.0.0.1:1"]), expected)


# --- by hand: the world killed, the recorder and the robots left running -------------------------


def _by_hand(procs, tmp: Path, swarm: str, scenario: Path, log: Path) -> tuple[list[str], subprocess.Popen,
                                                                               list[subprocess.Popen]]:
    """The roles as docs/running.md starts them by hand: a router, a recorder writing `log`, the
    robots; returns the clients' link arguments, the recorder and the robots."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, "--swarm", swarm, "--lease-ms", "1000", name="router")
    recorder = procs.start("record", *common, "-o", str(log), name="recorder")
    robots = [procs.start("robot", "--id", str(i), *common, name=f"robot{i}")
              for i in range(load_scenario(scenario).count)]
    return common, recorder, robots


def _world(procs, scenario: Path, common: list[str], tmp: Path, name: str, *extra: str) -> subprocess.Popen:
    return procs.start("world", str(scenario), *common, "--wait-recorder", "--summary-json",
                       str(tmp / f"{name}.json"), *extra, name=name)


def _text(p: subprocess.Popen) -> str:
    p.log_file.flush()  # type: ignore[attr-defined]
    return Path(p.log_file.name).read_text(errors="replace")  # type: ignore[attr-defined]


def _kill_at(world: subprocess.Popen, log: Path, tick: int) -> None:
    assert wait_until(lambda: world.poll() is None and _last_tick(log) >= tick, 120, 0.3), \
        f"the run never reached tick {tick}: {_text(world)[-2000:]}"
    os.killpg(world.pid, signal.SIGKILL)
    world.wait(10)


def _other_readers_agree(log: Path, messages: int) -> None:
    """The finished file read by readers other than zenform's own scan: mcap's Python reader
    through the file's summary and index, and Foxglove's `@mcap/core` (CRCs checked)."""
    from mcap.reader import make_reader

    from tests.ts_reader import ts_read

    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == messages
        assert sum(1 for _ in reader.iter_messages()) == messages
    (seen,) = ts_read(log)
    assert seen["messages"] == messages and seen["chunk_crcs_checked"] == seen["chunks"], seen


def test_world_killed_resumes_from_the_file_its_recorder_still_writes(procs, tmp_path, swarm):
    scenario = SCENARIOS / "uniform_circle.toml"
    log = tmp_path / "live.mcap"
    common, recorder, robots = _by_hand(procs, tmp_path, swarm, scenario, log)
    first = _world(procs, scenario, common, tmp_path, "world1", "--duration", "15")
    _kill_at(first, log, 600)
    # The recorder and the robots stay up; a new world resumes from the file being written.
    assert recorder.poll() is None and all(r.poll() is None for r in robots)
    second = _world(procs, scenario, common, tmp_path, "world2", "--duration", "15", "--resume", str(log))
    assert second.wait(240) == 0, _text(second)[-3000:]
    said = _text(second)
    assert "Traceback" not in said
    m = re.search(r"resuming \S+ at tick (\d+) of 1500 \(an open log", said)
    assert m, said[-2000:]
    k = int(m.group(1))
    summary = json.loads((tmp_path / "world2.json").read_text())
    assert summary["ticks"] == 1500 and summary["resumed_at_tick"] == k >= 600
    assert summary["radial_error_max_m"] <= 0.07 and summary["spacing_error_max_rad"] <= 0.10, summary
    assert summary["order_violations"] == 0
    for r in robots:
        procs.stop(r)
    assert procs.stop(recorder, 30) == 0, _text(recorder)[-2000:]

    # One file, closed cleanly, holds both worlds' parts, read as one run with a world seam.
    run = load_runs([log], cmds=True)
    assert run.complete and len(run.events_of("run_start")) == 2 and len(run.events_of("run_end")) == 1
    seams = [s for s in run.seams if s.kind == "world"]
    assert len(seams) == 1 and seams[0].tick_after == k, [s.describe() for s in run.seams]
    ticks = [s.tick for s in run.states]
    at = ticks.index(k)  # the crashed world's last state: it ran nothing past the resumed tick
    assert ticks[: at + 1] == list(range(k + 1)) and ticks[at + 1:] == list(range(k, 1501)), (k, ticks[at - 2: at + 3])
    assert np.array_equal(run.states[at].pos, run.states[at + 1].pos)
    assert np.array_equal(run.states[at].vel, run.states[at + 1].vel)
    # No robot ran ahead of the resumed tick: nothing was answered the crashed world that the
    # resumed one did not pick up from (each robot's commands go up to k, then start again at k;
    # or up to k - 1 only, when the world died before that robot's answer to tick k reached the bus).
    for rid, cmds in run.cmds.items():
        t = [c.tick for c in cmds]
        back = next((i for i in range(1, len(t)) if t[i] <= t[i - 1]), None)
        if back is None:
            assert k in t and all(x < k for x in t[: t.index(k)]), (rid, k, t[:3], t[-3:])
        else:
            assert t[back - 1] <= k and t[back] == k, (rid, t[back - 2: back + 2])
    start = run.events_of("run_start")[1].data["resumed_from"]
    assert start["log"] == str(log) and start["tick"] == k and start["gap_s"] > 0
    print(f"live: resumed at tick {k} (the crashed world's last state: tick {ticks[at]}), gap {start['gap_s']} s, "
          f"radial error max {summary['radial_error_max_m']} m, spacing {summary['spacing_error_max_rad']} rad")
    err = np.abs(np.linalg.norm(np.stack([s.pos for s in run.states[at + 1:]]), axis=2) - 100.0)
    assert np.max(err[-1]) < 0.01, float(np.max(err[-1]))

    info = procs.run("info", str(log), timeout=120)
    assert info.returncode == 0, info.stderr
    assert f"world resumed at tick {k}" in info.stdout, info.stdout
    if importlib.util.find_spec("matplotlib") is not None:
        figures = tmp_path / "plots"
        plot = procs.run("plot", str(log), "--out", str(figures), "--quiet", timeout=180)
        assert plot.returncode == 0 and list(figures.glob("*.png")), plot.stderr
    _other_readers_agree(log, sum(run.counts.values()))


def test_world_and_recorder_killed_resumes_from_the_truncated_file(procs, tmp_path, swarm):
    # Two recorders: the one killed with the world leaves `cut.mcap` truncated; the other, left
    # running, has every tick the crashed world ran, and records the resumed world too.
    scenario = SCENARIOS / "uniform_circle.toml"
    log = tmp_path / "cut.mcap"
    common, recorder, robots = _by_hand(procs, tmp_path, swarm, scenario, log)
    whole = tmp_path / "whole.mcap"
    witness = procs.start("record", *common, "-o", str(whole), name="witness")
    first = _world(procs, scenario, common, tmp_path, "world1", "--duration", "15")
    _kill_at(first, log, 400)
    os.killpg(recorder.pid, signal.SIGKILL)
    recorder.wait(10)
    kept = _last_tick(log)  # what the killed recorder had flushed
    assert kept >= 400 and not load_run(log).complete
    second = _world(procs, scenario, common, tmp_path, "world2", "--duration", "15", "--resume", str(log))
    assert second.wait(240) == 0, _text(second)[-3000:]
    assert f"at tick {kept} of 1500 (an open log" in _text(second)
    summary = json.loads((tmp_path / "world2.json").read_text())
    assert summary["ticks"] == 1500 and summary["resumed_at_tick"] == kept
    assert summary["radial_error_max_m"] <= 0.07 and summary["spacing_error_max_rad"] <= 0.10, summary
    assert summary["order_violations"] == 0
    for r in robots:
        procs.stop(r)
    assert procs.stop(witness, 30) == 0
    run = load_runs([whole])
    seams = [s for s in run.seams if s.kind == "world"]
    assert len(seams) == 1 and seams[0].tick_after == kept, [s.describe() for s in run.seams]
    ticks = [s.tick for s in run.states]
    back = next(i for i in range(1, len(ticks)) if ticks[i] <= ticks[i - 1])
    died_at = ticks[back - 1]  # the crashed world's last tick, as the recorder left running has it
    # The killed recorder lost at most what it had not flushed: the resumed world ran those ticks
    # again, and the robots, whose laws were ahead, answered them (a sense from before a law's
    # clock neither integrates nor moves it back).
    assert kept <= died_at and ticks[back:] == list(range(kept, 1501))
    print(f"truncated: resumed at tick {kept}, the crashed world's last tick {died_at} "
          f"({died_at - kept} ticks run again), radial error max {summary['radial_error_max_m']} m, "
          f"spacing {summary['spacing_error_max_rad']} rad")
    info = procs.run("info", str(whole), timeout=120)
    assert info.returncode == 0 and f"world resumed at tick {kept}" in info.stdout, info.stdout + info.stderr


def test_resume_refuses_a_log_whose_world_still_runs(procs, tmp_path, swarm):
    sc = (SCENARIOS / "uniform_circle.toml").read_text()
    sc = sc.replace('mode = "lockstep"', 'mode = "realtime"').replace("tick_hz = 100", "tick_hz = 50")
    scenario = tmp_path / "rt.toml"
    scenario.write_text(sc)
    log = tmp_path / "live.mcap"
    common, _recorder, _robots = _by_hand(procs, tmp_path, swarm, scenario, log)
    world = _world(procs, scenario, common, tmp_path, "world1", "--duration", "120")
    assert wait_until(lambda: _last_tick(log) >= 50, 60, 0.3), _text(world)[-2000:]
    r = procs.run("world", str(scenario), "--duration", "120", "--resume", str(log), "--swarm", swarm,
                  "--connect", "tcp/127.0.0.1:1", timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "world states are still being recorded into it" in lines[0], r.stderr
    assert world.poll() is None  # the running world was left alone
