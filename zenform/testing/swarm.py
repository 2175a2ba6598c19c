"""One swarm for a test: built from a scenario, a law and faults; run in process or as real
processes; its figures and the assertions on them.

`build` writes the test's scenario (the file's, with the law, its params, the faults and the
overrides) as TOML in the run's directory and validates it with the scenario's own parser.
`run_exact` runs it with the `exact` study executor (`zenform.study.exact.run_exact`: the
world and every robot's law in this process, bit for bit a lockstep `zenform run`);
`run_processes` runs `zenform run` on it as a subprocess in its own process group (the world,
the recorder and one process per robot over Zenoh on loopback, on free ports), its MCAP, summary
JSON and every process's log in the run's directory. Both return a `SwarmRun`.

The heavy modules (numpy, the world, the study executors) are imported inside the functions,
so loading the pytest plugin costs a suite that does not use it nothing.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .faults import FaultSpec

__all__ = ["MODES", "SwarmError", "SwarmRun", "build", "run_exact", "run_processes"]

MODES = ("exact", "processes")


class SwarmError(Exception):
    """A swarm the test asked for that cannot be built or run, in one line (what was wrong)."""


def _fmt(value: Any, unit: str = "") -> str:
    if value is None:
        return "never" if unit == "s" else "none"
    if isinstance(value, float):
        return f"{value:.4g} {unit}".rstrip()
    return f"{value} {unit}".rstrip()


@dataclass
class SwarmRun:
    """A finished swarm: the run summary's figures, where its files are, and assertions on them.

    Each assertion returns True or raises AssertionError naming what failed, with the figure, the
    limit and where the run's files are, so `assert run.converged_within(40.0)` explains itself.
    """

    mode: str
    name: str
    dir: Path
    scenario_path: Path
    summary: dict[str, Any]
    log_path: Path | None = None
    law_failures: dict[str, int] = field(default_factory=dict)

    # --- the figures --------------------------------------------------------------------------
    @property
    def radial_error_max_m(self) -> float | None:
        """The largest |distance to the target - R_i| over the robots at the end (m)."""
        return self.summary.get("radial_error_max_m")

    @property
    def spacing_error_max_rad(self) -> float | None:
        """The largest error of a CCW gap against its goal at the end (rad)."""
        return self.summary.get("spacing_error_max_rad")

    @property
    def min_pair_distance_m(self) -> float | None:
        """The smallest distance between two robots over the run (m)."""
        return self.summary.get("min_pair_distance_m")

    @property
    def order_violations(self) -> int:
        """How many ticks the robots' cyclic order about the target was broken."""
        return int(self.summary.get("order_violations") or 0)

    @property
    def convergence_time_s(self) -> float | None:
        """The start of the final stretch within tolerance (1e-3·R, 1e-3 rad); None: never."""
        return self.summary.get("convergence_time_s")

    @property
    def deadline_misses(self) -> int:
        """Commands the world counted missing at their deadline (always 0 in process)."""
        return int(self.summary.get("deadline_misses") or 0)

    @property
    def rejected_messages(self) -> int:
        """Messages the world rejected (did not decode, or not from the slot's process)."""
        return int(self.summary.get("rejected_messages") or 0)

    @property
    def sim_time_s(self) -> float:
        """Simulated time the run covered (s)."""
        return float(self.summary.get("sim_time_s") or 0.0)

    # --- the assertions -----------------------------------------------------------------------
    def where(self) -> str:
        """Where the run's files are, for a failure message."""
        if self.log_path is not None:
            return f"log {self.log_path} (run files in {self.dir})"
        return f"ran in process, no log (scenario {self.scenario_path}; mode=\"processes\" records one)"

    def _check(self, ok: bool, what: str) -> bool:
        __tracebackhide__ = True  # pytest shows the test's line, not this one
        if not ok:
            raise AssertionError(f"{self.name} ({self.mode}): {what}; {self.where()}")
        return True

    def _errors(self) -> str:
        return (f"radial error {_fmt(self.radial_error_max_m, 'm')}, spacing error "
                f"{_fmt(self.spacing_error_max_rad, 'rad')} at {self.sim_time_s:g} s")

    def converged_within(self, seconds: float) -> bool:
        """The formation converged (and stayed) by `seconds` of simulated time."""
        __tracebackhide__ = True
        t = self.convergence_time_s
        return self._check(t is not None and t <= seconds,
                           f"did not converge within {seconds:g} s: converged {_fmt(t, 's')} ({self._errors()})")

    def kept_order(self) -> bool:
        """The cyclic order about the target held on every tick."""
        __tracebackhide__ = True
        return self._check(self.order_violations == 0, f"order violations {self.order_violations} (expected 0)")

    def errors_below(self, radial_m: float | None = None, spacing_rad: float | None = None) -> bool:
        """The final radial and spacing errors are below the limits given."""
        __tracebackhide__ = True
        for figure, limit, unit, label in ((self.radial_error_max_m, radial_m, "m", "radial error"),
                                           (self.spacing_error_max_rad, spacing_rad, "rad", "spacing error")):
            if limit is not None:
                self._check(figure is not None and figure < limit,
                            f"{label} {_fmt(figure, unit)} at {self.sim_time_s:g} s, not below {limit:g} {unit}")
        return True

    def kept_distance(self, metres: float) -> bool:
        """No two robots came closer than `metres`."""
        __tracebackhide__ = True
        d = self.min_pair_distance_m
        return self._check(d is not None and d >= metres, f"min pair distance {_fmt(d, 'm')} (expected >= {metres:g} m)")

    def no_deadline_misses(self) -> bool:
        """The world counted no missed deadline."""
        __tracebackhide__ = True
        return self._check(self.deadline_misses == 0, f"deadline misses {self.deadline_misses} (expected 0)")

    def no_law_failures(self) -> bool:
        """The law never raised, returned a bad or non-finite command, or overran."""
        __tracebackhide__ = True
        text = ", ".join(f"{k} {v}" for k, v in sorted(self.law_failures.items()))
        return self._check(not self.law_failures, f"law failures {text} (expected none)")


