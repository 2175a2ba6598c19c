"""`zenform bench`: how many robots, how fast, measured with real processes over real Zenoh.

Every measurement starts its own processes on loopback (each child in its own
process group, stopped by pid whatever happens) in the topology a one-machine run
uses: the world's session is the router (`zenform world --listen`) and every robot
and the recorder are its clients. The bare loop (`zenform.bench.bare`) runs the same
message pattern in the same topology, with the same Zenoh configuration, in the
same invocation, so project / bare is a ratio of two figures taken minutes apart
on the same machine, not against a number from elsewhere.

Sections:
- throughput: lockstep rounds/s, robot-steps/s and p50/p99 round time per N,
  project (recording on) against the bare loop;
- recorder: lockstep throughput with recording on / off;
- startup: seconds from spawning the first robot until the world sees all N alive
  with their goals, and each robot process's memory (RSS and PSS); the robots are
  forked from the fork server, as `zenform run` starts them;
- run: `zenform run` itself, lockstep with the recorder (its launcher, fork server
  and topology): the world's loop rate (its timing), and ticks/s from two runs of
  different lengths by the launcher's clock, differenced so that start-up and
  teardown cancel;
- bare-independent: the bare loop written apart from the project
  (../shared/bench/bare_loop beside the repository; skipped with a note if absent),
  so that project / independent bare is in the same table;
- dora: the same lockstep pattern on dora-rs (../shared/bench/dora_peer, where its
  setup.sh has made its venv; skipped with a note otherwise), for project / dora;
- realtime: the largest N that holds the tick rate with < 1 % late commands, and
  the sense -> cmd latency the world sees;
- world-step: the world's step (metrics, sensing, physics) in-process, no Zenoh,
  and the whole tick with its messages built and encoded;
- replay: `zenform replay --max-speed` of a bench log into a recorder, messages/s;
- hosts: the swarm across network namespaces, a world host and 2, 4, 8 robot hosts: packets,
  bytes and CPU per host per tick, with and without sensing relays (`zenform.bench.hosts`; needs
  root, skipped with a note otherwise).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from protocol.errors import ZenformError

from ..args import duration, integer, integers, number, output_dir, output_file
from . import hosts, peers
from .common import cpu_s, scenario_toml
from .peers import INDEPENDENT_BARE_LOOP
from .peers import figure as _f

if TYPE_CHECKING:
    from ..host.children import Children
# zenform.host is imported where processes start: every robot builds the parser this module adds to.

SECTIONS = ("throughput", "recorder", "startup", "run", "bare-independent", "dora", "realtime", "world-step",
            "replay", "hosts")
LOCKSTEP_SECTIONS = ("throughput", "recorder", "startup", "run", "bare-independent", "dora")  # a row per N each
LATE_LIMIT = 0.01  # real time holds with fewer late commands than this fraction


def _sections(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in names if s not in SECTIONS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown section {(bad or [text])[0]!r}: expected some of "
                                         f"{', '.join(SECTIONS)}")
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The `zenform bench` arguments: robot counts, rounds and durations of the measurements, which
    sections to run, and where results and files go."""
    p.add_argument("--robots", type=integers(1), default=[9, 50, 100, 200], metavar="N,N,...",
                   help="robot counts for the process measurements (default 9,50,100,200)")
    p.add_argument("--rounds", type=integer(1), default=500, metavar="R",
                   help="lockstep rounds per throughput measurement (default 500)")
    p.add_argument("--seconds", type=duration(0, strict=True), default=20.0, metavar="S",
                   help="duration of each real-time measurement (default 20)")
    p.add_argument("--realtime-hz", type=number(0, strict=True), default=50.0, metavar="HZ",
                   help="tick rate real time must hold (default 50)")
    p.add_argument("--world-robots", type=integers(1), default=[1000, 10000], metavar="N,N,...",
                   help="robot counts for the in-process world step (default 1000,10000)")
    p.add_argument("--hosts", type=integers(1), default=[2, 4, 8], metavar="H,H,...",
                   help="robot host counts for the hosts section, in network namespaces (default 2,4,8)")
    p.add_argument("--hosts-robots", type=integers(1), default=[24], metavar="N,N,...",
                   help="robot counts spread over the robot hosts in the hosts section (default 24)")
    p.add_argument("--only", type=_sections, default=list(SECTIONS), metavar="SECTION,...",
                   help=f"run only these sections: {', '.join(SECTIONS)} (default all)")
    p.add_argument("--json", type=output_file, metavar="FILE", help="write the results as JSON")
    p.add_argument("--out", default="runs/bench", type=output_dir, metavar="DIR",
                   help="where the bench's scenarios, logs and MCAP files go (default runs/bench)")
    p.add_argument("--quiet", "-q", action="store_true",
                   help="no progress bar of the stages (one is drawn only when stderr is a terminal)")


