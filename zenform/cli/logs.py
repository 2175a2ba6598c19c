"""The verbs over logs: `info`, `resim`, `replay`, `plot` and `export` (a log as a ROS 2 bag).
Each imports what reads logs (and numpy, for plot) only when it runs."""

from __future__ import annotations

import argparse
import json
import sys

from ..args import duration, integer, number, output_dir, output_file
from ..logs.record_args import key_expression
from ..roles.common import add_zenoh_arguments, close_bus, open_bus, write_json, zenoh_options
from .common import LOG_HELP, QUIET_HELP, log_keys, need_foxglove


def register_logs(sub) -> None:
    """`info`, `resim` and `replay`."""
    i = sub.add_parser("info", help="what a log holds, and the run's metrics recomputed from it")
    i.add_argument("log", nargs="+", help=LOG_HELP)
    i.add_argument("--json", action="store_true", help="print JSON instead of text")
    i.add_argument("--quiet", "-q", action="store_true", help=QUIET_HELP)
    i.set_defaults(func=cmd_info)

    s = sub.add_parser("resim", help="rebuild a run's world from its log and check it reproduces")
    s.add_argument("log", nargs="+", help=LOG_HELP)
    s.add_argument("--scenario", metavar="FILE",
                   help="drive this world instead of the logged one with the logged commands (reports the difference)")
    s.add_argument("--json", action="store_true", help="print the result as JSON (the verdict and where it differs)")
    s.add_argument("--quiet", "-q", action="store_true", help=QUIET_HELP)
    s.set_defaults(func=cmd_resim)

    y = sub.add_parser("replay", help="publish a log again with its recorded timing")
    y.add_argument("log", nargs="+", help=LOG_HELP)
    speed = y.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=number(0, strict=True), default=1.0, metavar="X", help="speed factor (default 1)")
    speed.add_argument("--max-speed", action="store_true", help="as fast as possible, no timing")
    y.add_argument("--loop", action="store_true", help="start again at the end, until interrupted")
    y.add_argument("--topics", nargs="+", type=key_expression, metavar="KEYEXPR",
                   help="only the keys these Zenoh key expressions include (e.g. 'zenform/*/world/state' '**/cmd')")
    y.add_argument("--quiet", "-q", action="store_true", help=QUIET_HELP)
    y.add_argument("--start", type=duration(0), default=0.0, metavar="S", help="skip the first S seconds of the log")
    y.add_argument("--end", type=duration(0), metavar="S", help="stop at S seconds into the log")
    y.add_argument("--paused", action="store_true", help="start paused (resume: space, or the control queryable)")
    y.add_argument("--wait-subscribers", type=duration(0), default=10.0, metavar="S",
                   help="wait up to S s until every key has a subscriber (with --foxglove: until a client "
                        "subscribes) (default 10; 0: do not wait)")
    y.add_argument("--stats-json", type=output_file, metavar="FILE", help="write the timing figures as JSON")
    y.add_argument("--into-world", action="store_true",
                   help="act as the log's robots: answer a live world's sensing with the logged commands")
    y.add_argument("--foxglove", type=integer(1, 65535), nargs="?", const=8765, metavar="PORT",
                   help="serve the log to Foxglove on this WebSocket port (default 8765) instead of the bus")
    y.add_argument("--foxglove-host", default="127.0.0.1", metavar="ADDR",
                   help="address the Foxglove server listens on (default 127.0.0.1)")
    y.add_argument("--hold", action="store_true", help="with --foxglove: keep serving the last frame until a signal")
    add_zenoh_arguments(y)
    y.set_defaults(func=cmd_replay)


def cmd_info(args: argparse.Namespace) -> int:
    """`zenform info`: print what a log holds and the run's metrics recomputed from it, as text or
    `--json`."""
    from ..logs.info import describe, format_info
    from ..logs.multi import load_runs

    info = describe(load_runs(args.log, progress="info: reading", quiet=args.quiet))
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def cmd_resim(args: argparse.Namespace) -> int:
    """`zenform resim`: rebuild a run's world from its log, drive it with the logged commands and
    report the largest difference and the verdict; exits 1 if a lockstep run differs beyond rounding."""
    from world.scenario.file import load_scenario

    from ..logs.multi import load_runs
    from ..logs.resim import resimulate, verdict_words, whole_across_seams

    run = load_runs(args.log, cmds=True, progress="resim: reading", quiet=args.quiet)
    whole_across_seams(run)
    scenario = load_scenario(args.scenario) if args.scenario else None
    res = resimulate(run, scenario, quiet=args.quiet)
    mode = (scenario or run.scenario()).mode
    if args.json:
        print(json.dumps({"logs": list(args.log), "mode": mode, **res.plain()}, indent=2))
    else:
        print(f"{' + '.join(args.log)}: {res.ticks} ticks re-simulated; largest difference {res.max_pos_diff_m:.3g} m "
              f"in position, {res.max_vel_diff_mps:.3g} m/s in velocity: {verdict_words(res)}")
    return 0 if res.verdict != "differs" or mode != "lockstep" else 1