def _assign(doc: dict[str, Any], dotted: str, value: Any, source: str) -> None:
    parts = dotted.split(".")
    node: Any = doc
    for p in parts[:-1]:
        if not isinstance(node, dict) or p not in node or not isinstance(node[p], dict):
            raise SwarmError(f"{source}: set: the scenario has no table {dotted.rsplit('.', 1)[0]!r}")
        node = node[p]
    if parts[-1] not in node:
        raise SwarmError(f"{source}: set: the scenario has no field {dotted!r}")
    node[parts[-1]] = value


def find_scenario(scenario: str | Path, bases: Iterable[Path]) -> Path:
    """The scenario file: as given, else relative to each of `bases` (the rootdir, the test's dir)."""
    p = Path(scenario)
    tried = [p]
    if not p.is_absolute():
        tried += [b / p for b in bases]
    for c in tried:
        if c.is_file():
            return c.resolve()
    raise SwarmError(f"{scenario}: no such scenario file (tried {', '.join(str(c) for c in tried)})")


def build(source: Path, dest: Path, *, law: str | None, params: dict[str, Any] | None,
          faults: Iterable[FaultSpec | dict[str, Any]], robots: int | None, duration_s: float | None,
          seed: int | None, realtime: bool, overrides: dict[str, Any] | None) -> Any:
    """The test's scenario (see the module docstring), written to `dest`; SwarmError in one line if refused."""
    from protocol.errors import BadInput
    from world.scenario.file import load_scenario, parse_scenario
    from zenform.study.toml_out import dumps

    try:
        base = load_scenario(source, robots=robots, duration_s=duration_s, seed=seed)
        doc = base.to_dict()
        if law is not None:
            doc["control"]["law"] = law
        if params is not None:
            doc["control"]["params"] = dict(params)
        if realtime:
            doc["mode"] = "realtime"
        for key, value in (overrides or {}).items():
            _assign(doc, key, value, str(source))
        extra = []
        for i, f in enumerate(faults, start=len(doc.get("faults", []))):
            extra.append(f.table(base.count, base.seed, i) if isinstance(f, FaultSpec) else dict(f))
        doc["faults"] = [*doc.get("faults", []), *extra]
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_text(dumps(doc))
        return parse_scenario(doc, str(dest))
    except ValueError as exc:  # a fault helper's own refusal
        raise SwarmError(str(exc)) from None
    except BadInput as exc:  # the scenario validator's one line (a fault, a law, a param)
        raise SwarmError(str(exc)) from None