# --- helpers --------------------------------------------------------------------------------------

def _pct(values: list[float], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))]


def _memory_kb(pid: int) -> tuple[int | None, int | None]:
    """(RSS, PSS) of a process in kB; PSS shares the pages of libraries fairly between processes."""
    rss = pss = None
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1])
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                pss = int(line.split()[1])
    except (OSError, ValueError):
        pass
    return rss, pss


class _CpuSampler:
    """Polls the CPU time of the children so a run's cost can be split between its roles."""

    def __init__(self, children: Children, period_s: float = 0.25) -> None:
        import threading

        self.children, self.period_s = children, period_s
        self.samples: dict[str, list[tuple[float, float]]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def sample(self) -> None:
        now = time.time()
        for name, p in list(self.children.procs.items()):
            cpu = cpu_s(p.pid) if p.poll() is None else None
            if cpu is not None:
                self.samples.setdefault(name, []).append((now, cpu))

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sample()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sample()

    def used_between(self, name: str, start_unix: float, end_unix: float) -> tuple[float, float] | None:
        """(CPU seconds, wall seconds) of `name` between its first sample at or after `start_unix` and its
        last at or before `end_unix`."""
        inside = [(t, cpu) for t, cpu in self.samples.get(name, []) if start_unix <= t <= end_unix]
        if len(inside) < 2:
            return None
        return inside[-1][1] - inside[0][1], inside[-1][0] - inside[0][0]


def _cpu_split(sampler: _CpuSampler, timing: dict, robots: list[str]) -> dict:
    """CPU milliseconds per round of each role while the loop ran (robots: summed). The world measures
    its own loop; the others are sampled from /proc, from 0.3 s after the start (their start-up's
    last work excluded) to the loop's end, and scaled by the rounds in that window."""
    rate = timing["ticks"] / timing["loop_s"] if timing["loop_s"] > 0 else 0.0
    start, end = timing["ready_unix"] + 0.3, timing["ready_unix"] + timing["loop_s"]
    out: dict[str, float | None] = {"world": timing["loop_cpu_s"] * 1e3 / max(1, timing["ticks"])}

    def per_round(names: list[str]) -> float | None:
        used = [sampler.used_between(n, start, end) for n in names]
        if not used or any(u is None for u in used) or rate <= 0:
            return None
        return sum(cpu / (wall * rate) for cpu, wall in used if wall > 0) * 1e3  # type: ignore[misc]

    out["robots"] = per_round(robots)
    if "recorder" in sampler.samples:
        out["recorder"] = per_round(["recorder"])
    return out


@dataclass
class _Bench:
    out: Path
    swarm: str = field(default_factory=lambda: f"bench{os.getpid()}")
    runs: int = 0
    logs: list[tuple[Path, str]] = field(default_factory=list)

    def _wait(self, children: Children, main: str, robots: list[str], timeout_s: float) -> None:
        proc = children.procs[main]
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None:
            if time.monotonic() > deadline:
                raise ZenformError(f"bench: {main} did not finish within {timeout_s:g} s; logs in {children.logdir}")
            for name in ("recorder",):
                p = children.procs.get(name)
                if p is not None and p.poll() is not None:
                    raise ZenformError(f"bench: the recorder exited ({children.last_line(name)}); "
                                       f"logs in {children.logdir}")
            time.sleep(0.05)
        if proc.returncode != 0:
            raise ZenformError(f"bench: {main} failed ({children.last_line(main) or 'no message'}); "
                               f"logs in {children.logdir}")

    def _memory(self, children: Children, robots: list[str]) -> dict:
        rss, pss = [], []
        for name in robots:
            p = children.procs[name]
            if p.poll() is None:
                r, s = _memory_kb(p.pid)
                if r is not None:
                    rss.append(r / 1024)
                if s is not None:
                    pss.append(s / 1024)
        return {"rss_mb_mean": sum(rss) / len(rss) if rss else None, "rss_mb_max": max(rss) if rss else None,
                "pss_mb_mean": sum(pss) / len(pss) if pss else None}

    def project(self, n: int, *, mode: str, tick_hz: float, duration_s: float, record: bool) -> dict:
        """One run of the real thing: the world as router, N robot processes, the recorder if asked."""
        from ..host.children import free_port
        from ..host.launcher import Launcher
        from ..host.spawn import ForkingChildren
        from ..host.topology import bench_topology

        self.runs += 1
        name = f"{mode}-{'rec' if record else 'norec'}-{n}"
        scenario = self.out / f"{name}.toml"
        scenario.write_text(scenario_toml(f"bench-{name}", n, mode, tick_hz, duration_s))
        port = free_port()
        swarm = f"{self.swarm}r{self.runs}"
        timing_path, mcap = self.out / f"{name}.timing.json", self.out / f"{name}.mcap"
        timing_path.unlink(missing_ok=True)
        topology = bench_topology(scenario=scenario, count=n, endpoint=f"tcp/127.0.0.1:{port}", port=port,
                                  swarm=swarm, timing_json=timing_path, log_path=mcap if record else None)
        # Robots forked, as `zenform run` starts them.
        launcher = Launcher(topology, ForkingChildren(self.out / f"{name}.logs"))
        children, robots = launcher.children, launcher.robots()
        try:
            launcher.prestart()
            launcher.start("world", "recorder")
            spawned = time.time()
            launcher.start("robots")
            sampler = _CpuSampler(children)
            self._wait(children, "world", robots, 180.0 + 20 * duration_s)
            sampler.stop()
            memory = self._memory(children, robots)
        finally:
            launcher.stop()
        timing = json.loads(timing_path.read_text())
        timing["cpu_ms_per_round"] = _cpu_split(sampler, timing, robots)
        timing["startup_s"] = timing.pop("ready_unix") - spawned
        timing.update(memory)
        if record and mode == "lockstep":
            self.logs.append((mcap, swarm))
        return timing

    def bare(self, n: int, rounds: int) -> dict:
        """The bare loop in the same topology: a router-mode world, N client robots, nothing else."""
        from ..host.children import Children, free_port
        from ..host.launcher import Launcher
        from ..host.topology import bare_topology

        self.runs += 1
        name = f"bare-{n}"
        port = free_port()
        out = self.out / f"{name}.timing.json"
        out.unlink(missing_ok=True)
        launcher = Launcher(bare_topology(count=n, endpoint=f"tcp/127.0.0.1:{port}", port=port,
                                          swarm=f"{self.swarm}b{self.runs}", rounds=rounds, timing_json=out),
                            Children(self.out / f"{name}.logs"))
        children, robots = launcher.children, launcher.robots()
        try:
            launcher.start("world")
            spawned = time.time()
            launcher.start("robots")
            sampler = _CpuSampler(children)
            self._wait(children, "world", robots, 180.0 + rounds)
            sampler.stop()
            memory = self._memory(children, robots)
        finally:
            launcher.stop()
        timing = json.loads(out.read_text())
        timing["cpu_ms_per_round"] = _cpu_split(sampler, timing, robots)
        timing["startup_s"] = timing.pop("ready_unix") - spawned
        timing.update(memory)
        return timing

    def run(self, n: int, rounds: int) -> dict:
        """`zenform run` itself (its launcher, fork server, topology and recorder), lockstep: ticks/s of
        the world's loop (its --timing-json), and the scenario run for two durations so that the
        launcher's own wall clock, differenced, gives ticks/s with start-up and teardown cancelled."""
        from ..host.children import Children, zenform_argv

        self.runs += 1
        name = f"run-{n}"
        scenario = self.out / f"{name}.toml"
        scenario.write_text(scenario_toml(f"bench-{name}", n, "lockstep", 100.0, rounds / 100.0))
        swarm = f"{self.swarm}u{self.runs}"
        runs = []
        children = Children(self.out / f"{name}.logs")
        try:
            for k in sorted({max(1, rounds // 4), max(2, rounds)}):
                summary, timing = self.out / f"{name}-{k}.summary.json", self.out / f"{name}-{k}.timing.json"
                summary.unlink(missing_ok=True)
                timing.unlink(missing_ok=True)
                t0 = time.monotonic()
                children.start(f"run-{k}", zenform_argv(
                    "run", str(scenario), "--duration", repr(k / 100.0), "--swarm", swarm, "--quiet",
                    "--start-timeout", "120", "--out", str(self.out / f"{name}-{k}"),
                    "--summary-json", str(summary), "--timing-json", str(timing)))
                self._wait(children, f"run-{k}", [], 240.0 + 20 * k / 100.0)
                wall = time.monotonic() - t0
                t = json.loads(timing.read_text())
                runs.append({"ticks": json.loads(summary.read_text())["ticks"], "process_wall_s": wall,
                             "loop_s": t["loop_s"], "ticks_per_s": t["rounds_per_s"],
                             "round_p50_ms": t["round_p50_ms"], "round_p99_ms": t["round_p99_ms"]})
        finally:
            children.close()
        a, b = runs[0], runs[-1]
        dt, dticks = b["process_wall_s"] - a["process_wall_s"], b["ticks"] - a["ticks"]
        per_s = b["ticks_per_s"]
        return {"robots": n, "runs": runs, "ticks_per_s": per_s,
                "round_p50_ms": b["round_p50_ms"], "round_p99_ms": b["round_p99_ms"],
                # By the launcher's clock: noisy where the two runs' start-ups differ by more than
                # the ticks between them take (small N, few rounds); None if it came out <= 0.
                "differenced_ticks_per_s": dticks / dt if dticks > 0 and dt > 0 else None,
                # What a run costs besides its ticks: start-up (world, fork server, recorder, robots) and teardown.
                "overhead_s": b["process_wall_s"] - b["loop_s"]}

    def bare_independent(self, n: int, rounds: int) -> dict | None:
        """The independent bare loop (`peers.independent_bare`); None where it is not there."""
        self.runs += 1
        return peers.independent_bare(self.out, n, rounds, self._wait)

    def dora(self, n: int, rounds: int) -> dict:
        """The dora-rs peer (`peers.dora`)."""
        self.runs += 1
        return peers.dora(self.out, n, rounds, self._wait)

    def replay(self, log: Path, swarm: str) -> dict:
        """`zenform replay --max-speed` of a bench log, into a recorder (every key has a subscriber)."""
        from ..host.children import Children, free_port
        from ..host.launcher import Launcher
        from ..host.topology import replay_topology

        self.runs += 1
        port = free_port()
        stats = self.out / "replay.stats.json"
        stats.unlink(missing_ok=True)
        launcher = Launcher(replay_topology(endpoint=f"tcp/127.0.0.1:{port}", port=port, swarm=swarm,  # the log's
                                            log=log, out=self.out / "replayed.mcap", stats_json=stats),
                            Children(self.out / "replay.logs"))
        children = launcher.children
        try:
            launcher.start("router", "recorder", "replay")
            self._wait(children, "replay", [], 600.0)
        finally:
            launcher.stop()
        data = json.loads(stats.read_text())
        if data.get("unmatched_keys"):
            raise ZenformError(f"bench: replay found no subscriber for {data['unmatched_keys']} keys; "
                               f"logs in {children.logdir}")
        return {"log": str(log), "messages": data["messages"], "seconds": data["duration_s"],
                "messages_per_s": data["messages_per_s"]}


def world_step(n: int, ticks: int = 40) -> dict:
    """The world's tick in-process (no Zenoh), best of `ticks` for each part (the machine may be shared):
    observe (target, velocities, metrics and monitors), sensing (neighbours from one sort, relative
    measurements, vectorised), commands (every robot's command applied from the lockstep inbox's
    CommandBuffer, as the world process applies them; each command was written into it by the
    command callback as it arrived, while the world waited, about 0.1 us each, not counted here),
    physics (integration); messages = every robot's Sense payload and the world state, encoded
    (`WorldSim.sense_payloads`)."""
    from protocol import WorldState
    from world.model.sim import WorldSim
    from world.scenario.file import parse_scenario
    from world.scenario.toml_reader import tomllib

    data = tomllib.loads(scenario_toml(f"bench-step-{n}", n, "lockstep", 100.0, ticks / 100.0 + 1.0))
    sim = WorldSim(parse_scenario(data, "<bench>"))
    from world.model.commands import CommandBuffer

    commands = CommandBuffer(n)
    commands.put_many({i: (0.1 * math.cos(i), 0.1 * math.sin(i)) for i in range(n)})
    best = dict.fromkeys(("observe", "sensing", "commands", "physics", "sensing_and_messages"), math.inf)
    steps = []
    clock = time.perf_counter
    for k in range(ticks):
        t0 = clock()
        tick = sim.observe(k)
        t1 = clock()
        sim.sensing(tick)
        t2 = clock()
        sim.apply_commands(tick, commands)
        t3 = clock()
        sim.advance(tick)
        t4 = clock()
        sim.sense_payloads(tick)  # sensing again, and every robot's payload, as the world process does
        WorldState(k, tick.t_ns, sim.pos, tick.vel, sim.alive,
                   (*tick.target_pos.tolist(), *tick.target_vel.tolist()), sim.present).encode()
        t5 = clock()
        for name, dt in (("observe", t1 - t0), ("sensing", t2 - t1), ("commands", t3 - t2), ("physics", t4 - t3),
                         ("sensing_and_messages", t5 - t4)):
            best[name] = min(best[name], dt * 1e3)
        steps.append((t4 - t0) * 1e3)
    step = best["observe"] + best["sensing"] + best["commands"] + best["physics"]
    return {"robots": n, "step_ms": step, "step_without_metrics_ms": step - best["observe"],
            "step_p50_ms": _pct(steps, 50), **{f"{k}_ms": v for k, v in best.items()},
            "messages_ms": max(0.0, best["sensing_and_messages"] - best["sensing"]),
            "tick_with_messages_ms": step - best["sensing"] + best["sensing_and_messages"]}


def _machine() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        zenoh_version = version("eclipse-zenoh")
    except PackageNotFoundError:
        zenoh_version = "?"
    return {"cores": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "zenoh": zenoh_version, "load_avg_start": list(os.getloadavg())}


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a and b else None


def _row_ratios(row: dict, n: int) -> None:
    """The derived figures of one lockstep row, from whichever of its measurements were taken."""
    p, b, ind, run = row.get("project"), row.get("bare"), row.get("bare_independent"), row.get("run")
    if p:
        row["rounds_per_s"] = p["rounds_per_s"]
        row["robot_steps_per_s"] = p["rounds_per_s"] * n if p["rounds_per_s"] else None
        row["us_per_robot_step"] = 1e6 / row["robot_steps_per_s"] if row["robot_steps_per_s"] else None
    if b:
        row["bare_rounds_per_s"] = b["rounds_per_s"]
        row["project_over_bare"] = _ratio(p and p["rounds_per_s"], b["rounds_per_s"])
    if ind:
        row["independent_rounds_per_s"] = ind["rounds_per_s"]
        row["project_over_independent"] = _ratio(p and p["rounds_per_s"], ind["rounds_per_s"])
        row["bare_over_independent"] = _ratio(b and b["rounds_per_s"], ind["rounds_per_s"])
    if row.get("dora"):
        row["dora_rounds_per_s"] = row["dora"]["rounds_per_s"]
        row["project_over_dora"] = _ratio(p and p["rounds_per_s"], row["dora"]["rounds_per_s"])
    if run:
        row["run_ticks_per_s"] = run["ticks_per_s"]
        row["run_over_project"] = _ratio(run["ticks_per_s"], p and p["rounds_per_s"])
        row["run_over_independent"] = _ratio(run["ticks_per_s"], ind and ind["rounds_per_s"])
    for name in ("bare", "project_norec", "project"):  # CPU of every role, per robot-step
        c = (row.get(name) or {}).get("cpu_ms_per_round") or {}
        if c and all(v is not None for v in c.values()):
            row.setdefault("cpu_us_per_robot_step", {})[name] = sum(c.values()) * 1e3 / n
    if p and "project_norec" in row:
        row["recorder_on_over_off"] = _ratio(p["rounds_per_s"], row["project_norec"]["rounds_per_s"])


def run_bench(args: argparse.Namespace) -> dict:
    """Run the chosen sections (each starting its own processes, files under `--out`) and return
    their results with the machine and settings, as `--json` writes them."""
    only = set(args.only)
    if "hosts" in only:
        hosts.check(args.hosts, args.hosts_robots)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bench = _Bench(out)
    t0 = time.monotonic()
    result: dict = {"machine": _machine(), "settings": {
        "robots": args.robots, "rounds": args.rounds, "realtime_seconds": args.seconds,
        "realtime_hz": args.realtime_hz, "world_robots": args.world_robots, "sections": sorted(only),
        "hosts": args.hosts, "hosts_robots": args.hosts_robots,
        "topology": "world is the Zenoh router; robots and recorder are its clients, loopback TCP"}}

    from ..progress import bar

    independent = "bare-independent" in only and (INDEPENDENT_BARE_LOOP / "world.py").is_file()
    dora_missing = peers.dora_missing() if "dora" in only else None
    if dora_missing:
        only.discard("dora")
        result["dora_note"] = dora_missing
    hosts_missing = hosts.missing() if "hosts" in only else None
    if hosts_missing:
        only.discard("hosts")
        result["hosts_note"] = hosts_missing
    with bar("bench", _stages(args, only, independent), quiet=getattr(args, "quiet", False)) as stages:
        def note(text: str) -> None:
            """A stage begins: its line, and the bar counts the one before as done."""
            print(f"zenform bench: {text}", file=sys.stderr, flush=True)
            if stages.description != "bench":
                stages.advance()
            stages.update(description=f"bench: {text}")

        _sections_run(args, only, independent, bench, result, note)
        stages.update(stages.total)
    result["machine"]["load_avg_end"] = list(os.getloadavg())
    result["bench_seconds"] = time.monotonic() - t0
    return result


def _stages(args: argparse.Namespace, only: set[str], independent: bool) -> int:
    """How many stages (lines of `note`) the chosen sections run, for the bar's total."""
    n = 0
    if only & set(LOCKSTEP_SECTIONS):
        per = (("throughput" in only) + independent + ("dora" in only) + ("recorder" in only)
               + bool(only & {"throughput", "recorder", "startup"}) + ("run" in only))
        n += per * len(args.robots)
    n += len(args.robots) if "realtime" in only else 0
    n += len(args.world_robots) if "world-step" in only else 0
    if "replay" in only:
        n += 1 + (not (only & {"throughput", "recorder", "startup", "realtime"}))
    n += len(args.hosts) * len(args.hosts_robots) * len(hosts.CASES) if "hosts" in only else 0
    return n


def _sections_run(args: argparse.Namespace, only: set[str], independent: bool, bench, result: dict, note) -> None:
    """Every chosen section in turn, its results into `result`."""
    if only & set(LOCKSTEP_SECTIONS):
        rows = []
        if "bare-independent" in only and not independent:
            result["bare_independent_note"] = (f"the independent bare loop was skipped: no "
                                               f"{INDEPENDENT_BARE_LOOP / 'world.py'}")
            note(result["bare_independent_note"])
        if result.get("dora_note"):
            note(result["dora_note"])
        for n in args.robots:
            row: dict = {"robots": n}
            if "throughput" in only:
                note(f"N = {n}: bare loop, {args.rounds} rounds")
                row["bare"] = bench.bare(n, args.rounds)
            if independent:
                note(f"N = {n}: independent bare loop, {args.rounds} rounds")
                row["bare_independent"] = bench.bare_independent(n, args.rounds)
            if "dora" in only:
                note(f"N = {n}: dora-rs peer, {args.rounds} rounds")
                row["dora"] = bench.dora(n, args.rounds)
            if "recorder" in only:
                note(f"N = {n}: project, lockstep, recorder off")
                row["project_norec"] = bench.project(n, mode="lockstep", tick_hz=100.0,
                                                     duration_s=args.rounds / 100.0, record=False)
            if only & {"throughput", "recorder", "startup"}:
                note(f"N = {n}: project, lockstep, recorder on")
                row["project"] = bench.project(n, mode="lockstep", tick_hz=100.0, duration_s=args.rounds / 100.0,
                                               record=True)
            if "run" in only:
                note(f"N = {n}: zenform run, lockstep, {max(1, args.rounds // 4)} and {max(2, args.rounds)} ticks")
                row["run"] = bench.run(n, args.rounds)
            _row_ratios(row, n)
            rows.append(row)
        result["lockstep"] = rows

    if "realtime" in only:
        rt = []
        capacity = None
        for n in args.robots:
            note(f"N = {n}: project, real time at {args.realtime_hz:g} Hz for {args.seconds:g} s, recorder on")
            t = bench.project(n, mode="realtime", tick_hz=args.realtime_hz, duration_s=args.seconds, record=True)
            steps = max(1, t["ticks"] * n)
            late = (t["late_commands"] + t["deadline_misses"]) / steps
            on_time = t["loop_s"] <= args.seconds * 1.01 + 0.2
            t.update(late_fraction=late, kept_schedule=on_time, holds=late < LATE_LIMIT and on_time)
            rt.append(t)
            if t["holds"]:
                capacity = n
        result["realtime"] = {"hz": args.realtime_hz, "seconds": args.seconds, "late_limit": LATE_LIMIT,
                              "capacity_robots": capacity, "runs": rt,
                              "note": "capacity is the largest of --robots that held"}

    if "world-step" in only:
        result["world_step"] = []
        for n in args.world_robots:
            note(f"world step in-process, N = {n}")
            result["world_step"].append(world_step(n))

    if "replay" in only:
        if not bench.logs:
            n = args.robots[0]
            note(f"N = {n}: a lockstep run to replay")
            bench.project(n, mode="lockstep", tick_hz=100.0, duration_s=args.rounds / 100.0, record=True)
        log, swarm = bench.logs[-1]  # the largest lockstep log
        note(f"replay --max-speed of {log}")
        result["replay"] = bench.replay(log, swarm)

    if result.get("hosts_note"):
        note(result["hosts_note"])
    if "hosts" in only:
        result["hosts"] = hosts.measure(bench.out, args.hosts, args.hosts_robots, args.rounds, note)


def format_table(r: dict) -> str:
    """The results of `run_bench` as the text tables `zenform bench` prints, one per section run."""
    m = r["machine"]
    lines = [f"zenform bench: {m['cores']} cores, {m['platform']}, Python {m['python']}, zenoh {m['zenoh']}; "
             f"load average {m['load_avg_start'][0]:.1f} at start, {m['load_avg_end'][0]:.1f} at end; "
             f"{r['bench_seconds']:.0f} s",
             f"topology: {r['settings']['topology']}"]
    if "lockstep" in r:
        lines += ["", "lockstep (project = law + world + recorder; bare = zenform/bench/bare.py; indep = the "
                      "independent bare loop; run = zenform run, start-up differenced out)",
                  f"{'N':>5} {'rounds/s':>9} {'steps/s':>8} {'us/step':>8} {'p50 ms':>7} {'p99 ms':>7} "
                  f"{'bare r/s':>9} {'proj/bare':>9} {'indep r/s':>9} {'proj/indep':>10} {'run t/s':>8} "
                  f"{'rec on/off':>10} {'start s':>8} {'RSS MB':>7} {'PSS MB':>7}"]
        for row in r["lockstep"]:
            p = row.get("project") or {}
            lines.append(f"{row['robots']:>5} {_f(row.get('rounds_per_s')):>9} {_f(row.get('robot_steps_per_s')):>8} "
                         f"{_f(row.get('us_per_robot_step')):>8} {_f(p.get('round_p50_ms'), '.2f'):>7} "
                         f"{_f(p.get('round_p99_ms'), '.2f'):>7} {_f(row.get('bare_rounds_per_s')):>9} "
                         f"{_f(row.get('project_over_bare'), '.2f'):>9} {_f(row.get('independent_rounds_per_s')):>9} "
                         f"{_f(row.get('project_over_independent'), '.2f'):>10} {_f(row.get('run_ticks_per_s')):>8} "
                         f"{_f(row.get('recorder_on_over_off'), '.2f'):>10} "
                         f"{_f(p.get('startup_s'), '.2f'):>8} {_f(p.get('rss_mb_mean'), '.1f'):>7} "
                         f"{_f(p.get('pss_mb_mean'), '.1f'):>7}")
        project_rows = [row for row in r["lockstep"] if row.get("project")]
        if project_rows:
            lines.append("CPU ms per round (world / robots summed / recorder): " + "; ".join(
                f"N = {row['robots']}: " + " vs ".join(
                    f"{label} " + "/".join(_f(c.get(k), '.2f') for k in ("world", "robots", "recorder") if k in c)
                    for label, c in (("bare", (row.get("bare") or {}).get("cpu_ms_per_round")),
                                     ("no rec", (row.get("project_norec") or {}).get("cpu_ms_per_round")),
                                     ("project", row["project"].get("cpu_ms_per_round"))) if c)
                for row in project_rows))
            lines.append("CPU us per robot-step, all processes (bare / no rec / project): " + "; ".join(
                f"N = {row['robots']}: " + " / ".join(_f(row.get("cpu_us_per_robot_step", {}).get(k))
                                                     for k in ("bare", "project_norec", "project"))
                for row in project_rows))
        bare_rows = [row for row in r["lockstep"] if "bare" in row]
        if bare_rows:
            lines.append("bare loop: " + "; ".join(
                f"N = {row['robots']}: p50 {_f(row['bare']['round_p50_ms'], '.2f')} ms, "
                f"p99 {_f(row['bare']['round_p99_ms'], '.2f')} ms, start {_f(row['bare']['startup_s'], '.2f')} s, "
                f"RSS {_f(row['bare']['rss_mb_mean'], '.1f')} MB" for row in bare_rows))
        lines += peers.peer_lines(r["lockstep"], [r.get("bare_independent_note", ""), r.get("dora_note", "")])
        run_rows = [row for row in r["lockstep"] if row.get("run")]
        if run_rows:
            lines.append("zenform run: " + "; ".join(
                f"N = {row['robots']}: {_f(row['run']['ticks_per_s'])} ticks/s (differenced by the launcher's clock "
                f"{_f(row['run']['differenced_ticks_per_s'])}), p50 {_f(row['run']['round_p50_ms'], '.2f')} ms, "
                f"run / project {_f(row.get('run_over_project'), '.2f')}, "
                f"run / indep {_f(row.get('run_over_independent'), '.2f')}, start-up and teardown "
                f"{_f(row['run']['overhead_s'], '.1f')} s" for row in run_rows))
    elif r.get("dora_note"):  # --only dora, and the peer is not set up here
        lines.append(r["dora_note"])
    if "realtime" in r:
        rt = r["realtime"]
        lines += ["", f"real time at {rt['hz']:g} Hz for {rt['seconds']:g} s (recorder on): "
                      f"capacity {rt['capacity_robots'] if rt['capacity_robots'] else 'none'} of the counts tried",
                  f"{'N':>5} {'late %':>7} {'holds':>6} {'sense->cmd p50 ms':>18} {'p99 ms':>7} {'jitter p99 ms':>14}"]
        for t in rt["runs"]:
            lines.append(f"{t['robots']:>5} {100 * t['late_fraction']:>7.2f} {'yes' if t['holds'] else 'no':>6} "
                         f"{_f(t['cmd_latency_p50_ms'], '.2f'):>18} {_f(t['cmd_latency_p99_ms'], '.2f'):>7} "
                         f"{_f(t['tick_jitter_p99_ms'], '.2f'):>14}")
    if "world_step" in r:
        lines += ["", "world in-process, no Zenoh (best of 40 ticks, ms): step = observe (incl. metrics) + sensing "
                      "+ commands + physics; messages = a Sense per robot and the world state, encoded",
                  f"{'N':>7} {'step':>8} {'observe':>8} {'sensing':>8} {'commands':>9} {'physics':>8} "
                  f"{'messages':>9} {'step p50':>9}"]
        for w in r["world_step"]:
            lines.append(f"{w['robots']:>7} {w['step_ms']:>8.3f} {w['observe_ms']:>8.3f} {w['sensing_ms']:>8.3f} "
                         f"{w['commands_ms']:>9.3f} {w['physics_ms']:>8.3f} {w['messages_ms']:>9.3f} "
                         f"{_f(w['step_p50_ms'], '.3f'):>9}")
    if "replay" in r:
        rp = r["replay"]
        lines += ["", f"replay --max-speed: {rp['messages']} messages in {rp['seconds']:.2f} s, "
                      f"{rp['messages_per_s']:.0f} messages/s"]
    if "hosts" in r:
        lines += hosts.lines(r["hosts"])
    elif r.get("hosts_note"):
        lines += ["", r["hosts_note"]]
    return "\n".join(lines)


def cmd_bench(args: argparse.Namespace) -> int:
    """`zenform bench`: run the measurements (Ctrl-C and SIGTERM stop them cleanly), write them as
    JSON if asked, and print the tables."""
    from ..host.children import interrupt_on_signals

    interrupt_on_signals()
    result = run_bench(args)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)  # checked when parsed (args.output_file)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    print(format_table(result))
    return 0


__all__ = ["SECTIONS", "add_arguments", "cmd_bench", "format_table", "run_bench", "world_step"]
