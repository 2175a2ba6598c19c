"""zenform's pytest plugin: a swarm as a fixture, for a user's own test suite.

Installed with zenform and registered through the `pytest11` entry point (pyproject.toml), so
any suite in an environment with zenform has the `zenform_swarm` fixture, with no conftest:

    from zenform.testing import delay

    def test_my_law_survives_delay(zenform_swarm):
        run = zenform_swarm("scenarios/ring.toml", law="mylaw:make", faults=[delay(ms=80, links=0.3)], robots=12)
        assert run.converged_within(40.0) and run.order_violations == 0

`zenform_swarm(scenario, *, law, params, faults, robots, duration_s, seed, mode, realtime, set,
timeout_s)` runs the scenario file (as given, else relative to pytest's rootdir, else to the
test file's directory) with those changes and returns a `SwarmRun`:

- `mode="exact"` (the default): in this process, the `exact` study executor; a lockstep run's
  figures bit for bit, in milliseconds to seconds. Freeze and babble faults, and realtime
  runs, need real processes and are refused in one line.
- `mode="processes"`: a real `zenform run` (world, recorder, one OS process per robot, over
  Zenoh on loopback, free ports), in its own process group, stopped by its pid at teardown if it
  is still running. Its MCAP log, summary JSON and every process's log are kept under the
  test's tmp_path (pytest keeps the last three sessions' tmp dirs).

When a test that used the fixture fails, its report has a "zenform" section with each run's
directory and log. Importing this module (which pytest does at start-up for every suite once
zenform is installed) loads only the standard library and pytest.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import pytest

from .faults import (
    FaultSpec,
    babble,
    bias,
    burst,
    delay,
    drop,
    duplicate,
    freeze,
    kill,
    noise,
    occlude,
    partition,
    reorder,
    restart,
)
from .swarm import SwarmError, SwarmRun

__all__ = ["FaultSpec", "SwarmError", "SwarmRun", "babble", "bias", "burst", "delay", "drop", "duplicate",
           "freeze", "kill", "noise", "occlude", "partition", "reorder", "restart", "zenform_swarm"]

_RUNS = pytest.StashKey[list[SwarmRun | Path]]()


class _Swarms:
    """The fixture's callable: one swarm per call, each in its own directory under tmp_path."""

    def __init__(self, request: pytest.FixtureRequest, tmp_path: Path) -> None:
        self._request = request
        self._tmp = tmp_path
        self._procs: list[subprocess.Popen[bytes]] = []
        self._count = 0

    def __call__(self, scenario: str | Path, *, law: str | None = None, params: dict[str, Any] | None = None,
                 faults: Iterable[FaultSpec | dict[str, Any]] = (), robots: int | None = None,
                 duration_s: float | None = None, seed: int | None = None, mode: str = "exact",
                 realtime: bool = False, set: dict[str, Any] | None = None,  # noqa: A002 (the study file's word)
                 timeout_s: float | None = None) -> SwarmRun:
        """Run one swarm (see the module docstring); SwarmError in one line if it cannot be built or run."""
        from . import swarm as sw

        sw.check_mode(mode)
        self._count += 1
        bases = [Path(self._request.config.rootpath), Path(self._request.node.path).parent]
        source = sw.find_scenario(scenario, bases)
        name = f"{source.stem}-{self._count}"
        rundir = self._tmp / "zenform" / name
        runs = self._request.node.stash.setdefault(_RUNS, [])
        runs.append(rundir)  # reported on failure even if the run itself fails
        scen_file = rundir / "scenario.toml"
        built = sw.build(source, scen_file, law=law, params=params, faults=faults, robots=robots,
                         duration_s=duration_s, seed=seed, realtime=realtime, overrides=set)
        if mode == "exact":
            run = sw.run_exact(built, name, rundir, scen_file)
        else:
            run = sw.run_processes(built, name, rundir, scen_file, timeout_s=timeout_s, track=self._procs.append)
        runs[-1] = run
        return run

    def close(self) -> None:
        """Stop, by its pid's group, every run still going (an interrupted or failed test's)."""
        from .swarm import stop

        for proc in self._procs:
            stop(proc)


@pytest.fixture
def zenform_swarm(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[..., SwarmRun]]:
    """A function that runs a swarm and returns its `SwarmRun` (zenform.testing's docstring)."""
    swarms = _Swarms(request, tmp_path)
    try:
        yield swarms
    finally:
        swarms.close()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    """A failed test that ran swarms says where their files are (a "zenform" report section)."""
    outcome = yield
    report = outcome.get_result()
    runs = item.stash.get(_RUNS, None)
    if not runs or not report.failed:
        return
    lines = []
    for r in runs:
        if isinstance(r, SwarmRun):
            lines.append(f"{r.name} ({r.mode}): {r.where()}")
        else:
            lines.append(f"{r.name}: did not finish; its files are in {r}")
    report.sections.append(("zenform", "\n".join(lines)))
