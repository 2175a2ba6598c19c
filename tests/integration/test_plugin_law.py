"""A law from a package outside the repository, by its import path, through every tool: a
lockstep `zenform run` (bit for bit the in-process `exact` run), a realtime run under link
faults, a study, `resim`, `info` and `plot`; a law that raises, returns NaN or overruns its
deadline leaves the swarm running with its failures in the log; and the shipped pursuit law's
equilibrium polygon in a real lockstep run."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from tests.conftest import SCENARIOS, free_port
from world.scenario.file import load_scenario
from zenform.logs.reader import load_run
from zenform.study.exact import SUMMARY_KEYS, run_exact
from zenform.study.spec import StopRule
from zenform.study.toml_out import dumps

pytestmark = pytest.mark.integration

LAW = '''
import math, time
from agents.plugin import FunctionLaw

def make(params):
    gain = params.get("gain", 1.0)
    if isinstance(gain, bool) or not isinstance(gain, (int, float)) or gain <= 0:
        raise ValueError(f"gain must be > 0, got {gain!r}")
    fail, after, sleep_at = params.get("fail", ""), params.get("after", 0), params.get("sleep_at", -1)
    def step(sense, goal, n):
        n += 1
        if sense.tick == sleep_at:
            time.sleep(0.35)
        if fail and n > after:
            if fail == "raise":
                raise RuntimeError("the law broke")
            return (math.nan, 0.0), n
        x, y = -sense.target[0], -sense.target[1]
        rho = math.hypot(x, y) or 1.0
        e = gain * (goal.radius_m - rho) / rho
        # towards the goal radius, and round the target at 2 deg/s
        return (e * x - 0.035 * y, e * y + 0.035 * x), n
    return FunctionLaw(lambda: 0, step)
'''


@pytest.fixture()
def userlaw(tmp_path: Path) -> dict[str, str]:
    """A user's installed-looking package `userlaw` 0.3.1 in tmp_path, and the environment that sees it."""
    site = tmp_path / "site"
    (site / "userlaw").mkdir(parents=True)
    (site / "userlaw" / "__init__.py").write_text(LAW)
    info = site / "userlaw-0.3.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: userlaw\nVersion: 0.3.1\n")
    (info / "top_level.txt").write_text("userlaw\n")
    return {**os.environ, "PYTHONPATH": str(site), "PYTHONUNBUFFERED": "1"}


def scenario(tmp: Path, name: str, params: dict, **top) -> Path:
    doc = load_scenario(SCENARIOS / "uniform_circle.toml", robots=4, duration_s=2.0).to_dict()
    doc["name"] = name
    doc["control"].update(law="userlaw:make", params=params)
    doc.update(top)
    path = tmp / f"{name}.toml"
    path.write_text(dumps(doc))
    return path


