"""`zenform bench` keeps working: a tiny run of every section, real processes, sane figures.

Timings are not asserted (the machine may be shared); only that each section is
there with positive, finite figures and that no process outlives the bench.
"""

from __future__ import annotations

import json
import math
import subprocess

from zenform.bench.hosts import missing as hosts_missing
from zenform.bench.measure import INDEPENDENT_BARE_LOOP
from zenform.bench.peers import dora_missing

from ..conftest import processes_matching


def _positive(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0


def test_bench_smoke(procs, tmp_path) -> None:
    out, result = tmp_path / "bench", tmp_path / "bench.json"
    # An earlier bench's log in the same --out: its figures must not be taken for this one's.
    stale = out / "bare-independent-3.logs" / "world.log"
    stale.parent.mkdir(parents=True)
    stale.write_text("all alive after 9.99s\nrounds/s 99999.0  round p50 0.001 ms p99 0.002 ms\n")
    r = procs.run("bench", "--robots", "3", "--rounds", "60", "--seconds", "1.5", "--world-robots", "50",
                  "--hosts", "2", "--hosts-robots", "4", "--out", str(out), "--json", str(result), timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    data = json.loads(result.read_text())
    assert data["machine"]["cores"] >= 1
    assert [row["robots"] for row in data["lockstep"]] == [3]
    for row in data["lockstep"]:
        for key in ("rounds_per_s", "robot_steps_per_s", "bare_rounds_per_s", "project_over_bare",
                    "recorder_on_over_off"):
            assert _positive(row[key]), (key, row)
        for run in (row["project"], row["project_norec"], row["bare"]):
            assert run["ticks"] == 60
            for key in ("round_p50_ms", "round_p99_ms", "startup_s", "rss_mb_mean"):
                assert _positive(run[key]), (key, run)
        # zenform run itself, twice (15 and 60 ticks); differenced by the launcher's clock, the rate
        # may come out at or below zero (None) at this size: the start-ups differ more than 45 ticks take.
        run = row["run"]
        assert [r["ticks"] for r in run["runs"]] == [15, 60]
        assert all(_positive(r["process_wall_s"]) and _positive(r["loop_s"]) for r in run["runs"])
        assert _positive(run["ticks_per_s"]) and row["run_ticks_per_s"] == run["ticks_per_s"]
        assert run["differenced_ticks_per_s"] is None or _positive(run["differenced_ticks_per_s"])
        assert _positive(run["overhead_s"]) and _positive(run["round_p50_ms"])
        assert _positive(row["run_over_project"])
        if INDEPENDENT_BARE_LOOP.joinpath("world.py").is_file():
            ind = row["bare_independent"]
            assert ind["rounds"] == 60 and _positive(ind["rounds_per_s"]) and _positive(ind["startup_s"])
            assert ind["rounds_per_s"] != 99999.0 and ind["startup_s"] != 9.99, ind
            assert _positive(row["project_over_independent"]) and _positive(row["run_over_independent"])
        else:
            assert "bare_independent" not in row and "skipped" in data["bare_independent_note"]
        if dora_missing() is None:  # ../shared/bench/dora_peer, its venv made by its setup.sh
            peer = row["dora"]
            assert peer["rounds"] == 60 and _positive(peer["rounds_per_s"]) and _positive(peer["startup_s"])
            assert _positive(row["project_over_dora"]) and row["dora_rounds_per_s"] == peer["rounds_per_s"]
        else:
            assert "dora" not in row and data["dora_note"] == dora_missing()
    rt = data["realtime"]
    assert rt["runs"] and all(_positive(run["cmd_latency_p50_ms"]) for run in rt["runs"])
    assert all(0.0 <= run["late_fraction"] <= 1.0 for run in rt["runs"])
    (step,) = data["world_step"]
    assert step["robots"] == 50 and _positive(step["step_ms"]) and _positive(step["tick_with_messages_ms"])
    assert data["replay"]["messages"] > 100 and _positive(data["replay"]["messages_per_s"])
    if hosts_missing() is None:  # root: a world host and 2 robot hosts in network namespaces, 3 cases
        rows = data["hosts"]
        assert [(h["hosts"], h["robots"], h["case"], h["ticks"]) for h in rows] == [
            (2, 4, case, 60) for case in ("world", "relays", "relays-skip")]
        for h in rows:
            assert sorted(h["bytes_per_tick"]) == ["r0", "r1", "w"] and all(map(_positive, h["bytes_per_tick"].values()))
            assert all(map(_positive, h["packets_per_tick"].values())) and _positive(h["world_cpu_ms_per_tick"])
            assert _positive(h["rounds_per_s"]) and _positive(h["robot_host_bytes_per_tick_mean"])
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
        assert rows[0]["namespaces"] not in listed  # every namespace the bench made is gone
        assert "hosts in network namespaces" in r.stdout
    else:
        assert "hosts" not in data and data["hosts_note"] == hosts_missing() and hosts_missing() in r.stdout
    assert "lockstep (project" in r.stdout and "replay --max-speed" in r.stdout and "zenform run: " in r.stdout
    assert ("dora-rs peer (" if dora_missing() is None else "the dora-rs peer was skipped") in r.stdout
    swarm = f"bench{procs.procs[-1].pid}"
    assert processes_matching(swarm) == []
    assert processes_matching(str(out)) == []


# test_bench_refuses_bad_arguments_in_one_line: tests/zenform_tests/test_cli_errors.py (in-process).
