"""`zenform run`: a whole swarm on this machine, each role its own OS process.

The world's own session is the run's router (`zenform world --listen`), as `zenform bench`
measures; `--separate-router` (and secure mode, always) puts a `zenform router` in between.
Start order: world (listening), recorder (the world waits for it), robots. At the end the
world writes its summary, says `{"finished": true}` on stdout and keeps its session open;
the launcher stops the robots (each announces its exit), then the recorder (closes the MCAP
file), and only then stops the world (SIGTERM). The world's process faults reach the
launcher as announcements on the bus, which it acknowledges there (see zenform.host.faults). Every child runs in its own process
group and is stopped by pid, whatever happens here: normal end, a crash of any child, or
Ctrl-C. The swarm is declared in `topology.run_topology` and started and stopped by a
`launcher.Launcher`, as `zenform soak` and `zenform bench` start theirs; the world's pipe is
`world_pipe.WorldProgress`.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import subprocess
import sys
from pathlib import Path

from protocol.errors import BadInput, ZenformError

from ..summary import format_summary
from .children import free_port, interrupt_on_signals, signal_group
from .faults import ChildRobots, FaultListener, ProcessFaults, client_bus
from .launcher import Launcher, forking_children
from .topology import LEASE_MS, MAX_WORLD_RESTARTS, Topology, run_topology
from .world_pipe import WorldProgress

__all__ = ["LEASE_MS", "MAX_WORLD_RESTARTS", "run"]


def _supervise(world, progress, launcher: Launcher, faults, warned: set[int]) -> None:
    """Until the world ends its run or exits: the other children must live; a robot that exits
    is a warning (the run goes on); progress is drawn."""
    children = launcher.children
    while world.poll() is None and not progress.finished.is_set():
        launcher.check()
        for name in faults.unexpected_exits(children.procs, launcher.robots(), warned):
            print(f"\nzenform: warning: {name} exited with code {children.procs[name].returncode}; "
                  f"the run goes on (log: {children.logdir / (name + '.log')})", file=sys.stderr)
        progress.draw()
        progress.finished.wait(0.1)  # the world's word that its run is over ends the wait at once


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


def _fault_listener(secure: str | None, keys, endpoint: str, faults: ProcessFaults) -> FaultListener:
    """The listener that carries out the world's process faults (the scenario's and zenform chaos's)
    and acknowledges them on the bus (see zenform.host.faults); in secure mode with the world's
    identity, which the launcher holds."""
    profile = None
    if secure:
        from protocol.secure import SecureProfile

        profile = SecureProfile.load(secure, "world", keys.swarm)
    return FaultListener(lambda: client_bus([endpoint], LEASE_MS, secure=profile), keys, faults, "run", "run")


def _release(progress: WorldProgress | None, children) -> None:
    """Before the world is stopped: an error here ends its run early too; then it is released."""
    if progress is not None:
        if not progress.finished.is_set():
            signal_group(children.procs["world"], signal.SIGTERM)
        progress.release(10.0)


def run(args: argparse.Namespace) -> int:
    """`zenform run`: check the scenario, start the world (the router unless `--separate-router` or
    secure mode), recorder, relay and one process per robot, carry out the world's process faults,
    stop everything in order and print the summary; 130 if interrupted."""
    from protocol import Keys, check_endpoint

    # Ctrl-C and SIGTERM stop the run cleanly, even where the caller started us with SIGINT
    # ignored (a non-interactive shell's background job, some CI runners).
    got = interrupt_on_signals()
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
    children = forking_children(logdir, out)  # robots (and their restarts) come from a fork server
    summary_file = children.logdir / "summary.json"
    summary_file.unlink(missing_ok=True)
    overrides = []
    for flag, value in (("--robots", args.robots), ("--duration", args.duration), ("--seed", args.seed)):
        if value is not None:
            overrides += [flag, str(value)]

    def topology(resume: Path | None) -> Topology:
        """The run's swarm; a restarted world resumes from `resume`, recording to the latest log."""
        return run_topology(
            scenario=Path(args.scenario), count=scenario.count, endpoint=endpoint, port=port, swarm=keys.swarm,
            log_path=log_paths[-1], summary_file=summary_file, start_timeout_s=args.start_timeout,
            separate_router=bool(getattr(args, "separate_router", False)), secure=secure, relay=bool(args.relay),
            overrides=overrides, resume=resume, timing_json=getattr(args, "timing_json", None),
            restart_world=getattr(args, "restart_world", "no"))

    launcher = Launcher(topology(None), children)
    faults = ProcessFaults(ChildRobots(children, launcher.topology.robot_argv, launcher.topology.babble_argv))
    interrupted = False
    progress: WorldProgress | None = None
    listener: FaultListener | None = None
    try:
        launcher.prestart()  # it imports what a robot needs while the world starts
        launcher.start("router")

        def start_world() -> tuple[subprocess.Popen, WorldProgress]:
            """The world (listening, unless a separate router runs) and beside it the recorder it
            waits for: the recorder's start-up (its imports) overlaps the world's, and its session
            connects once the world's router listens."""
            world = launcher.start("world", "recorder", together=True)["world"]
            progress = WorldProgress(world, enabled=not args.quiet and sys.stderr.isatty())
            return world, progress

        world, progress = start_world()
        # The world's process faults (the scenario's and zenform chaos's), heard on the bus and
        # acknowledged there (see zenform.host.faults). Its session opens once the world's router
        # listens (at once, not at a client's next retry), and is up before any robot starts: none
        # of their faults can be missed (one announced earlier comes in the world's history).
        listener = _fault_listener(secure, keys, endpoint, faults)
        while not listener.opened.wait(0.01) and world.poll() is None:
            pass
        launcher.start("relay", "robots")
        warned: set[int] = set()
        while True:
            _supervise(world, progress, launcher, faults, warned)
            world_restart = launcher.topology.role("world").restart
            if progress.finished.is_set() or not world_restart.allows(world.returncode, len(log_paths) - 1):
                break
            # The world died mid-run: close its log (the recorder stops cleanly), then a new world
            # takes over from the last state in it, recorded to a file of its own; the robots,
            # still running, reconnect and carry on (see world.model.resume_point).
            print(f"\nzenform: warning: the world died (exit code {world.returncode}); restarting it from "
                  f"{log_paths[-1].name} (restart {len(log_paths)} of {world_restart.max_restarts})", file=sys.stderr)
            progress.finish()
            children.stop(["recorder"], 30.0)
            log_paths.append(out / f"{stem}.resumed-{len(log_paths)}.mcap")
            launcher.topology = topology(log_paths[-2])
            world, progress = start_world()
        progress.draw()
        progress.finish(_ticks_run(summary_file) if progress.finished.is_set() else None)
        if not progress.finished.is_set() and world.wait() != 0:
            raise ZenformError(f"the world failed: {children.last_line('world') or 'no message'}")
    except (KeyboardInterrupt, ZenformError) as exc:
        # A failure after a stop signal came is the interrupt's doing (a Ctrl-C of the whole run
        # ended a child still in our process group before our own handler ran): interrupted, not failed.
        if isinstance(exc, ZenformError) and got.signum is None:
            raise
        interrupted = True
        launcher.end_world_early(progress.finished if progress else None)  # it writes its summary
    finally:
        if listener is not None:  # no fault is carried out while the run stops
            listener.close()
        # Stop order: robots (each announces its exit), relay, recorder (closes the MCAP file),
        # then the world, which may be the router all of them still talk through.
        launcher.stop({"world": lambda: _release(progress, children)})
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
