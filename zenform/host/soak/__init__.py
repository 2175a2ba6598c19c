"""`zenform soak`: a realtime swarm under continual, seeded random chaos, and an account of it.

The soak is its own launcher, as `zenform run --separate-router` is (a `zenform router`, the
world as its client, the recorder, one process per robot, each in its own process group), so
that it can also restart the router. Its chaos is planned from the seed before the run
starts (`chaos_plan`): one step at a random time in each `--chaos-every` slot, the kinds
drawn from a shuffled bag so that every kind comes round: a kill (and, a few seconds later,
a restart of the slot), a freeze, a restart, a babbler, a link delay, a link drop, a router
restart. Faults reach the world as `zenform chaos` sends them (a plan on `<ns>/world/faults`,
times counted from the world's now); the world announces each window's start and end, and
the soak, as the launcher, carries out the process faults on its own children through
`ProcessFaults` (`chaos.ProcessActions`). The router restart is the soak's own: SIGKILL, a
pause, a new router on the same port.

After the run it reads the MCAP log (`analyse`) and reports, as text and as JSON next to the
log (`<stem>.report.json`): the faults applied and whether the swarm came back after each;
the losses and returns the world logged; each process's published count (the world's
`run_end`, each robot's `robot_exit`, each babbler's last line) against what the log holds
per key, every difference explained or a failure; RSS and open descriptors of the world,
the recorder and the router (RSS growth over the run's second half within 2 %); that no process is left over; the final
errors. The exit code is 1 if anything failed.

The package: `plan` (the constants, the chaos plan, the realtime scenario), `run` (the
launcher, `Soak`, and its `SoakRecord`), `procs` (samples and leftovers from /proc), `analysis`
(the log accounted for), `memory` (the growth criterion), `report` (the text); the verb here.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import secrets
import sys
from pathlib import Path

from protocol.errors import BadInput, ZenformError

from ...args import duration, integer, size
from ...logs.recorder import MIN_SPLIT_SIZE
from .analysis import analyse
from .plan import (
    KINDS,
    PROCESS_STEPS,
    ROUTER_CLEAR_S,
    SETTLE_S,
    TAIL_MIN_S,
    WARMUP_S,
    ChaosStep,
    chaos_plan,
    realtime_scenario,
    tail_s,
    toml_value,
)
from .report import format_report
from .run import Soak, SoakRecord

__all__ = ["KINDS", "PROCESS_STEPS", "ROUTER_CLEAR_S", "SETTLE_S", "WARMUP_S", "ChaosStep", "Soak", "SoakRecord",
           "add_arguments", "analyse", "chaos_plan", "format_report", "realtime_scenario", "run_soak", "tail_s",
           "toml_value"]


DEFAULT_SPLIT_SIZE = 32_000_000  # the recorder's --split-size in a soak (see --split-size's help)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The `zenform soak` arguments."""
    p.add_argument("scenario", help="scenario TOML file (run in realtime mode, whatever it says)")
    p.add_argument("--duration", type=duration(0, strict=True), default=600.0, metavar="D",
                   help="how long the swarm runs (e.g. 60s, 10m; default 10m)")
    p.add_argument("--chaos-every", type=duration(0, strict=True), default=5.0, metavar="D",
                   help="one fault at a random time in every slot this long (default 5s)")
    p.add_argument("--seed", type=integer(0), metavar="S",
                   help="the scenario's seed and the chaos's (default: the scenario's)")
    p.add_argument("--robots", type=integer(1), metavar="N", help="override the robot count")
    p.add_argument("--out", default="runs", metavar="DIR",
                   help="where the log, the process logs and the report go (default runs/)")
    p.add_argument("--swarm", metavar="NAME", help="swarm name (default: soak-<seed>-<random>)")
    p.add_argument("--split-size", type=size(MIN_SPLIT_SIZE), default=DEFAULT_SPLIT_SIZE, metavar="BYTES",
                   help="the recorder starts its next file once one passes BYTES (default 32MB): an open MCAP "
                        "file's writer holds every chunk's index until it closes, about 9 kB a chunk at N = 30, "
                        "so splitting is what bounds the recorder's memory in a long soak")
    p.add_argument("--quiet", "-q", action="store_true", help="print only the report")


def run_soak(args: argparse.Namespace) -> int:
    """`zenform soak`: run it, read the log, print and write the report; 1 if anything failed."""
    from protocol.keys import check_swarm
    from world.scenario.placement import initial_positions

    from ..children import interrupt_on_signals

    interrupt_on_signals()
    scenario, text = realtime_scenario(args.scenario, args.robots, args.duration, args.seed)
    initial_positions(scenario, scenario.rng("initial"))  # an impossible start fails here, before any process
    if args.duration < 2 * WARMUP_S + TAIL_MIN_S:
        raise BadInput(f"--duration {args.duration:g} s: a soak needs at least {2 * WARMUP_S + TAIL_MIN_S:g} s "
                       "(a warm-up, chaos, a quiet end)")
    if args.chaos_every > args.duration - WARMUP_S - tail_s(args.duration):
        raise BadInput(f"--chaos-every {args.chaos_every:g} s: longer than the soak's chaos "
                       f"({args.duration - WARMUP_S - tail_s(args.duration):g} s of {args.duration:g})")
    swarm = check_swarm(args.swarm) if args.swarm else f"soak-{scenario.seed}-{secrets.token_hex(3)}"
    stem = (re.sub(r"[^A-Za-z0-9_.-]+", "-", scenario.name) or "run") + "-soak"
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        scenario_path = out / f"{stem}.scenario.toml"
        scenario_path.write_text(text)
    except OSError as exc:
        raise BadInput(f"--out {out}: cannot write there ({exc.strerror})") from None
    max_gain = max(scenario.control.k_r, scenario.control.k_theta)
    steps = chaos_plan(scenario.rng("soak-chaos"), scenario.count, scenario.duration_s, args.chaos_every, max_gain)
    soak = Soak(args, scenario, scenario_path, steps, out / stem, swarm)
    rec = soak.run()
    if rec.interrupted:
        print("zenform soak: interrupted; no report", file=sys.stderr)
        return 130
    if not soak.log_files():
        raise ZenformError(f"the recorder wrote no log; logs in {soak.logdir}")
    # What the soak did, as it saw it: with the log, all `analyse` reads (a post-mortem can redo it).
    (soak.logdir / "soak-record.json").write_text(json.dumps(dataclasses.asdict(rec), indent=1) + "\n")
    report = analyse(rec, soak.log_path, scenario, steps, soak.log_files())
    report["plan"] = [dataclasses.asdict(s) for s in steps]
    report["samples"] = rec.samples
    report_path = out / f"{stem}.report.json"
    report_path.write_text(json.dumps(report, indent=2) + "\n")
    print(format_report(report))
    print(f"  report          {report_path}")
    return 0 if report["verdict"] == "pass" else 1