def run(procs, tmp: Path, path: Path, env: dict[str, str]) -> tuple[dict, Path]:
    summary = tmp / f"{path.stem}.json"
    res = procs.run("run", str(path), "--out", str(tmp / "runs"), "--summary-json", str(summary), "--quiet",
                    "--swarm", f"pl{os.getpid()}{time.monotonic_ns() % 10**6}", env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    data = json.loads(summary.read_text())
    return data, Path(data["log_path"])


def test_a_users_law_runs_lockstep_and_resims_info_plot(procs, tmp_path, userlaw):
    path = scenario(tmp_path, "userlaw-lockstep", {"gain": 0.5})
    summary, log = run(procs, tmp_path, path, userlaw)
    logged = load_run(log)
    assert logged.law() == {"law": "userlaw:make", "distribution": "userlaw", "version": "0.3.1"}
    assert logged.law_failures() == {} and summary["deadline_misses"] == 0
    # the same figures in process: exact imports the same law (here, from sys.path)
    import sys

    sys.path.insert(0, userlaw["PYTHONPATH"])
    try:
        exact = run_exact(load_scenario(path), StopRule())
    finally:
        sys.path.remove(userlaw["PYTHONPATH"])
        sys.modules.pop("userlaw", None)
    assert {k: exact[k] for k in SUMMARY_KEYS} == {k: summary[k] for k in SUMMARY_KEYS}
    assert exact["law_failures"] == {}

    res = procs.run("resim", str(log), env=userlaw)
    assert res.returncode == 0 and "reproduces bit for bit" in res.stdout, res.stderr
    res = procs.run("info", str(log), env=userlaw)
    assert res.returncode == 0 and "law: userlaw:make (userlaw 0.3.1); its failures (robot_exit): none" in res.stdout

    bare = {k: v for k, v in userlaw.items() if k != "PYTHONPATH"}
    res = procs.run("resim", str(log), env=bare)
    err = res.stderr
    assert res.returncode == 2 and err.count("\n") == 1, err
    assert "ran the law 'userlaw:make' (userlaw 0.3.1); resim needs it importable: " in err
    assert "no module named 'userlaw'" in err
    res = procs.run("plot", str(log), "--out", str(tmp_path / "figs"), "--quiet", env=bare)  # needs only its name
    assert res.returncode == 0, res.stderr
    res = procs.run("run", str(path), "--quiet", env=bare)
    assert res.returncode == 2 and res.stderr.count("\n") == 1
    assert "control.law: law 'userlaw:make': no module named 'userlaw'" in res.stderr


def test_a_users_law_in_a_realtime_swarm_under_link_faults(procs, tmp_path, userlaw):
    faults = [{"kind": "delay", "link": "sense", "delay_ms": 40.0, "robots": [1, 2]},
              {"kind": "drop", "link": "cmd", "probability": 0.2, "robots": [0]}]
    path = scenario(tmp_path, "userlaw-realtime", {"gain": 0.5}, mode="realtime", faults=faults, duration_s=3.0)
    summary, log = run(procs, tmp_path, path, userlaw)
    logged = load_run(log, cmds=True)
    assert logged.law()["law"] == "userlaw:make" and logged.law_failures() == {}
    assert {e.payload.fault_kind for e in logged.events_of("fault_start")} == {"delay", "drop"}
    assert sorted(logged.cmds) == [0, 1, 2, 3] and all(len(c) > 50 for c in logged.cmds.values())
    assert summary["radial_error_max_m"] < load_run(log).scenario().radii_m[0]  # it moved them in


def test_a_users_law_runs_in_secure_mode_with_the_same_figures(procs, tmp_path, userlaw):
    """Secure mode (mutual TLS, passwords, access rules) changes the transport, not the law: a
    robot loads the user's law from its goal there too, and the run equals the plain one."""
    from protocol.secure import init_secure_dir

    path = scenario(tmp_path, "userlaw-secure", {"gain": 0.5})
    swarm = f"ps{os.getpid()}{time.monotonic_ns() % 10**6}"
    sec = init_secure_dir(tmp_path / "sec", robots=4, swarm=swarm)
    summary = tmp_path / "secure.json"
    res = procs.run("run", str(path), "--out", str(tmp_path / "secure-runs"), "--summary-json", str(summary),
                    "--quiet", "--swarm", swarm, "--secure", str(sec), env=userlaw)
    assert res.returncode == 0, res.stderr[-2000:]
    secure = json.loads(summary.read_text())
    logged = load_run(Path(secure["log_path"]))
    assert logged.law() == {"law": "userlaw:make", "distribution": "userlaw", "version": "0.3.1"}
    assert logged.law_failures() == {} and secure["deadline_misses"] == 0
    plain, _log = run(procs, tmp_path, path, userlaw)
    assert {k: secure[k] for k in SUMMARY_KEYS} == {k: plain[k] for k in SUMMARY_KEYS}


def test_a_law_that_raises_or_overruns_leaves_the_swarm_running(procs, tmp_path, userlaw):
    """Raise after 50 good steps: every robot holds its 50th command to the end, announces
    `raised` once, and counts the rest in robot_exit. A 0.35 s step at tick 10, under
    a 0.3 s deadline: held at the deadline (too_slow). The
    senses that come while that step still runs are too_slow as well; on an idle machine the
    world then ticks on at once, so the step is only a little over the deadline: a 0.6 s one
    outlasted all 190 remaining ticks there, and the law never got to raise."""
    path = scenario(tmp_path, "userlaw-raises", {"fail": "raise", "after": 50, "sleep_at": 10}, deadline_ms=300.0)
    summary, log = run(procs, tmp_path, path, userlaw)
    logged = load_run(log, cmds=True)
    assert summary["ticks"] == 200
    failed = logged.events_of("law_failed")
    assert sorted((e.robot, e.payload.failure) for e in failed) == sorted(
        (r, kind) for r in range(4) for kind in ("raised", "too_slow"))
    # 50 good steps each (the late one's result is dropped, its state not taken), then 150 failures
    failures = logged.law_failures()
    assert set(failures) == {"raised", "too_slow"} and sum(failures.values()) == 4 * 150
    assert failures["too_slow"] >= 4  # the late sense, and any that came while it slept
    # Not asserted: the world's deadline misses. The robot sends its held command at its own
    # deadline, the world's falls at the same instant from the sense's send: on an idle machine
    # the command comes after it (a miss), under load the world's wake-up can come after the
    # command (0 misses at a load of 16). The world's counting of misses is checked where it is
    # certain: on the memory swarm's stepped clock (tests/world/test_memory_swarm.py, exactly 50)
    # and with a robot stopped for seconds (examples/mylaw's frozen robot, test_examples).
    raised_at = {e.robot: e.t_ns for e in failed if e.payload.failure == "raised"}
    for rid, cmds in logged.cmds.items():
        # From the sense its law first raised on: the last good command, held. (Not from a fixed
        # tick: under load more steps overrun, their results dropped, so the 50th good one comes later.)
        held = {c.u for c in cmds if c.t_ns >= raised_at[rid]}
        assert len(held) == 1, (rid, held)


def test_a_law_that_returns_nan_is_held_and_counted(procs, tmp_path, userlaw):
    path = scenario(tmp_path, "userlaw-nan", {"fail": "nan", "after": 20}, duration_s=1.0)
    summary, log = run(procs, tmp_path, path, userlaw)
    logged = load_run(log)
    assert summary["ticks"] == 100 and summary["rejected_messages"] == 0
    assert logged.law_failures() == {"not_finite": 4 * 80}
    assert len(logged.events_of("law_failed")) == 4
    res = procs.run("info", str(log), env=userlaw)
    assert "law: userlaw:make (userlaw 0.3.1); its failures (robot_exit): not_finite 320" in res.stdout


def test_robots_supervisor_runs_a_users_law_under_a_world_router_and_recorder_by_hand(procs, tmp_path, userlaw):
    """`zenform robots --count 4 --join` (the supervisor, and its robots, in an environment
    that has the package on PYTHONPATH) under a router, a recorder and a world started one by
    one: the log names the law and its version, nothing failed, and resim, which runs the law
    again in process, reproduces every command the robots sent."""
    path = scenario(tmp_path, "userlaw-robots", {"gain": 0.5})
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", f"pr{os.getpid()}{time.monotonic_ns() % 10**6}", "--lease-ms", "1000"]
    bare = {k: v for k, v in userlaw.items() if k != "PYTHONPATH"}  # only the world and the robots need it
    procs.start("router", "--listen", endpoint, "--lease-ms", "1000", name="router", env=bare)
    log = tmp_path / "robots.mcap"
    recorder = procs.start("record", *common, "-o", str(log), name="recorder", env=bare)
    robots = procs.start("robots", "--count", "4", "--join", "--log-dir", str(tmp_path / "rl"), *common,
                         name="robots", env=userlaw)
    world = procs.start("world", str(path), *common, "--wait-recorder", "--summary-json", str(tmp_path / "s.json"),
                        name="world", env=userlaw)
    assert world.wait(120) == 0, Path(world.log_file.name).read_text(errors="replace")[-3000:]
    assert procs.stop(robots, 30) == 0  # its robots send robot_exit, then it ends
    assert procs.stop(recorder, 30) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["robots"] == 4 and summary["ticks"] == 200 and summary["deadline_misses"] == 0, summary
    logged = load_run(log)
    assert logged.law() == {"law": "userlaw:make", "distribution": "userlaw", "version": "0.3.1"}
    assert len(logged.events_of("robot_exit")) == 4 and logged.law_failures() == {}
    res = procs.run("resim", str(log), env=userlaw)
    assert res.returncode == 0 and "reproduces bit for bit" in res.stdout, res.stdout + res.stderr
    res = procs.run("info", str(log), env=bare)  # info needs only the law's name
    assert "law: userlaw:make (userlaw 0.3.1); its failures (robot_exit): none" in res.stdout, res.stdout


def test_a_killed_robots_law_failures_are_in_the_log_to_within_a_second(procs, tmp_path, userlaw):
    """A law that returns NaN from the first sense, in a realtime run; robot 0 is SIGKILLed at
    3 s (a kill fault, carried out by `zenform run`), so it never sends robot_exit. Its
    law_failures announcements (at most once a second while the count grows) keep its counts
    in the log: the total is the survivors' robot_exit counts plus robot 0's last announcement,
    well past the 1 its first-failure announcement had."""
    faults = [{"kind": "kill", "robots": [0], "start_s": 3.0}]
    path = scenario(tmp_path, "userlaw-killed", {"fail": "nan", "after": 0}, mode="realtime", tick_hz=20,
                    duration_s=5.0, faults=faults)
    summary, log = run(procs, tmp_path, path, userlaw)
    logged = load_run(log)
    assert summary["robots_lost"] == 1, summary
    exits = {e.robot: e.payload.law_failures for e in logged.events_of("robot_exit")}
    assert sorted(exits) == [1, 2, 3]
    announced = [e.payload.counts for e in logged.events_of("law_failures") if e.robot == 0]
    print("robot 0's announcements:", announced, "the others' exits:", exits)
    assert announced and announced == sorted(announced, key=lambda c: c["not_finite"]), announced
    last = announced[-1]["not_finite"]
    assert last >= 20  # a second of 20 Hz senses, at least, before it was killed
    assert logged.law_failures() == {"not_finite": sum(c["not_finite"] for c in exits.values()) + last}
    res = procs.run("info", str(log), env=userlaw)
    assert (f"its failures (robot_exit; for 1 robot process(es) without one, their last announcement): "
            f"not_finite {logged.law_failures()['not_finite']}") in res.stdout, res.stdout


def test_a_study_of_a_users_law(procs, tmp_path, userlaw):
    path = scenario(tmp_path, "userlaw-study", {"gain": 0.5})
    study = tmp_path / "study.toml"
    study.write_text(f'scenario = "{path}"\nexecutor = "exact"\n[axes]\n"control.params.gain" = [0.25, 1.0]\n')
    res = procs.run("sweep", str(study), "--out", str(tmp_path / "exact"), "-q", "--no-figures", env=userlaw)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = (tmp_path / "exact" / "results.csv").read_text().splitlines()
    assert len(rows) == 3
    res = procs.run("sweep", str(study), "--executor", "fast", "--out", str(tmp_path / "fast"), "-q", env=userlaw)
    err = res.stderr
    assert res.returncode == 2 and err.count("\n") == 1 and "runs only the paper's law" in err


def test_the_pursuit_law_reaches_its_polygon_in_a_real_lockstep_run(zenform_swarm):
    """The shipped law (agents/pursuit.py) on six robots from the uniform circle's random start:
    the goal's polygon (radius 100 m, gaps 2π/6) to within 1e-3 R and 1e-3 rad by 15 s (the
    theory's slowest spacing rate k(1 - cos 2π/N) = 1/s at k = 2), bit for bit the in-process run.
    Through zenform's own pytest plugin (zenform.testing), as a user's suite would."""
    kw = {"law": "agents.pursuit:make", "params": {"k": 2.0, "k_r": 1.0}, "robots": 6, "duration_s": 15.0}
    real = zenform_swarm("scenarios/uniform_circle.toml", mode="processes", **kw)
    assert real.errors_below(radial_m=0.1, spacing_rad=1e-3) and real.kept_order()
    assert real.converged_within(15.0) and real.no_law_failures() and real.no_deadline_misses()
    here = zenform_swarm("scenarios/uniform_circle.toml", **kw)
    assert {k: here.summary[k] for k in SUMMARY_KEYS} == {k: real.summary[k] for k in SUMMARY_KEYS}
    assert real.log_path is not None
    assert load_run(real.log_path).law() == {"law": "agents.pursuit:make", "distribution": "zenform", "version": "0.1.0"}
