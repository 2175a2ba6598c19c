"""`zenform run`: a whole swarm on this machine, each role its own OS process.

The world's own session is the run's router (`zenform world --listen`), as `zenform bench`
measures; `--separate-router` (and secure mode, always) puts a `zenform router` in between.
Start order: world (listening), recorder (the world waits for it), robots. At the end the
world writes its summary, says `{"finished": true}` on stdout and keeps its session open;
the launcher stops the robots (each announces its exit), then the recorder (closes the MCAP
file), and only then stops the world (SIGTERM). The world's process faults reach the
launcher as announcements on the bus, which it acknowledges there (see zenform.host.faults). Every child runs in its own process
group and is stopped by pid, whatever happens here: normal end, a crash of any child, or
Ctrl-C.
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
    free_port,
    interrupt_on_signals,
    signal_group,
    wait_for_port,
    zenform_argv,
)
from .faults import ChildRobots, FaultListener, ProcessFaults, client_bus

LEASE_MS = 1000
MAX_WORLD_RESTARTS = 5  # --restart-world on-failure: a world that keeps dying is given up on


def _supervise(world, progress, children, faults, robots: list[str], others: list[str], warned: set[int]) -> None:
    """Until the world ends its run or exits: the other children must live; a robot that exits
    is a warning (the run goes on); progress is drawn."""
    while world.poll() is None and not progress.finished.is_set():
        for name in others:
            if children.procs[name].poll() is not None:
                raise ZenformError(f"the {name} exited ({children.last_line(name) or 'no message'}); "
                                   f"logs in {children.logdir}")
        for name in faults.unexpected_exits(children.procs, robots, warned):
            print(f"\nzenform: warning: {name} exited with code {children.procs[name].returncode}; "
                  f"the run goes on (log: {children.logdir / (name + '.log')})", file=sys.stderr)
        progress.draw()
        time.sleep(0.1)


def _may_restart(args: argparse.Namespace, world: subprocess.Popen, log_paths: list[Path]) -> bool:
    """`--restart-world on-failure`: a world that died mid-run (not one that refused its input,
    exit code 2) is restarted, up to MAX_WORLD_RESTARTS times."""
    return (getattr(args, "restart_world", "no") == "on-failure" and world.returncode not in (0, 2)
            and len(log_paths) <= MAX_WORLD_RESTARTS)


class _Progress:
    """Reads the world's JSON lines: progress (drawn as one status line on a terminal) and the end
    of the run (`finished`: the summary is written; the world keeps its session open until `release`)."""

    def __init__(self, world: subprocess.Popen, enabled: bool) -> None:
        self.latest: dict = {}
        self.enabled = enabled
        self.finished = threading.Event()
        if world.stdout is None:
            raise ValueError("the world must be started with capture_stdio=True: its progress comes on stdout")
        self._world = world
        self._from_world = world.stdout
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        from ..progress import Bar

        self._bar = Bar("run", quiet=not enabled)  # drawn (rich, on stderr) from the first progress line
        self._drawn = False

    def release(self, timeout_s: float) -> None:
        """Tell the world it may close its session and exit (SIGTERM); wait for it."""
        if self._world.poll() is None:
            signal_group(self._world, signal.SIGTERM)
        try:
            self._world.wait(timeout_s)
        except subprocess.TimeoutExpired:
            pass  # the caller's stop() signals it

    def _read(self) -> None:
        for raw in self._from_world:
            try:
                line = json.loads(raw)
            except ValueError:
                continue
            if not isinstance(line, dict):
                continue
            if line.get("finished") is True:
                self.finished.set()
            else:
                self.latest = line

    def draw(self) -> None:
        """The world's last progress line as the bar: ticks done of the run's, sim time, ticks/s."""
        p = self.latest
        if not self.enabled or not p:
            return
        try:
            tick, ticks, wall_s, sim_s = int(p["tick"]), int(p["ticks"]), float(p["wall_s"]), float(p["sim_time_s"])
        except (KeyError, TypeError, ValueError):
            return
        if not self._drawn:
            self._bar.total = ticks
            self._bar.__enter__()
            self._drawn = True
        rate = tick / wall_s if wall_s > 0 else 0.0
        self._bar.update(tick, total=ticks if ticks != self._bar.total else None,
                         description=f"run: t = {sim_s:7.2f} s {rate:7.0f} ticks/s")

    def finish(self, ticks_run: int | None = None) -> None:
        """Leave the bar on a line of its own, at `ticks_run` (the summary's: the world reports its
        progress every 0.2 s, not at its last tick) or as it last was."""
        if ticks_run is not None and self._drawn:
            self._bar.update(ticks_run)
        self._bar.close()


def _ticks_run(summary_file: Path) -> int | None:
    """The ticks the world's summary says it ran (None if it cannot be read)."""
    try:
        ticks = json.loads(summary_file.read_text()).get("ticks")
    except (OSError, ValueError, AttributeError):
        return None
    return ticks if isinstance(ticks, int) else None


