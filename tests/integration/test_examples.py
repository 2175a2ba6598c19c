"""The example user package (examples/mylaw) passes its own tests through zenform's pytest
plugin, found by its `pytest11` entry point (no conftest, nothing installed from the network);
and a failing test of a user's says what failed, with the figure and where the run's files are."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.integration

EXAMPLE = ROOT / "examples" / "mylaw"


def pytest_in(procs, rootdir: Path, basetemp: Path, *args: str, pythonpath: Path = EXAMPLE):
    env = {**os.environ, "PYTHONPATH": str(pythonpath), "PYTHONUNBUFFERED": "1"}
    env.pop("PYTEST_ADDOPTS", None)
    env.pop("PYTEST_PLUGINS", None)  # the plugin must come from the entry point alone
    argv = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "--rootdir", str(rootdir),
            "--basetemp", str(basetemp), *args]
    return procs.run(argv=argv, env=env, timeout=600)


def test_the_example_packages_tests_pass_through_the_plugin(procs, tmp_path):
    assert not list(EXAMPLE.rglob("conftest.py"))  # the fixture is the plugin's, not a conftest's
    res = pytest_in(procs, EXAMPLE, tmp_path / "inner", str(EXAMPLE / "tests"), "-v")
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
    # pytest's header lists the plugins setuptools entry points brought: zenform's is one
    assert any(line.startswith("plugins:") and "zenform-" in line for line in res.stdout.splitlines()), res.stdout[:2000]
    assert " 6 passed" in res.stdout
    for name in ("test_my_law_survives_delay", "test_real_processes_give_the_figures_of_the_run_in_process",
                 "test_a_realtime_swarm_rides_out_a_frozen_robot"):
        assert f"{name} PASSED" in res.stdout
    # the real runs' MCAP logs and summaries are under the inner tests' tmp_path
    logs = sorted((tmp_path / "inner").rglob("*.mcap"))
    assert len(logs) == 2, logs
    assert all((log.parent / "summary.json").exists() for log in logs)


FAILING = '''
from zenform.testing import kill

def test_in_process(zenform_swarm):
    run = zenform_swarm("ring.toml", robots=4, duration_s=3.0)
    assert run.converged_within(1.0)

def test_as_processes(zenform_swarm):
    run = zenform_swarm("ring.toml", robots=4, duration_s=2.0, mode="processes", faults=[kill([1], at_s=0.5)])
    assert run.kept_order() and run.errors_below(radial_m=1e-6)
'''


def test_a_failing_users_test_names_the_figure_and_the_log(procs, tmp_path):
    suite = tmp_path / "suite"
    suite.mkdir()
    shutil.copy(EXAMPLE / "scenarios" / "ring.toml", suite / "ring.toml")
    (suite / "test_fails.py").write_text(FAILING)
    res = pytest_in(procs, suite, tmp_path / "inner", str(suite))
    out = res.stdout
    assert res.returncode == 1 and " 2 failed" in out, out[-4000:]
    assert "AssertionError: ring-1 (exact): did not converge within 1 s: converged never (radial error " in out
    assert "ran in process, no log (scenario " in out
    line = next(ln for ln in out.splitlines() if "AssertionError: ring-1 (processes): radial error " in ln)
    assert ", not below 1e-06 m; log " in line
    log = Path(line.split("; log ")[1].split(" (run files in ")[0])
    assert log.suffix == ".mcap" and log.stat().st_size > 0 and tmp_path in log.parents
    # the report's own section says where each run's files are
    assert "zenform" in out and f"ring-1 (processes): log {log}" in out
