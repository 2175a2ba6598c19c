"""Swarms of one, two and three robots through every verb, with real processes (issue 17).

One short `zenform run` per size, each a shape the shipped scenarios have: one robot on
the uniform circle (lockstep), two on the spiral (non-uniform, non-circular; lockstep),
three on the uniform circle in real time. Then `info`, `plot` and `resim` of each log,
`replay` of the lone robot's log with `monitor` watching, `world` with robots started by
hand (fixed ids and `--join`), `bench --robots 1` with a small section, and the sizes a
scenario cannot take refused in one line.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from tests.conftest import SCENARIOS, Procs, free_port, processes_matching, wait_until

pytestmark = pytest.mark.integration

DURATION_S = "1.5"
SHAPES = {1: ("uniform_circle.toml", "lockstep"), 2: ("spiral.toml", "lockstep"), 3: ("uniform_circle.toml", "realtime")}


def scenario_file(tmp: Path, n: int) -> Path:
    name, mode = SHAPES[n]
    path = tmp / f"n{n}-{name}"
    path.write_text((SCENARIOS / name).read_text().replace('mode = "lockstep"', f'mode = "{mode}"'))
    return path


def no_traceback(res) -> None:
    assert "Traceback" not in res.stderr and "Traceback" not in res.stdout, res.stderr[-2000:]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """size -> (summary, stdout of `zenform run`, the log's path, its swarm); the three run at once."""
    tmp = tmp_path_factory.mktemp("small")
    ps = Procs(tmp)
    started = {}
    try:
        for n in SHAPES:
            swarm = f"small{n}x{free_port()}"
            out = (tmp / f"stdout-{n}.txt").open("wb")
            p = ps.start("run", str(scenario_file(tmp, n)), "--robots", str(n), "--duration", DURATION_S,
                         "--out", str(tmp / f"out{n}"), "--summary-json", str(tmp / f"summary-{n}.json"),
                         "--swarm", swarm, "--quiet", name=f"run{n}", stdout=out)
            started[n] = (p, out, swarm)
        runs = {}
        for n, (p, out, swarm) in started.items():
            assert p.wait(120) == 0, (tmp / f"run{n}-{ps.procs.index(p)}.log").read_text(errors="replace")[-2000:]
            out.close()
            stdout = (tmp / f"stdout-{n}.txt").read_text()
            stderr = (tmp / f"run{n}-{ps.procs.index(p)}.log").read_text(errors="replace")
            assert "Traceback" not in stdout + stderr, stderr[-2000:]
            s = json.loads((tmp / f"summary-{n}.json").read_text())
            runs[n] = (s, stdout, Path(s["log_path"]), swarm)
        yield runs
    finally:
        for _, out, _ in started.values():
            out.close()
        ps.cleanup()


@pytest.mark.parametrize("n", sorted(SHAPES))
def test_run_then_info_plot_and_resim_of_its_log(procs, runs, tmp_path, n: int) -> None:
    summary, stdout, log, _ = runs[n]
    assert summary["robots"] == n and summary["ticks"] == 150
    assert stdout.startswith(f"{summary['scenario']}: {n} robot{'s' if n > 1 else ''}, 150 ticks")
    assert summary["order_violations"] == 0
    if n == 1:  # no pair: none, in the JSON and in the text
        assert summary["min_pair_distance_m"] is None and summary["initial_min_pair_distance_m"] is None
        assert "min distance    none (initially none)" in stdout
        assert summary["spacing_error_max_rad"] == 0.0
    else:
        assert summary["min_pair_distance_m"] > 0.0
    assert math.isfinite(summary["radial_error_max_m"])

    info = procs.run("info", str(log), "--json", timeout=60)
    assert info.returncode == 0, info.stderr
    again = json.loads(info.stdout)
    assert again["robots"] == n and again["complete"] is True
    for key in ("robots", "ticks", "order_violations", "min_pair_distance_m", "initial_min_pair_distance_m"):
        assert again["summary"][key] == summary[key], key
    if n == 1:
        text = procs.run("info", str(log), timeout=60)
        assert text.returncode == 0 and "1 robot, " in text.stdout and "min distance    none" in text.stdout
        no_traceback(text)

    figs = tmp_path / "figs"
    plot = procs.run("plot", str(log), "--out", str(figs), timeout=120)
    assert plot.returncode == 0, plot.stderr
    no_traceback(plot)
    assert {p.name for p in figs.glob("*.png")} >= {"trajectories.png", "radial_error.png", "spacing_error.png",
                                                     "min_distance.png"}

    resim = procs.run("resim", str(log), timeout=120)
    assert resim.returncode == 0, resim.stdout + resim.stderr
    no_traceback(resim)
    assert "150 ticks re-simulated" in resim.stdout
    if SHAPES[n][1] == "lockstep":
        assert "reproduces bit for bit" in resim.stdout


def test_replay_of_one_robot_with_the_monitor_watching(procs, runs, tmp_path) -> None:
    _, _, log, swarm = runs[1]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs.start("router", "--listen", endpoint, name="router")
    shown = tmp_path / "monitor.txt"
    with shown.open("wb") as out:
        monitor = procs.start("monitor", "--connect", endpoint, "--swarm", swarm, "--duration", "60",
                              "--interval", "0.3", "--plain", name="monitor", stdout=out)
        assert wait_until(lambda: "zenform monitor" in shown.read_text(errors="replace"), 30)
        res = procs.run("replay", str(log), "--connect", endpoint, "--rate", "3", "--wait-subscribers", "0",
                        timeout=60)
        assert res.returncode == 0, res.stderr
        # The last world state replayed, shown by the next snapshot or so.
        assert wait_until(lambda: "tick 150" in shown.read_text(errors="replace").split("zenform monitor")[-1], 30)
        procs.stop(monitor)
    last = [snap for snap in shown.read_text().split("zenform monitor") if "tick 150" in snap][-1]
    assert "tick 150" in last and "robots alive 0/1" in last
    # One robot: no pair distance and no spacing error to show ("-"), never "inf" or "nan".
    assert re.search(r"min pair distance +- ", last) and re.search(r"spacing error max +-", last)
    assert " inf " not in last and "nan" not in last
    assert not any("Traceback" in p.read_text(errors="replace") for p in tmp_path.glob("monitor-*.log"))


@pytest.mark.parametrize("n", [1, 2])
def test_world_with_robots_started_by_hand(procs, tmp_path, swarm, n: int) -> None:
    """One robot that joins, real time; two robots, one by id and one joining, lockstep."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    summary = tmp_path / "summary.json"
    world = procs.start("world", str(scenario_file(tmp_path, 3 if n == 1 else 2)), "--robots", str(n),
                        "--duration", DURATION_S, "--listen", endpoint, "--swarm", swarm,
                        "--summary-json", str(summary), name="world")
    zenoh = ["--connect", endpoint, "--swarm", swarm]
    if n == 1:
        robots = [procs.start("robots", "--count", "1", "--join", "--log-dir", str(tmp_path / "robots"), *zenoh,
                              name="robots")]
    else:
        # Slot 1 by id, and a joiner (it takes slot 0, the lowest free one: a joiner started with
        # `--id 0` could claim slot 0 before that robot is alive, and nobody would hold slot 1).
        robots = [procs.start("robot", "--id", "1", *zenoh, name="robot"),
                  procs.start("robot", "--join", *zenoh, name="joiner")]
    assert world.wait(120) == 0
    s = json.loads(summary.read_text())
    assert s["robots"] == n and s["ticks"] == 150 and s["order_violations"] == 0
    assert (s["min_pair_distance_m"] is None) == (n == 1)
    for p in robots:
        procs.stop(p)
    logs = "".join(p.read_text(errors="replace") for p in tmp_path.glob("*.log"))
    assert "Traceback" not in logs
    assert not processes_matching(swarm)


def test_bench_with_one_robot(procs, tmp_path) -> None:
    result = tmp_path / "bench.json"
    res = procs.run("bench", "--robots", "1", "--only", "throughput,world-step", "--rounds", "20",
                    "--world-robots", "1", "--out", str(tmp_path / "bench"), "--json", str(result), timeout=240)
    assert res.returncode == 0, res.stderr[-2000:]
    no_traceback(res)
    data = json.loads(result.read_text())
    (row,) = data["lockstep"]
    assert row["robots"] == 1 and row["rounds_per_s"] > 0 and row["project"]["ticks"] == 20
    (step,) = data["world_step"]
    assert step["robots"] == 1 and step["step_ms"] > 0
    assert "lockstep (project" in res.stdout


# test_a_size_the_scenario_cannot_take_is_refused_in_one_line: tests/zenform_tests/test_cli_errors.py (in-process).
