"""The `processes` executor: each point a real `zenform run` swarm (world, recorder, one OS
process per robot over Zenoh), one at a time.

The point's scenario is written as TOML and run to its full duration (a real run cannot
stop itself at convergence); the study's metrics are then computed from the run's MCAP
log, with the world's own `Metrics` over the logged world states and the same stopping
rule as `exact` and `fast` (`track.Tracker`). For studies of real latency and faults.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from protocol.errors import ZenformError
from world.model.metrics import Metrics
from world.scenario.specs import Scenario

from .exact import SUMMARY_KEYS
from .spec import StopRule
from .toml_out import dumps
from .track import Tracker

__all__ = ["metrics_from_log", "run_processes"]


def metrics_from_log(log: Path, scenario: Scenario, stop: StopRule) -> dict[str, Any]:
    """The study's metrics of a run, from its log's world states (cut where the stopping rule says)."""
    from zenform.logs.reader import load_run

    run = load_run(log)
    metrics = Metrics(scenario.radii_m, scenario.gaps_rad)
    tracker = Tracker(stop, scenario.tick_hz, np.array([scenario.ticks]), np.array([float(np.mean(scenario.radii_m))]))
    idx = np.zeros(1, dtype=np.int64)
    last = len(run.states) - 1
    for j, state in enumerate(run.states):
        metrics.record(state.tick / scenario.tick_hz, state.pos, state.target[:2], state.present)
        m = metrics
        values = [m.radial_error_max_m, m.spacing_error_max_rad, m.last_min_pair_distance_m]
        rad, sp, pair = (np.array([math.nan if v is None else v]) for v in values)
        # The log may end early (an interrupted run): its last state ends the point.
        k = state.tick if j < last else max(state.tick, scenario.ticks)
        if tracker.update(idx, k, rad, sp, pair, np.array([m.order_ok]),
                          np.array([m.converged_since_s is not None]))[0]:
            break
    result = tracker.results[0]
    if result is None:
        raise ZenformError(f"{log}: the log holds no world state")
    result.update(metrics.summary())
    return result


def run_processes(scenario: Scenario, stop: StopRule, workdir: Path, timeout_s: float | None = None) -> dict[str, Any]:
    """One point as `zenform run` in `workdir`; its metrics from the log (ZenformError if the run fails)."""
    workdir.mkdir(parents=True, exist_ok=True)
    doc = scenario.to_dict()
    scen_file = workdir / "scenario.toml"
    scen_file.write_text(dumps(doc))
    summary_file = workdir / "summary.json"
    summary_file.unlink(missing_ok=True)
    swarm = "sweep" + uuid.uuid4().hex[:10]
    argv = [sys.executable, "-m", "zenform", "run", str(scen_file), "--out", str(workdir), "--summary-json",
            str(summary_file), "--swarm", swarm, "--quiet"]
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except BaseException:  # Ctrl-C or a timeout: the run stops cleanly (it handles SIGINT/SIGTERM itself)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        raise
    if proc.returncode != 0 or not summary_file.exists():
        last = err.decode(errors="replace").strip().splitlines()[-1:] or ["no message"]
        raise ZenformError(f"zenform run failed (exit {proc.returncode}): {last[0]}")
    summary = json.loads(summary_file.read_text())
    result = metrics_from_log(Path(summary["log_path"]), scenario, stop)
    if stop.until == "end" and result["sim_time_s"] == summary["sim_time_s"]:
        for key in SUMMARY_KEYS:  # the world's own figures (the log reproduces them)
            result[key] = summary[key]
    return result