def cmd_replay(args: argparse.Namespace) -> int:
    """`zenform replay`: publish a log again with its recorded timing (or `--max-speed`), or with
    `--into-world` act as its robots and answer a live world's sensing with the logged commands."""
    from protocol.process import stop_on_signals

    from ..logs.multi import load_runs
    from ..logs.replay import PuppetRobots, Replayer, terminal_control

    load_runs(args.log, states=False)  # a bad file or set is refused before any connection is tried
    if args.foxglove is not None:
        return _replay_to_foxglove(args)
    stop = stop_on_signals()
    if args.into_world:
        keys, bus = open_bus(zenoh_options(args), args.verb)
        try:
            puppets = PuppetRobots(bus, args.log, swarm=args.swarm if args.swarm != "default" else None)
            print(f"replaying the commands of robots {puppets.robots} into a world on {puppets.keys.ns}",
                  file=sys.stderr, flush=True)
            puppets.fetch_goals(stop)
            why = puppets.wait_done(stop)
        finally:
            close_bus(bus)
        end = {"run_end": "the world's run ended", "used up": "the log's commands are used up",
               "stopped": "stopped"}[why]
        print(f"answered {puppets.answered} sensing messages; {puppets.unknown_ticks} had no logged command "
              f"({end})", file=sys.stderr)
        return 0
    keys, bus = open_bus(zenoh_options(args), args.verb)
    try:
        replayer = Replayer(bus, args.log, rate=args.rate, max_speed=args.max_speed, topics=args.topics,
                            start_s=args.start, end_s=args.end, loop=args.loop, paused=args.paused,
                            wait_subscribers_s=args.wait_subscribers,
                            swarm=args.swarm if args.swarm != "default" else None, quiet=args.quiet)
        control = replayer.serve_control(keys if args.swarm != "default" else log_keys(args.log))
        terminal_control(replayer.control, stop)
        stats = replayer.run(stop)
        del control
    finally:
        close_bus(bus)
    if args.stats_json:
        write_json(args.stats_json, stats.as_dict())
    timing = "" if args.max_speed else (f"; send time vs schedule p50 {stats.late_p50_ms:.3f} ms, "
                                         f"p99 {stats.late_p99_ms:.3f} ms, max {stats.late_max_ms:.3f} ms")
    print(f"replayed {stats.messages} messages in {stats.duration_s:.2f} s ({stats.messages_per_s:.0f} msg/s)"
          f"{timing}" + (f"; {stats.unmatched_keys} keys had no subscriber" if stats.unmatched_keys else ""),
          file=sys.stderr)
    return 0


def _replay_to_foxglove(args: argparse.Namespace) -> int:
    """`zenform replay LOG --foxglove PORT`: serve the log to Foxglove as `zenform foxglove` serves
    a live swarm (no Zenoh session), paced at `--rate` (or `--max-speed`)."""
    from protocol.process import stop_on_signals

    need_foxglove()
    from ..logs.multi import iter_messages
    from ..viz.live import FoxgloveServer, serve_log

    keys = log_keys(args.log)
    server = FoxgloveServer(args.foxglove_host, args.foxglove)
    stop = stop_on_signals()
    print(f"zenform replay: serving {' + '.join(args.log)} on ws://{args.foxglove_host}:{server.port} "
          "(Foxglove: Open connection)", file=sys.stderr, flush=True)
    try:
        if args.wait_subscribers > 0 and not server.wait_for_client(args.wait_subscribers, stop):
            print(f"zenform replay: no Foxglove client within {args.wait_subscribers:g} s; serving anyway",
                  file=sys.stderr, flush=True)
        while True:
            messages = ((m.topic, m.data, m.log_time_ns) for m in iter_messages(args.log, log_time_order=True))
            served = serve_log(messages, keys, server, stop, rate=0.0 if args.max_speed else args.rate)
            if not args.loop or stop.is_set():
                break
        if args.hold and not stop.is_set():
            stop.wait()  # keep the last frame up for clients that are still looking
    finally:
        server.stop()
    print(f"served {served.scenes} scenes, {served.rows} plot rows, {served.events} events", file=sys.stderr)
    return 0


def register_plot(sub) -> None:
    """`plot`, whose work imports numpy: only when it runs."""
    # zenform.logs.plot imports numpy (0.5 s and ~15 MB a process): only `zenform plot` may pay for it, not
    # every verb that builds this parser. Same arguments as zenform.logs.plot.register.
    p = sub.add_parser("plot", help="the paper's figures from a log: trajectories, errors, separation")
    p.add_argument("log", nargs="+", help=LOG_HELP)
    p.add_argument("--out", metavar="DIR", type=output_dir,
                   help="directory for the PNG figures (default: <log stem>-plots/ next to the (first) log)")
    p.add_argument("--quiet", "-q", action="store_true", help=QUIET_HELP)
    p.set_defaults(func=_cmd_plot)


def _cmd_plot(args: argparse.Namespace) -> int:
    from ..logs.plot import cmd_plot

    return cmd_plot(args)


def _cmd_export(args: argparse.Namespace) -> int:
    from ..logs.ros2_export import cmd_export

    return cmd_export(args)


def register_export(sub) -> None:
    """`export`."""
    from .. import ros2

    ex = sub.add_parser("export", help="a log as a ROS 2 bag (--ros2 DIR: rosbag2, MCAP, CDR, standard types)")
    ros2.export_arguments(ex)
    ex.set_defaults(func=_cmd_export)