def _check_secure_dir(directory: str, swarm: str, robots: int) -> None:
    """Every identity the run needs, checked before any process starts (one line if one is wrong)."""
    from protocol.secure import SecureProfile, robot_identity

    for identity in ("router", "recorder", "world", *(robot_identity(i) for i in range(robots))):
        SecureProfile.load(directory, identity, swarm)


def run(args: argparse.Namespace) -> int:
    """`zenform run`: check the scenario, start the world (the router unless `--separate-router` or
    secure mode), recorder, relay and one process per robot, carry out the world's process faults,
    stop everything in order and print the summary; 130 if interrupted."""
    from protocol import Keys, check_endpoint

    # Ctrl-C and SIGTERM stop the run cleanly, even where the caller started us with SIGINT
    # ignored (a non-interactive shell's background job, some CI runners).
    interrupt_on_signals()
    from world.scenario.faultplan import delay_margin_warnings
    from world.scenario.file import load_scenario
    from world.scenario.placement import initial_positions

    scenario = load_scenario(args.scenario, robots=args.robots, duration_s=args.duration, seed=args.seed)
    initial_positions(scenario, scenario.rng("initial"))  # an impossible start fails here, before any process
    for warning in delay_margin_warnings(scenario.faults, scenario.control.k_r, scenario.control.k_theta):
        print(f"zenform: warning: {warning}", file=sys.stderr)
    keys = Keys(args.swarm)
    if args.relay and getattr(args, "restart_world", "no") != "no":
        raise BadInput("--restart-world with --relay: a relay's seeded sensing streams cannot follow a resumed world")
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
    log_paths = [log_path]  # and one more for each time a world took over a crashed one's run
    for old_log in out.glob(f"{stem}.resumed-*.mcap"):  # a former run's: they would read as this run's
        old_log.unlink()
    logdir = out / f"{stem}.logs"
    if logdir.exists():
        for old in logdir.glob("*.log"):
            old.unlink()
    from .spawn import ForkingChildren

    try:
        children = ForkingChildren(logdir)  # robots (and their restarts) come from a fork server
    except OSError as exc:
        raise BadInput(f"--out {out}: cannot hold {logdir.name}/ ({exc.strerror})") from None
    summary_file = children.logdir / "summary.json"
    summary_file.unlink(missing_ok=True)
    # A short lease on every link, so a frozen process is noticed in about a second.
    secure_args = ["--secure", str(secure)] if secure else []
    link = ["--swarm", keys.swarm, "--lease-ms", str(LEASE_MS), *secure_args]
    common = ["--connect", endpoint, *link]
    overrides = []
    for flag, value in (("--robots", args.robots), ("--duration", args.duration), ("--seed", args.seed)):
        if value is not None:
            overrides += [flag, str(value)]
    robots = [f"robot-{i}" for i in range(scenario.count)]
    faults = ProcessFaults(ChildRobots(children, lambda i: zenform_argv("robot", "--id", str(i), *common),
                                       lambda i: zenform_argv("babble", "--id", str(i), *common)))
    # The world's own session is the router (one hop less per message, as `zenform bench` measures)
    # unless asked otherwise, or in secure mode: there the router enforces the access rules with
    # the router identity's certificate, which the world's does not carry.
    separate_router = bool(getattr(args, "separate_router", False) or secure)
    interrupted = False
    progress: _Progress | None = None
    listener: FaultListener | None = None
    try:
        children.prestart()  # it imports what a robot needs while the world starts
        if separate_router:
            router = children.start("router", zenform_argv("router", "--listen", endpoint, "--swarm", keys.swarm,
                                                           "--lease-ms", str(LEASE_MS), *secure_args))
            wait_for_port(port, router, 10.0)
            world_link = common
        else:
            world_link = ["--listen", endpoint, *link]
        relays = ["--relays", "1"] if args.relay else []

        def start_world(resume: Path | None) -> tuple[subprocess.Popen, _Progress]:
            """The world (listening, unless a separate router runs), then the recorder it waits for."""
            world = children.start("world", zenform_argv(
                "world", str(args.scenario), *world_link, *overrides, *relays, "--wait-recorder", "--progress",
                "--process-faults", "wait", "--start-timeout", str(args.start_timeout),
                "--summary-json", str(summary_file), *(["--resume", str(resume)] if resume else []),
                *(["--timing-json", str(args.timing_json)] if getattr(args, "timing_json", None) else [])),
                capture_stdio=True)
            progress = _Progress(world, enabled=not args.quiet and sys.stderr.isatty())
            if not separate_router:
                try:
                    wait_for_port(port, world, 30.0)
                except ZenformError:
                    if world.poll() is None:
                        raise
                    raise ZenformError(f"the world exited at start-up ({children.last_line('world') or 'no message'})"
                                       f"; logs in {children.logdir}") from None
            children.start("recorder", zenform_argv("record", "-o", str(log_paths[-1]), *common))
            return world, progress

        # The world's process faults (the scenario's and zenform chaos's), heard on the bus and
        # acknowledged there (see zenform.host.faults); listening before the world starts, so none is
        # missed. In secure mode with the world's identity, which the launcher holds.
        profile = None
        if secure:
            from protocol.secure import SecureProfile

            profile = SecureProfile.load(secure, "world", keys.swarm)
        listener = FaultListener(lambda: client_bus([endpoint], LEASE_MS, secure=profile), keys, faults, "run", "run")
        world, progress = start_world(None)
        while not listener.opened.wait(0.1) and world.poll() is None:
            pass  # its session is up before any robot starts: no fault of theirs can be missed
        if args.relay:
            children.start("relay", zenform_argv("relay", "--robots", f"0-{scenario.count - 1}", "--name", "local",
                                                 *common))
        for i, name in enumerate(robots):
            children.start(name, zenform_argv("robot", "--id", str(i), *common))
        warned: set[int] = set()
        others = [*(["router"] if separate_router else []), "recorder", *(["relay"] if args.relay else [])]
        while True:
            _supervise(world, progress, children, faults, robots, others, warned)
            if progress.finished.is_set() or world.returncode == 0 or not _may_restart(args, world, log_paths):
                break
            # The world died mid-run: close its log (the recorder stops cleanly), then a new world
            # takes over from the last state in it, recorded to a file of its own; the robots,
            # still running, reconnect and carry on (see world.model.resume_point).
            print(f"\nzenform: warning: the world died (exit code {world.returncode}); restarting it from "
                  f"{log_paths[-1].name} (restart {len(log_paths)} of {MAX_WORLD_RESTARTS})", file=sys.stderr)
            progress.finish()
            children.stop(["recorder"], 30.0)
            log_paths.append(out / f"{stem}.resumed-{len(log_paths)}.mcap")
            world, progress = start_world(log_paths[-2])
        progress.draw()
        progress.finish(_ticks_run(summary_file) if progress.finished.is_set() else None)
        if not progress.finished.is_set() and world.wait() != 0:
            raise ZenformError(f"the world failed: {children.last_line('world') or 'no message'}")
    except KeyboardInterrupt:
        interrupted = True
        current = children.procs.get("world")
        if current is not None and current.poll() is None:  # it ends the run early and writes its summary
            signal_group(current, signal.SIGTERM)
            deadline = time.monotonic() + 10.0
            while (current.poll() is None and not (progress and progress.finished.is_set())
                   and time.monotonic() < deadline):
                time.sleep(0.05)
    finally:
        if listener is not None:  # no fault is carried out while the run stops
            listener.close()
        # Stop order: robots (each announces its exit), relay, recorder (closes the MCAP file),
        # then the world, which may be the router all of them still talk through.
        for name in list(children.procs):  # a frozen robot must be thawed to hear SIGTERM
            signal_group(children.procs[name], signal.SIGCONT)
        children.stop([n for n in children.procs if n.startswith(("robot-", "babbler-"))], 5.0)
        children.stop(["relay"], 5.0)
        children.stop(["recorder"], 30.0)
        if progress is not None:
            if not progress.finished.is_set():  # an error here: the world ends its run early too
                signal_group(children.procs["world"], signal.SIGTERM)
            progress.release(10.0)
        children.stop(["world"], 5.0)
        children.stop(["router"], 5.0)
        children.close()
    if not summary_file.exists():
        if interrupted:
            return 130
        raise ZenformError(f"the world wrote no summary; logs in {children.logdir}")
    summary = json.loads(summary_file.read_text())
    summary["log_path"] = str(log_path)
    if len(log_paths) > 1:
        summary["log_paths"] = [str(p) for p in log_paths]
        print(f"zenform: the world was restarted {len(log_paths) - 1} times; the run's logs, read as one: "
              f"{' '.join(str(p) for p in log_paths)}", file=sys.stderr)
    if args.summary_json:
        Path(args.summary_json).parent.mkdir(parents=True, exist_ok=True)  # checked when parsed (args.output_file)
        Path(args.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    print(format_summary(summary))
    rec = children.procs.get("recorder")
    if rec is not None and rec.returncode not in (0, None):
        raise ZenformError(f"the recorder failed: {children.last_line('recorder')}")
    return 130 if interrupted else 0
