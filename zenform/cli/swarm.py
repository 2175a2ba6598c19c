"""The verbs that start a whole swarm or a piece of one that is not a role: `run` (a whole run on
this machine), `soak` (a realtime swarm under continual chaos), `bench` (how many robots, how
fast), `babble` (a faulty robot) and `router` (a Zenoh router). `run`, `soak` and `bench` import
their launchers only when they run."""

from __future__ import annotations

import argparse
import sys

from ..args import duration, integer, number, output_dir, output_file
from ..roles.common import add_zenoh_arguments, close_bus, open_bus, zenoh_options
from .common import QUIET_HELP


def register_run(sub) -> None:
    """`run`."""
    r = sub.add_parser("run", help="run a scenario: world (the router), recorder and one process per robot")
    r.add_argument("scenario", help="scenario TOML file")
    r.add_argument("--out", default="runs", type=output_dir, help="output directory for the MCAP log and process logs (default runs/)")
    r.add_argument("--summary-json", type=output_file, metavar="FILE", help="write the run summary as JSON")
    r.add_argument("--timing-json", type=output_file, metavar="FILE",
                   help="write the world's wall-clock figures of the run (ticks/s, tick time, latency; "
                        "not reproducible, so not in the summary)")
    r.add_argument("--robots", type=integer(0), metavar="N", help="override the robot count")
    r.add_argument("--duration", type=duration(0, strict=True), metavar="S", help="override the duration (s)")
    r.add_argument("--seed", type=integer(0), metavar="N", help="override the seed")
    r.add_argument("--swarm", default="default", help="swarm name (default: default)")
    r.add_argument("--listen", metavar="EP", help="router endpoint (default: a free loopback port)")
    r.add_argument("--separate-router", action="store_true",
                   help="a zenform router process between all the others (always in secure mode); "
                        "by default the world's own session is the router")
    r.add_argument("--start-timeout", type=duration(0, strict=True), default=60.0, metavar="S",
                   help="how long to wait for every process to come up (default 60)")
    r.add_argument("--quiet", "-q", action="store_true", help=QUIET_HELP)
    r.add_argument("--restart-world", choices=("no", "on-failure"), default="no",
                   help="on-failure: a world that dies mid-run is restarted from the last state its log holds "
                        "(zenform world --resume), recorded to NAME.resumed-K.mcap; the robots carry on")
    r.add_argument("--relay", action="store_true",
                   help="sensing from a relay process fed by world/state (as on a robot host), not from the world")
    r.add_argument("--secure", metavar="DIR", help="secure mode for every process: tls/ links, mutual TLS, "
                   "passwords and access control from DIR (zenform secure init)")
    r.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    """`zenform run`: a whole run on this machine (world, recorder, one process per robot)."""
    from ..host.launch import run

    return run(args)


def register_babble(sub) -> None:
    """`babble`."""
    bb = sub.add_parser("babble", help="a babbling robot (fault injection): garbage and others' commands")
    bb.add_argument("--id", type=integer(0), required=True, help="the slot it babbles as")
    bb.add_argument("--rate", type=number(0, strict=True), default=200.0, metavar="HZ", help="messages per second")
    add_zenoh_arguments(bb)
    bb.set_defaults(func=cmd_babble)


def cmd_babble(args: argparse.Namespace) -> int:
    """`zenform babble`: a faulty robot for slot `--id` that sends garbage and others' commands at
    `--rate` until stopped; prints how many it sent."""
    from agents.babbler import babble
    from protocol.process import stop_on_signals

    stop = stop_on_signals()
    keys, bus = open_bus(zenoh_options(args), "babble", robot_id=args.id)
    try:
        sent = babble(bus, keys, args.id, stop, rate_hz=args.rate)
        import os

        from protocol.control import BabbleReport

        # The count, typed, on the bus (the soak takes it from here); the line below is for a human.
        bus.publisher(keys.babble_report(args.id)).put(BabbleReport(args.id, os.getpid(), sent).encode())
    finally:
        close_bus(bus)
    print(f"babbled {sent} messages", file=sys.stderr)  # for a human reading its log: nothing parses it
    return 0


def register_soak(sub) -> None:
    """`soak`."""
    from ..host.soak import add_arguments

    sk = sub.add_parser("soak", help="a realtime swarm under continual random chaos, and what it lost and kept")
    add_arguments(sk)
    sk.set_defaults(func=cmd_soak)


def cmd_soak(args: argparse.Namespace) -> int:
    """`zenform soak`: a realtime swarm under continual seeded chaos, and the report of what it
    lost and kept (exit code 1 if anything failed)."""
    from ..host.soak import run_soak

    return run_soak(args)


def register_bench(sub) -> None:
    """`bench`."""
    from ..bench.measure import add_arguments, cmd_bench

    bn = sub.add_parser("bench", help="how many robots, how fast: throughput, real time, start-up, memory, replay")
    add_arguments(bn)
    bn.set_defaults(func=cmd_bench)


def register_router(sub) -> None:
    """`router`."""
    o = sub.add_parser("router", help="a Zenoh router (Python, mode router)")
    add_zenoh_arguments(o, listen=True)
    o.set_defaults(func=cmd_router)


def cmd_router(args: argparse.Namespace) -> int:
    """`zenform router`: a Zenoh router session on `--listen` (default the standard local endpoint)
    for the other processes to connect through, until a signal stops it."""
    from dataclasses import replace

    from protocol.process import stop_on_signals

    z = zenoh_options(args)
    if not z.listen:
        z = replace(z, listen=(z.default_endpoint(),))
    stop = stop_on_signals()
    _keys, bus = open_bus(z, "router", mode="router")
    print(f"zenform router listening on {', '.join(z.listen)}", file=sys.stderr, flush=True)
    try:
        stop.wait()
    finally:
        close_bus(bus)
    return 0
