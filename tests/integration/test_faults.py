"""Faults and latency, as real runs: what the law survives and what the tool reports."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from protocol.control import BabbleReport, FaultAck
from tests.conftest import SCENARIOS
from tests.integration.mcaplog import events, read_log
from zenform.logs.reader import load_run
from zenform.logs.resim import resimulate

pytestmark = pytest.mark.integration


def run(procs, tmp: Path, scenario: Path, *extra: str, swarm: str) -> tuple[dict, list, str]:
    res = procs.run("run", str(scenario), "--out", str(tmp / "out"), "--summary-json", str(tmp / "s.json"),
                    "--swarm", swarm, "--quiet", *extra, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((tmp / "s.json").read_text())
    return summary, events(read_log(Path(summary["log_path"])), swarm), res.stderr


def edited(tmp: Path, source: str, *replacements: tuple[str, str], append: str = "") -> Path:
    text = (SCENARIOS / source).read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp / source
    path.write_text(text + append)
    return path


# Its first 12 s (the file's 20): radial 0.016 m and spacing 0.0008 rad then (reference_run, the
# same run bit for bit), an order of magnitude and more inside the bounds.
def test_lossy_links_still_converge(procs, tmp_path, swarm):
    s, evs, _ = run(procs, tmp_path, SCENARIOS / "lossy_links.toml", "--duration", "12", swarm=swarm)
    assert s["radial_error_max_m"] <= 0.2 and s["spacing_error_max_rad"] <= 0.1, s
    assert s["order_violations"] == 0 and s["deadline_misses"] == 0
    assert [e.data["fault_kind"] for e in evs if e.kind == "fault_start"] == ["delay", "drop"]
    assert resimulate(load_run(s["log_path"], cmds=True)).identical  # faults are deterministic from the seed


DELAY = """
[[faults]]
kind = "delay"
delay_ms = {ms}
start_s = 0.0
"""


# The two cases within the margin are figures of reference_run (tests/world/test_fault_figures.py,
# all three cases there); the divergent one stays a real run: warned on stderr, divergence logged.
# 15 s: its divergence is logged at t = 10.0 s (reference_run: a lockstep run, bit for bit).
@pytest.mark.parametrize(("ms", "k", "diverges"), [(450, 1.0, True)])
def test_delay_margin(procs, tmp_path, swarm, ms, k, diverges):
    path = edited(tmp_path, "uniform_circle.toml", ("duration_s = 10.0", "duration_s = 15.0"),
                  ("k_r = 1.0\nk_theta = 1.0", f"k_r = {k}\nk_theta = {k}"), append=DELAY.format(ms=ms))
    s, evs, stderr = run(procs, tmp_path, path, swarm=swarm)
    if diverges:
        assert "outside the margin k·delay < 0.36" in stderr  # warned before anything started
        assert s["divergence_events"] >= 1
        assert any(e.kind == "divergence" for e in evs)
    else:
        assert "warning" not in stderr
        assert s["divergence_events"] == 0
        assert s["radial_error_max_m"] <= 0.07 and s["spacing_error_max_rad"] <= 0.1, s
        assert s["order_violations"] == 0


# lost_policy = "hold": tests/world/test_memory_swarm.py (the same scenario and checks, in memory,
# the faults carried out by the real ProcessFaults); here `zenform run` carries them out. Its first
# 20 s, as there (the kill at 3 s, the return at 6 s, then 14 s to reconverge): radial 0.0000 m and
# spacing 0.0007 rad at 20 s in memory (0.003 m and 0.008 rad at 15 s), bounds 0.1.
@pytest.mark.parametrize("policy", ["remove"])
def test_killed_robot_is_lost_then_restarted_and_the_swarm_reconverges(procs, tmp_path, swarm, policy):
    path = edited(tmp_path, "kill_and_restart.toml", ('lost_policy = "remove"', f'lost_policy = "{policy}"'),
                  ("duration_s = 40.0", "duration_s = 20.0"))
    s, evs, _ = run(procs, tmp_path, path, swarm=swarm)
    lost = [e for e in evs if e.kind == "robot_lost"]
    back = [e for e in evs if e.kind == "robot_alive"]
    assert [e.robot for e in lost] == [3] and [e.robot for e in back] == [3]
    assert 0 <= lost[0].t_ns * 1e-9 - 3.0 <= 0.5  # the loss is logged within 0.5 s of the kill
    assert 6.0 <= back[0].t_ns * 1e-9 <= 6.5
    assert s["ticks"] == 2000 and s["robots_lost"] == 1
    assert s["safety_violations"] == 0 and s["order_violations"] == 0  # no collision
    assert s["radial_error_max_m"] <= 0.1 and s["spacing_error_max_rad"] <= 0.1, s
    if policy == "remove":  # the neighbours closed the gap: their goals were re-sent twice (loss, return)
        changed = [e for e in evs if e.kind == "goals_changed"]
        assert [sorted(e.data["robots"]) for e in changed] == [[2, 4], [2, 4]]
    ready = [e for e in evs if e.kind == "robot_ready" and e.robot == 3]
    assert [e.data["inc"] for e in ready] == ["3.0", "3.1"]  # a new process took the slot
    assert resimulate(load_run(s["log_path"], cmds=True)).identical


FREEZE = """
[[faults]]
kind = "freeze"
robots = [5]
start_s = 2.0
end_s = 4.0
"""


def test_frozen_robot_is_detected_and_rejoins(procs, tmp_path, swarm):
    path = edited(tmp_path, "uniform_circle.toml", append=FREEZE)
    s, evs, _ = run(procs, tmp_path, path, swarm=swarm)
    kinds = [(e.kind, e.robot) for e in evs if e.kind in ("robot_lost", "robot_alive")]
    assert kinds == [("robot_lost", 5), ("robot_alive", 5)]
    assert s["ticks"] == 1000  # the run went on
    # The world waited at most one deadline: the lease (1 s) ends the wait for a frozen robot.
    assert s["deadline_misses"] <= 1
    # What the world did with the robot's late and returning answers is in the log: it replays exactly.
    assert resimulate(load_run(s["log_path"], cmds=True)).identical


BABBLE = """
[[faults]]
kind = "babble"
robots = [2]
start_s = 1.0
end_s = 6.0
"""


def test_babbling_robot_is_rejected_and_moves_nobody(procs, tmp_path, swarm):
    path = edited(tmp_path, "uniform_circle.toml", append=BABBLE)
    s, evs, _ = run(procs, tmp_path, path, swarm=swarm)
    # The babbler's own count, from the BabbleReport it put as it stopped (recorded like every message).
    reports = [BabbleReport.decode(p) for p in read_log(Path(s["log_path"])).get(f"zenform/{swarm}/robot/2/babbled", [])]
    assert len(reports) == 1 and reports[0].robot == 2, reports
    babbled = reports[0].sent
    assert babbled > 100
    assert s["rejected_messages"] == babbled  # every one refused, and counted
    assert s["radial_error_max_m"] <= 0.07 and s["order_violations"] == 0
    # The world applied exactly the real robots' commands: re-simulating with those reproduces it.
    assert resimulate(load_run(s["log_path"], cmds=True)).identical


# 12 s at 50 Hz: every tick run; converged by then (radial 0.009 m, spacing 0.003 rad at 12 s in the
# lockstep reference_run at 50 Hz; 0.011 m and 0.003 rad in real runs here, beside other load too).
def test_realtime_mode_reports_jitter_and_command_age(procs, tmp_path, swarm):
    path = edited(tmp_path, "uniform_circle.toml", ('mode = "lockstep"', 'mode = "realtime"'),
                  ("tick_hz = 100", "tick_hz = 50"), ("duration_s = 10.0", "duration_s = 12.0"))
    s, _, _ = run(procs, tmp_path, path, swarm=swarm)
    assert s["ticks"] == 600
    assert s["tick_jitter_p99_ms"] is not None and s["command_age_p99_ms"] is not None
    assert s["radial_error_max_m"] <= 0.07 and s["spacing_error_max_rad"] <= 0.1, s
    assert s["order_violations"] == 0


# test_order_counterexample_needs_damping: tests/world/test_fault_figures.py (reference_run);
# test_bad_fault_plan_is_refused_before_anything_starts: tests/zenform_tests/test_cli_errors.py.


def test_chaos_on_a_running_swarm(procs, tmp_path, swarm):
    from tests.conftest import free_port, wait_until
    from tests.integration.test_supervised_faults import EventWatch, end_run_early, of_kind

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "out"
    run_proc = procs.start("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(out), "--listen", endpoint,
                           "--swarm", swarm, "--duration", "60", "--summary-json", str(tmp_path / "s.json"),
                           "--quiet", name="run")
    chaos = ["--connect", endpoint, "--swarm", swarm, "--timeout", "30"]
    assert wait_until(lambda: (out / "uniform-circle.mcap").exists(), 60)
    watch = EventWatch(endpoint, swarm)
    try:
        res = procs.run("chaos", *chaos, "--delay", "150ms", "--robots", "0-4", "--for", "2s", timeout=90)
        assert res.returncode == 0, res.stderr
        assert "delay(link=sense, delay_ms=150.0" in res.stdout and "robots 0-4" in res.stdout
        res = procs.run("chaos", *chaos, "--kill", "3", "--at", "1s", timeout=90)
        assert res.returncode == 0, res.stderr
        # zenform run supervises robot 3: it carries out the kill and says so; chaos only reports it.
        assert re.search(r"fault_start kill robot 3: SIGKILL by zenform run pid \d+", res.stdout), res.stdout
        bad = procs.run("chaos", *chaos, "--kill", "42", timeout=90)
        assert bad.returncode == 2 and "robot 42 does not exist" in bad.stderr
        assert bad.stderr.strip().count("\n") == 0
        # The run's world stopped early (SIGTERM: it writes its summary and says it has finished, as at
        # the end of its 60 s) once everything checked below is logged; the run ends as it then does.
        watch.wait(lambda evs: of_kind(evs, "robot_lost", 3) and of_kind(evs, "fault_carried_out")
                   and of_kind(evs, "fault_end") and len(of_kind(evs, "fault_start")) >= 2)
    finally:
        watch.close()
    end_run_early(run_proc)
    assert run_proc.wait(180) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    evs = events(read_log(Path(summary["log_path"])), swarm)
    kinds = [(e.kind, e.data.get("fault_kind")) for e in evs if e.kind.startswith("fault_")]
    assert sorted(kinds) == [("fault_carried_out", "kill"), ("fault_end", "delay"), ("fault_start", "delay"),
                             ("fault_start", "kill")]
    done = next(e for e in evs if e.kind == "fault_carried_out")  # the world logs zenform run's acknowledgement
    assert done.source == "world" and done.data["by"].startswith("zenform run pid ") and done.robot == 3
    assert done.data["action"] == "SIGKILL", done
    acks = [FaultAck.decode(p) for p in read_log(Path(summary["log_path"])).get(f"zenform/{swarm}/world/acks", [])]
    assert [(a.fault_kind, a.robot, a.action) for a in acks] == [("kill", 3, "SIGKILL")]  # recorded itself
    assert [e.robot for e in evs if e.kind == "robot_lost"] == [3]
