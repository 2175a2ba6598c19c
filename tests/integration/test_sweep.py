"""zenform sweep end to end: exact against real `zenform run` swarms, the processes executor,
Ctrl-C and resuming, and a Dask cluster on loopback."""

from __future__ import annotations

import csv
import json
import os
import signal
import time
from pathlib import Path

import pytest

from tests.conftest import SCENARIOS, wait_until
from world import load_scenario
from zenform.study.exact import SUMMARY_KEYS, run_exact
from zenform.study.runner import RESULTS
from zenform.study.spec import METRICS, StopRule
from zenform.study.toml_out import dumps

pytestmark = pytest.mark.integration


def write_study(tmp: Path, body: str, scenario: str = "uniform_circle.toml") -> Path:
    path = tmp / "study.toml"
    path.write_text(f'scenario = "{SCENARIOS / scenario}"\n' + body)
    return path


def rows(out: Path) -> list[dict[str, str]]:
    with (out / RESULTS).open(newline="") as f:
        return list(csv.DictReader(f))


def real_run(procs, tmp: Path, scenario: str | Path, *extra: str) -> dict:
    summary = tmp / f"summary-{len(list(tmp.glob('summary-*')))}.json"
    res = procs.run("run", str(SCENARIOS / scenario), "--out", str(tmp / "runs"), "--summary-json", str(summary),
                    "--quiet", "--swarm", f"sw{os.getpid()}{time.monotonic_ns() % 10**6}", *extra)
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(summary.read_text())


def test_exact_is_bit_exact_with_a_real_lockstep_run(procs, tmp_path):
    summary = real_run(procs, tmp_path, "uniform_circle.toml", "--seed", "2", "--duration", "2")
    result = run_exact(load_scenario(SCENARIOS / "uniform_circle.toml", seed=2, duration_s=2.0), StopRule())
    assert {k: result[k] for k in SUMMARY_KEYS} == {k: summary[k] for k in SUMMARY_KEYS}


def test_exact_kill_and_restart_as_a_real_lockstep_run(procs, tmp_path):
    """Kill at 3 s, restart at 6 s: a lockstep world carries them out at their tick, and so does
    exact. Under lost_policy "hold" no goal changes, and the two agree bit for bit. (Under
    "remove" the neighbours' re-sent goals race the same tick's sensing in a real run, which
    then differs from run to run by about 1e-6.)"""
    sc = load_scenario(SCENARIOS / "kill_and_restart.toml", duration_s=7.0)
    doc = sc.to_dict()
    doc["robots"]["lost_policy"] = "hold"
    path = tmp_path / "kill_hold.toml"
    path.write_text(dumps(doc))
    summary = real_run(procs, tmp_path, path)
    result = run_exact(load_scenario(path), StopRule())
    assert {k: result[k] for k in SUMMARY_KEYS} == {k: summary[k] for k in SUMMARY_KEYS}


def test_processes_executor_runs_real_swarms_and_agrees_with_exact(procs, tmp_path):
    study = write_study(tmp_path, '[axes]\nseed = [1, 2]\n[stop]\nmax_s = 1.5\ntail_s = 0.5\n')
    for executor in ("processes", "exact"):
        res = procs.run("sweep", str(study), "--executor", executor, "--out", str(tmp_path / executor), "-q",
                        timeout=300)
        assert res.returncode == 0, res.stderr[-2000:]
    real = {r["point"]: r for r in rows(tmp_path / "processes")}
    exact = {r["point"]: r for r in rows(tmp_path / "exact")}
    assert len(real) == 2 and set(real) == set(exact)
    assert (tmp_path / "processes" / "points" / "point-0" / "uniform-circle.mcap").exists()
    for key, a in real.items():
        assert {m: a[m] for m in METRICS} == {m: exact[key][m] for m in METRICS}


def test_ctrl_c_keeps_finished_points_and_a_second_run_resumes(procs, tmp_path):
    # Points long enough (1-3 s each) that the whole sweep cannot finish between the first
    # row and the Ctrl-C, however slowly this test's process is scheduled.
    study = write_study(tmp_path, 'executor = "exact"\n[axes]\nseed = "1..8"\n[stop]\nmax_s = 10\n')
    out = tmp_path / "out"
    log = tmp_path / "sweep.out"
    with log.open("wb") as f:
        p = procs.start("sweep", str(study), "--out", str(out), "-j", "2", name="sweep", stdout=f)
        assert wait_until(lambda: (out / RESULTS).exists() and len(rows(out)) >= 1, 240), "no point finished"
        os.killpg(p.pid, signal.SIGINT)  # what a Ctrl-C sends: the whole foreground group
        assert p.wait(60) == 130
    err = Path(p.log_file.name).read_text()  # type: ignore[attr-defined]
    assert "Traceback" not in err and "interrupted" in err, err
    kept = rows(out)
    assert 1 <= len(kept) < 8
    res = procs.run("sweep", str(study), "--out", str(out), "-j", "2", "--no-figures", timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"{len(kept)} points were already done (resumed), {8 - len(kept)} run now" in res.stdout
    assert sorted(int(r["seed"]) for r in rows(out)) == list(range(1, 9))


def test_dask_cluster_on_loopback(procs, tmp_path):
    distributed = pytest.importorskip("distributed", reason="dask.distributed is not installed (zenform[dask])")
    study = write_study(tmp_path, '[axes]\nrobots = [3, 4]\nseed = "1..2"\n[stop]\nmax_s = 0.5\n')
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        for executor in ("fast", "exact"):
            res = procs.run("sweep", str(study), "--executor", executor, "--dask", address,
                            "--out", str(tmp_path / executor), "-q", timeout=300)
            assert res.returncode == 0, res.stderr[-2000:]
    local = procs.run("sweep", str(study), "--executor", "exact", "--out", str(tmp_path / "local"), "-q", "-j", "1")
    assert local.returncode == 0
    by_point = {r["point"]: r for r in rows(tmp_path / "local")}
    for executor in ("exact", "fast"):
        got = rows(tmp_path / executor)
        assert len(got) == 4
        for r in got:
            ref = by_point[r["point"]]
            for m in METRICS:
                if executor == "exact" or m in ("stopped", "order_violations", "diverged"):
                    assert r[m] == ref[m], (executor, m)
                elif ref[m]:
                    assert float(r[m]) == pytest.approx(float(ref[m]), rel=1e-9, abs=1e-12), (executor, m)