def run_exact(scenario: Any, name: str, rundir: Path, scen_file: Path) -> SwarmRun:
    """The swarm in this process (the `exact` executor); refuses what only real processes can do."""
    from zenform.study.exact import run_exact as exact
    from zenform.study.limits import exact_unsupported
    from zenform.study.spec import StopRule

    why = exact_unsupported(scenario)
    if why is not None:
        raise SwarmError(f"{scen_file}: mode=\"exact\" {why.replace('executor = ', 'mode=')}")
    if scenario.mode == "realtime":
        raise SwarmError(f"{scen_file}: realtime=True needs mode=\"processes\" (in process every run is lockstep)")
    result = exact(scenario, StopRule())
    summary = {**result, "deadline_misses": 0, "rejected_messages": 0, "ticks": scenario.ticks}
    (rundir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return SwarmRun("exact", name, rundir, scen_file, summary, None, dict(result.get("law_failures", {})))


def _law_root(law: str) -> str | None:
    """The sys.path entry the law's top-level module came from (the robot processes need it too)."""
    top = sys.modules.get(law.split(":")[0].split(".")[0])
    file = getattr(top, "__file__", None)
    if not file:
        return None
    p = Path(file).resolve()
    return str(p.parent.parent if p.name == "__init__.py" else p.parent)


def run_processes(scenario: Any, name: str, rundir: Path, scen_file: Path, *, timeout_s: float | None,
                  track: Callable[[subprocess.Popen[bytes]], None]) -> SwarmRun:
    """The swarm as `zenform run` (see the module docstring); `track` is told the process, to kill on teardown."""
    from zenform.logs.reader import load_run

    summary_file = rundir / "summary.json"
    summary_file.unlink(missing_ok=True)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    root = _law_root(scenario.control.law) if scenario.control.law else None
    if root is not None:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    swarm = "pt" + uuid.uuid4().hex[:10]
    argv = [sys.executable, "-m", "zenform", "run", str(scen_file), "--out", str(rundir), "--summary-json",
            str(summary_file), "--swarm", swarm, "--quiet"]
    limit = timeout_s if timeout_s is not None else 120.0 + 10.0 * scenario.duration_s
    with open(rundir / "run.stdout", "wb") as out, open(rundir / "run.stderr", "wb") as err:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err, start_new_session=True,
                                env=env)
        track(proc)
        try:
            proc.wait(limit)
        except subprocess.TimeoutExpired:
            stop(proc)
            raise SwarmError(f"{name}: zenform run did not finish within {limit:g} s (wall); its logs are in "
                             f"{rundir}") from None
    if proc.returncode != 0 or not summary_file.exists():
        lines = (rundir / "run.stderr").read_text(errors="replace").strip().splitlines()
        raise SwarmError(f"{name}: zenform run failed (exit {proc.returncode}): "
                         f"{lines[-1] if lines else 'no message'}; its logs are in {rundir}")
    summary = json.loads(summary_file.read_text())
    log = Path(summary["log_path"])
    failures = load_run(log).law_failures() if scenario.control.law else {}
    return SwarmRun("processes", name, rundir, scen_file, summary, log, failures)


def stop(proc: subprocess.Popen[bytes]) -> None:
    """Stop a `zenform run` still going, by its process group: SIGTERM (it stops its children and
    closes its log), then SIGKILL after 30 s."""
    if proc.poll() is not None:
        return
    for sig, wait in ((signal.SIGTERM, 30.0), (signal.SIGKILL, 10.0)):
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            return
        deadline = time.monotonic() + wait
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        if proc.poll() is not None:
            return


def check_mode(mode: str) -> None:
    """Refuse an unknown mode in one line."""
    if mode not in MODES:
        raise SwarmError(f"mode={mode!r}: expected one of {', '.join(repr(m) for m in MODES)}")

