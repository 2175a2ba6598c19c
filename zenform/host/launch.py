"""`zenform run`: a whole swarm on this machine, each role its own OS process.

Start order: router, recorder (the world waits for it), world, robots. Stop order:
robots (each announces its exit), recorder (closes the MCAP file), router. Every
child runs in its own process group and is stopped by pid, whatever happens here:
normal end, a crash of any child, or Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from protocol.errors import BadInput, ZenformError

from ..summary import format_summary
from .children import (
    Children,
    free_port,
    interrupt_on_signals,
    signal_group,
    wait_for_port,
    zenform_argv,
)
from .faults import ChildRobots, ProcessFaults

LEASE_MS = 1000


class _Progress:
    """Reads the world's JSON lines: progress (drawn as one status line on a terminal) and
    process faults, which `on_fault` carries out before the world is told to go on."""

    def __init__(self, world: subprocess.Popen, enabled: bool, on_fault) -> None:
        self.latest: dict = {}
        self.enabled = enabled
        self._on_fault = on_fault
        self._world = world
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        self._drawn = False

    def _read(self) -> None:
        for raw in self._world.stdout:
            try:
                line = json.loads(raw)
            except ValueError:
                continue
            if "process_fault" in line:
                try:
                    self._on_fault(line["process_fault"])
                finally:
                    try:
                        self._world.stdin.write(b"done\n")
                        self._world.stdin.flush()
                    except (BrokenPipeError, OSError):
                        pass
            else:
                self.latest = line

    def draw(self) -> None:
        p = self.latest
        if not self.enabled or not p:
            return
        frac = p["tick"] / max(1, p["ticks"])
        bar = "#" * int(30 * frac)
        rate = p["tick"] / p["wall_s"] if p["wall_s"] > 0 else 0.0
        sys.stderr.write(f"\r  [{bar:<30}] t = {p['sim_time_s']:7.2f} s  {rate:7.0f} ticks/s ")
        sys.stderr.flush()
        self._drawn = True

    def finish(self) -> None:
        if self._drawn:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _check_secure_dir(directory: str, swarm: str, robots: int) -> None:
    """Every identity the run needs, checked before any process starts (one line if one is wrong)."""
    from protocol.secure import SecureProfile, robot_identity

    for identity in ("router", "recorder", "world", *(robot_identity(i) for i in range(robots))):
        SecureProfile.load(directory, identity, swarm)


def run(args: argparse.Namespace) -> int:
    from protocol import Keys, check_endpoint

    # Ctrl-C and SIGTERM stop the run cleanly, even where the caller started us with SIGINT
    # ignored (a non-interactive shell's background job, some CI runners).
    interrupt_on_signals()
    from world.faults import delay_margin_warnings
    from world.scenario import initial_positions, load_scenario

    scenario = load_scenario(args.scenario, robots=args.robots, duration_s=args.duration, seed=args.seed)
    initial_positions(scenario, scenario.rng("initial"))  # an impossible start fails here, before any process
    for warning in delay_margin_warnings(scenario.faults, scenario.control.k_r, scenario.control.k_theta):
        print(f"zenform: warning: {warning}", file=sys.stderr)
    keys = Keys(args.swarm)
    secure = getattr(args, "secure", None)
    proto = "tls" if secure else "tcp"
    if secure:
        _check_secure_dir(secure, keys.swarm, scenario.count)
    if args.listen is not None:  # not `if args.listen`: --listen "" ran on a free port instead of refusing
        endpoint = check_endpoint(args.listen)
        m = re.match(rf"{proto}/(127\.0\.0\.1|localhost):(\d+)$", endpoint)
        if not m:
            raise BadInput(f"--listen {endpoint}: zenform run listens on loopback, e.g. {proto}/127.0.0.1:7447")
        port = int(m.group(2))
    else:
        port = free_port()
        endpoint = f"{proto}/127.0.0.1:{port}"
    out = Path(args.out)
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "-", scenario.name) or "run"
    log_path = out / f"{stem}.mcap"
    logdir = out / f"{stem}.logs"
    if logdir.exists():
        for old in logdir.glob("*.log"):
            old.unlink()
    try:
        children = Children(logdir)
    except OSError as exc:
        raise BadInput(f"--out {out}: cannot hold {logdir.name}/ ({exc.strerror})") from None
    summary_file = children.logdir / "summary.json"
    summary_file.unlink(missing_ok=True)
    # A short lease on every link, so a frozen process is noticed in about a second.
    common = ["--connect", endpoint, "--swarm", keys.swarm, "--lease-ms", str(LEASE_MS)]
    secure_args = ["--secure", str(secure)] if secure else []
    common += secure_args
    overrides = []
    for flag, value in (("--robots", args.robots), ("--duration", args.duration), ("--seed", args.seed)):
        if value is not None:
            overrides += [flag, str(value)]
    robots = [f"robot-{i}" for i in range(scenario.count)]
    faults = ProcessFaults(ChildRobots(children, lambda i: zenform_argv("robot", "--id", str(i), *common),
                                       lambda i: zenform_argv("babble", "--id", str(i), *common)))
    interrupted = False
    try:
        router = children.start("router", zenform_argv("router", "--listen", endpoint, "--swarm", keys.swarm,
                                                       "--lease-ms", str(LEASE_MS), *secure_args))
        wait_for_port(port, router, 10.0)
        children.start("recorder", zenform_argv("record", "-o", str(log_path), *common))
        relays = ["--relays", "1"] if args.relay else []
        if args.relay:
            children.start("relay", zenform_argv("relay", "--robots", f"0-{scenario.count - 1}", "--name", "local",
                                                 *common))
        world = children.start("world", zenform_argv(
            "world", str(args.scenario), *common, *overrides, *relays, "--wait-recorder", "--progress",
            "--process-faults", "stdio", "--start-timeout", str(args.start_timeout),
            "--summary-json", str(summary_file)), capture_stdio=True)
        for i, name in enumerate(robots):
            children.start(name, zenform_argv("robot", "--id", str(i), *common))
        progress = _Progress(world, enabled=not args.quiet and sys.stderr.isatty(), on_fault=faults)
        warned: set[int] = set()
        while world.poll() is None:
            for name in ("router", "recorder", *(["relay"] if args.relay else [])):
                if children.procs[name].poll() is not None:
                    raise ZenformError(f"the {name} exited ({children.last_line(name) or 'no message'}); "
                                       f"logs in {children.logdir}")
            with faults.lock:
                for name in robots:
                    proc = children.procs[name]
                    if proc.poll() is not None and name not in faults.intended_exits and id(proc) not in warned:
                        warned.add(id(proc))
                        print(f"\nzenform: warning: {name} exited with code {proc.returncode}; "
                              f"the run goes on (log: {children.logdir / (name + '.log')})", file=sys.stderr)
            progress.draw()
            time.sleep(0.1)
        progress.draw()
        progress.finish()
        if world.returncode != 0:
            raise ZenformError(f"the world failed: {children.last_line('world') or 'no message'}")
    except KeyboardInterrupt:
        interrupted = True
        children.stop(["world"], 10.0)
    finally:
        for name in list(children.procs):  # a frozen robot must be thawed to hear SIGTERM
            signal_group(children.procs[name], signal.SIGCONT)
        children.stop([n for n in children.procs if n.startswith(("robot-", "babbler-"))], 5.0)
        children.stop(["relay"], 5.0)
        children.stop(["recorder"], 30.0)
        children.stop(["router"], 5.0)
        children.close()
    if not summary_file.exists():
        if interrupted:
            return 130
        raise ZenformError(f"the world wrote no summary; logs in {children.logdir}")
    summary = json.loads(summary_file.read_text())
    summary["log_path"] = str(log_path)
    if args.summary_json:
        Path(args.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    print(format_summary(summary))
    rec = children.procs.get("recorder")
    if rec is not None and rec.returncode not in (0, None):
        raise ZenformError(f"the recorder failed: {children.last_line('recorder')}")
    return 130 if interrupted else 0
