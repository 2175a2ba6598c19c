"""The world role (`zenform world`): load the scenario, run its tick loop (physics, sensing,
faults) to the end, write the summary and timing files asked for, and print the summary unless
progress went to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field

from protocol.errors import BadInput

from ..args import duration, integer, output_file, start_after
from .common import (
    ZenohOptions,
    add_zenoh_arguments,
    close_bus,
    open_bus,
    write_json,
    zenoh_options,
)

VERB = "world"


@dataclass(frozen=True)
class WorldConfig:
    """One world process: its scenario (with the overrides given), when it starts, what it writes."""

    scenario: str  # the scenario TOML file
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)  # with `listen`, the world is the router
    robots: int | None = None  # overrides of the scenario's robot count, duration (s) and seed
    duration_s: float | None = None
    seed: int | None = None
    summary_json: str | None = None
    timing_json: str | None = None
    wait_recorder: bool = False
    start_timeout_s: float = 60.0
    progress: bool = False  # progress as JSON lines on stdout (then no summary printed)
    start_after_robots: int | None = None  # start once this many robots are up ...
    start_after_s: float | None = None  # ... or after this long with those there
    relays: int | None = None
    process_faults: str = "none"  # "wait" ("stdio", its former name): a launcher owns every robot
    resume: str | None = None  # a crashed world's log to take the run over from


def add_arguments(w: argparse.ArgumentParser) -> None:
    """The flags of `zenform world` (its Zenoh options included)."""
    w.add_argument("scenario", help="scenario TOML file")
    w.add_argument("--robots", type=integer(0), metavar="N")
    w.add_argument("--duration", type=duration(0, strict=True), metavar="S")
    w.add_argument("--seed", type=integer(0), metavar="N")
    w.add_argument("--summary-json", type=output_file, metavar="FILE", help="write the run summary as JSON")
    w.add_argument("--wait-recorder", action="store_true", help="start only once a recorder is alive")
    w.add_argument("--start-timeout", type=duration(0, strict=True), default=60.0, metavar="S",
                   help="give up if the robots are not all alive by then (default 60)")
    w.add_argument("--progress", action="store_true", help="write progress as JSON lines on stdout")
    w.add_argument("--start-after", type=start_after, action="append", default=[], metavar="N|Ss",
                   help="start once N robots are up (e.g. 5), or after S seconds with those there (e.g. 30s); "
                        "both may be given, the first met wins (default: every robot)")
    w.add_argument("--relays", type=integer(0), metavar="N",
                   help="sensing relays (zenform relay) on the robots' hosts may take robots' sensing over; "
                        "wait for N of them before the first tick (0: none); the world senses every robot "
                        "no relay serves (default: no relays, the world senses every robot)")
    w.add_argument("--process-faults", choices=("wait", "stdio", "none"), default="none",
                   help="wait (stdio: its former name): started by a launcher that owns every robot: hold each "
                        "scenario process fault's tick until its acknowledgements (on <ns>/world/acks); at the "
                        "end print {\"finished\": true} and keep the session open until SIGTERM or the "
                        "launcher exits")
    w.add_argument("--timing-json", type=output_file, metavar="FILE", help="write wall-clock figures of the run (zenform bench)")
    w.add_argument("--resume", metavar="LOG",
                   help="take over a crashed world's run: start from the last state LOG holds (tick, positions, "
                        "velocities, goals, slot holders), closed or still being recorded; the robots carry on")
    add_zenoh_arguments(w, listen=True)


def config_from(args: argparse.Namespace) -> WorldConfig:
    """The config the flags of `add_arguments` gave (the last `--start-after` of each kind counts)."""
    robots_needed = [v for kind, v in args.start_after if kind == "robots"]
    seconds = [v for kind, v in args.start_after if kind == "seconds"]
    return WorldConfig(scenario=args.scenario, zenoh=zenoh_options(args), robots=args.robots,
                       duration_s=args.duration, seed=args.seed, summary_json=args.summary_json,
                       timing_json=args.timing_json, wait_recorder=args.wait_recorder,
                       start_timeout_s=args.start_timeout, progress=args.progress,
                       start_after_robots=int(robots_needed[-1]) if robots_needed else None,
                       start_after_s=seconds[-1] if seconds else None, relays=args.relays,
                       process_faults=args.process_faults, resume=args.resume)


def main(config: WorldConfig) -> int:
    """Run the world to the end of its scenario: exit code 0, or a ZenformError."""
    from protocol.process import stop_on_signals
    from world.node.process import WorldNode
    from world.scenario.faultplan import delay_margin_warnings
    from world.scenario.file import load_scenario

    scenario = load_scenario(config.scenario, robots=config.robots, duration_s=config.duration_s, seed=config.seed)
    for warning in delay_margin_warnings(scenario.faults, scenario.control.k_r, scenario.control.k_theta):
        print(f"zenform: warning: {warning}", file=sys.stderr)
    if config.start_after_robots is not None and config.start_after_robots > scenario.count:
        raise BadInput(f"--start-after {config.start_after_robots}: the scenario has {scenario.count} robots")
    resume = None
    if config.resume:  # read and checked before anything connects: a bad log is refused in one line
        if config.relays is not None:
            raise BadInput("--resume with --relays: a relay's seeded sensing streams cannot follow a resumed world")
        from ..logs.reader import is_complete
        from ..logs.resume import read_resume_point

        resume = read_resume_point(config.resume, scenario, config.zenoh.swarm)
        how = "" if is_complete(config.resume) else " (an open log: its last complete world state)"
        print(f"zenform world: resuming {config.resume} at tick {resume.tick} of {scenario.ticks}{how}",
              file=sys.stderr)
    stop = stop_on_signals()
    # With --listen the world's own session is the router (no hop through a separate one).
    keys, bus = open_bus(config.zenoh, VERB, mode="router" if config.zenoh.listen else "client")
    launched = config.process_faults in ("wait", "stdio")  # started by a launcher that owns every robot
    linger_s = None  # Zenoh's LINGER_S, unless the run ended well
    try:
        node = WorldNode(bus, keys, scenario, wait_recorder=config.wait_recorder,
                         start_timeout_s=config.start_timeout_s, progress=config.progress,
                         wait_process_faults=launched,
                         start_after_robots=config.start_after_robots, start_after_s=config.start_after_s,
                         relays=config.relays, resume=resume)
        summary = node.run(stop)
        from ..summary import robot_model_summary

        model = robot_model_summary(scenario)
        if model is not None:  # the summary names a model other than points (`zenform run` prints it)
            summary["robot_model"] = model
        if config.summary_json:
            write_json(config.summary_json, summary)
        if config.timing_json:
            write_json(config.timing_json, node.timing())
        if launched:
            _hold_for_launcher()
        from protocol.bus import linger_after

        # Its last put is the run_end event (or a late rejection's): held for the launcher,
        # that left long ago, and the session closes at once.
        linger_s = linger_after(node.events.last_put_s)
    finally:
        close_bus(bus, linger_s)
    if not config.progress:
        from ..summary import format_summary

        print(format_summary(summary))
    return 0


def _hold_for_launcher() -> None:
    """The run is over and its summary written: say so on stdout, then keep this session open
    until the launcher signals (SIGTERM) or is gone. When the world is the run's router, the
    robots' exit events and the recorder's last messages still need it."""
    import os

    from protocol.process import stop_on_signals

    released = stop_on_signals()  # a fresh flag: the run's own may already be set (SIGTERM ended it)
    launcher = os.getppid()
    print(json.dumps({"finished": True}), flush=True)
    while not released.wait(0.2) and os.getppid() == launcher:
        pass
