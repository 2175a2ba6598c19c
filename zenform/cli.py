"""The `zenform` command: one thin verb per role, over the packages.

Every verb turns bad input into one line on stderr and exit code 2; a run that
fails exits 1. Heavy imports happen inside the verbs so a robot starts fast.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from protocol.errors import BadInput, ZenformError

from . import secure
from .args import (
    duration,
    host_name,
    integer,
    number,
    output_dir,
    output_file,
    robot_ids,
    start_after,
    this_host,
)
from .logs import recover
from .logs.record_args import add_record_arguments, key_expression, record_options

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LOG_HELP = ("a log: an MCAP file, a split recording's name (runs/run.mcap for run_0.mcap, run_1.mcap, ...), "
            "a directory, or several files of one run")
QUIET_HELP = "no progress bar (one is drawn only when stderr is a terminal)"
DEFAULT_SECURE_ENDPOINT = "tls/127.0.0.1:7447"


class _Parser(argparse.ArgumentParser):
    """argparse that reports a wrong argument in one line instead of usage + line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {_one_line(message)}\n")


def _one_line(text: str) -> str:
    """An argument may hold a newline (a quoted one in the shell): the error stays one line."""
    return text.replace("\r", "\\r").replace("\n", "\\n")


def _zenoh_args(p: argparse.ArgumentParser, *, listen: bool = False) -> None:
    g = p.add_argument_group("zenoh")
    g.add_argument("--connect", "-e", action="append", default=[], metavar="EP",
                   help=f"endpoint of a router to connect to (repeatable; default {DEFAULT_ENDPOINT})")
    if listen:
        g.add_argument("--listen", "-l", action="append", default=[], metavar="EP",
                       help="endpoint to listen on (repeatable)")
    g.add_argument("--swarm", default="default", help="swarm name: keys live under zenform/<swarm> (default: default)")
    g.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file applied first")
    # Zenoh takes any integer here, and a session with a lease of -5 or 0 ms never comes up.
    g.add_argument("--lease-ms", type=integer(1, 3_600_000), metavar="MS",
                   help="Zenoh lease (loss detection of frozen peers)")
    _secure_args(g)


def _secure_args(g) -> None:
    g.add_argument("--secure", metavar="DIR",
                   help="secure mode: mutual TLS, password and access control from DIR (zenform secure init)")
    g.add_argument("--connect-timeout", type=duration(0, strict=True), metavar="S",
                   help="give up if no router accepts this process within S s (default: wait for it forever)")


def _zenoh_forward(args: argparse.Namespace) -> list[str]:
    """The Zenoh arguments of this process, for the children it starts (robots, relay)."""
    out = []
    for ep in args.connect or [_default_endpoint(args)]:
        out += ["--connect", ep]
    out += ["--swarm", args.swarm]
    for flag, value in (("--zenoh-config", args.zenoh_config), ("--lease-ms", args.lease_ms),
                        ("--connect-timeout", args.connect_timeout), ("--secure", args.secure)):
        if value is not None:
            out += [flag, str(value)]
    return out


def _session(args: argparse.Namespace, mode: str = "client"):
    from protocol import Keys, open_session, zenoh_config
    from protocol.bus import ZenohBus
    from protocol.process import Stopped

    keys = Keys(args.swarm)
    secure = _secure_profile(args)
    connect = args.connect or ([] if mode == "router" else [_default_endpoint(args)])
    timeout_s = args.connect_timeout
    cfg = zenoh_config(mode=mode, connect=connect, listen=getattr(args, "listen", []) or [],
                       config_file=args.zenoh_config, lease_ms=args.lease_ms, secure=secure,
                       connect_timeout_ms=-1 if timeout_s is None else max(1, round(timeout_s * 1000)))
    try:
        return keys, ZenohBus(open_session(cfg, secure=secure is not None, who=f"zenform {args.verb}"))
    except Stopped:
        raise
    except ZenformError as err:
        if timeout_s is not None and mode == "client" and secure is None:
            raise ZenformError(f"no router answered at {', '.join(connect)} within {timeout_s:g} s") from None
        raise err


# Whose certificate and password a verb uses in secure mode (robot and babble: robot-<--id>).
_IDENTITIES = {"router": "router", "world": "world", "record": "recorder", "relay": "relay",
               "monitor": "operator", "chaos": "operator", "foxglove": "operator"}


def _secure_profile(args: argparse.Namespace):
    if not getattr(args, "secure", None):
        return None
    from protocol.secure import SecureProfile, robot_identity

    if args.verb == "robot" and args.id is None:
        raise BadInput("--join: in secure mode a robot's slot is the one its certificate names: give --id")
    identity = robot_identity(args.id) if args.verb in ("robot", "babble") else _IDENTITIES.get(args.verb)
    if identity is None:  # e.g. replay: it puts what robots and the world put, which no one identity may
        raise BadInput(f"--secure: zenform {args.verb} has no identity in secure mode (its puts would be denied)")
    return SecureProfile.load(args.secure, identity, args.swarm)


def _default_endpoint(args: argparse.Namespace) -> str:
    return DEFAULT_SECURE_ENDPOINT if getattr(args, "secure", None) else DEFAULT_ENDPOINT


def _close(bus) -> None:
    """Close the Zenoh session; if Zenoh hangs, leave without waiting for it (work is saved)."""
    if not bus.close():
        print("zenform: warning: zenoh session did not close within 5 s; exiting anyway",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(0)


def cmd_robot(args: argparse.Namespace) -> int:
    """`zenform robot`: one robot process, running the control law for its slot (`--id`, or a slot
    the world hands it with `--join`) until a signal stops it."""
    from agents.robot import run_robot
    from protocol.process import stop_on_signals

    from . import ros2

    ros2_controlled = ros2.controller_options(args)  # its bad options refused before any session
    stop = stop_on_signals()
    keys, bus = _session(args)

    def say(line: str) -> None:
        print(f"zenform robot: {line}", file=sys.stderr, flush=True)

    try:
        if ros2_controlled:
            from .ros2.controller import serve

            return serve(args, keys, bus, stop, say)
        run_robot(bus, keys, args.id, stop, on_wait=say, host=args.host)
    finally:
        _close(bus)
    return 0


def cmd_world(args: argparse.Namespace) -> int:
    """`zenform world`: load the scenario, run its tick loop (physics, sensing, faults) to the end,
    write the summary and timing files asked for, and print the summary unless progress went to
    stdout."""
    from protocol.process import stop_on_signals
    from world.node.process import WorldNode
    from world.scenario.faultplan import delay_margin_warnings
    from world.scenario.file import load_scenario

    scenario = load_scenario(args.scenario, robots=args.robots, duration_s=args.duration, seed=args.seed)
    for warning in delay_margin_warnings(scenario.faults, scenario.control.k_r, scenario.control.k_theta):
        print(f"zenform: warning: {warning}", file=sys.stderr)
    robots_needed = [v for kind, v in args.start_after if kind == "robots"]
    seconds = [v for kind, v in args.start_after if kind == "seconds"]
    if robots_needed and robots_needed[-1] > scenario.count:
        raise BadInput(f"--start-after {robots_needed[-1]}: the scenario has {scenario.count} robots")
    resume = None
    if args.resume:  # read and checked before anything connects: a bad log is refused in one line
        if args.relays is not None:
            raise BadInput("--resume with --relays: a relay's seeded sensing streams cannot follow a resumed world")
        from .logs.reader import is_complete
        from .logs.resume import read_resume_point

        resume = read_resume_point(args.resume, scenario, args.swarm)
        how = "" if is_complete(args.resume) else " (an open log: its last complete world state)"
        print(f"zenform world: resuming {args.resume} at tick {resume.tick} of {scenario.ticks}{how}", file=sys.stderr)
    launched = args.process_faults in ("wait", "stdio")  # started by a launcher that owns every robot
    stop = stop_on_signals()
    # With --listen the world's own session is the router (no hop through a separate one).
    keys, bus = _session(args, mode="router" if args.listen else "client")
    try:
        node = WorldNode(bus, keys, scenario, wait_recorder=args.wait_recorder,
                         start_timeout_s=args.start_timeout, progress=args.progress,
                         wait_process_faults=launched,
                         start_after_robots=robots_needed[-1] if robots_needed else None,
                         start_after_s=seconds[-1] if seconds else None, relays=args.relays, resume=resume)
        summary = node.run(stop)
        from .summary import robot_model_summary

        model = robot_model_summary(scenario)
        if model is not None:  # the summary names a model other than points (`zenform run` prints it)
            summary["robot_model"] = model
        if args.summary_json:
            write_json(args.summary_json, summary)
        if args.timing_json:
            write_json(args.timing_json, node.timing())
        if launched:
            _hold_for_launcher()
    finally:
        _close(bus)
    if not args.progress:
        from .summary import format_summary

        print(format_summary(summary))
    return 0


def write_json(path: str, data: object) -> None:
    """Write `data` as indented JSON to `path` (checked when parsed: see `args.output_file`),
    making the directories on the way."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=2) + "\n")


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


def cmd_robots(args: argparse.Namespace) -> int:
    """`zenform robots`: start and supervise this host's robot processes (and a relay), handing each
    this process's Zenoh arguments; the swarm name and endpoints are refused here if bad, before any
    robot starts."""
    from .host.robots import supervise

    keys_check(args.swarm)
    for ep in args.connect:
        check_endpoint(ep)
    return supervise(args, _zenoh_forward(args))


def cmd_relay(args: argparse.Namespace) -> int:
    """`zenform relay`: compute the sensing of this host's robots from world/state, so the world
    need not, until a signal stops it; prints its counts at the end."""
    from protocol.process import stop_on_signals
    from world.node.relay import run_relay

    if args.robots is not None and args.host is not None:
        raise BadInput("--robots and --host: give fixed ids (--robots) or this host's robots (--host), not both")
    ids = list(args.robots.ids) if args.robots is not None else None
    host = None if ids is not None else (args.host or this_host())
    name = args.name or host or this_host()
    stop = stop_on_signals()
    keys, bus = _session(args)

    def say(line: str) -> None:
        print(f"zenform relay: {line}", file=sys.stderr, flush=True)

    try:
        stats = run_relay(bus, keys, ids, name, stop, host=host, say=say)
    finally:
        _close(bus)
    print(f"zenform relay: {stats}", file=sys.stderr)
    return 0


def keys_check(swarm: str) -> None:
    """Refuse a bad swarm name now, before robot processes are started with it (protocol is imported
    only when called)."""
    from protocol.keys import check_swarm

    check_swarm(swarm)


def check_endpoint(ep: str) -> None:
    """Refuse a malformed endpoint now, before robot processes are started to connect to it."""
    from protocol.session import check_endpoint as check

    check(ep)


def cmd_babble(args: argparse.Namespace) -> int:
    """`zenform babble`: a faulty robot for slot `--id` that sends garbage and others' commands at
    `--rate` until stopped; prints how many it sent."""
    from agents.babbler import babble
    from protocol.process import stop_on_signals

    stop = stop_on_signals()
    keys, bus = _session(args)
    try:
        sent = babble(bus, keys, args.id, stop, rate_hz=args.rate)
        import os

        from protocol.control import BabbleReport

        bus.publisher(keys.babble_report(args.id)).put(BabbleReport(args.id, os.getpid(), sent).encode())
    finally:
        _close(bus)
    print(f"babbled {sent} messages", file=sys.stderr)  # for a human reading its log: nothing parses it
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    """`zenform record`: write every message of the swarm to an MCAP file until a signal stops it or
    writing fails; the file is complete before the session closes."""
    from protocol.process import stop_on_signals

    from .logs.recorder import Recorder, bound_heap

    stop = stop_on_signals()
    bound_heap()  # before the session's threads start
    keys, bus = _session(args)
    output = args.output
    if args.keep_existing:
        from .logs.recorder import free_path

        output = free_path(args.output, split=bool(args.split_size or args.split_duration))
        if output != Path(args.output):
            print(f"zenform record: {args.output} holds a recording already: recording to {output}",
                  file=sys.stderr, flush=True)
    recorder = Recorder(bus, keys, output, **record_options(args))
    try:
        while not stop.is_set() and recorder.error is None:
            stop.wait(0.2)
    finally:
        bus.stop_receiving()  # no more callbacks: everything received is now in the queue
        counts = recorder.close()  # the file is complete before Zenoh is asked to close
        _close(bus)
    if recorder.error is not None:
        raise ZenformError(f"recording to {output} failed: {recorder.error}")
    print(f"recorded {sum(counts.values())} messages on {len(counts)} channels to {recorder.describe_output()}",
          file=sys.stderr)
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """`zenform router`: a Zenoh router session on `--listen` (default the standard local endpoint)
    for the other processes to connect through, until a signal stops it."""
    from protocol.process import stop_on_signals

    if not args.listen:
        args.listen = [_default_endpoint(args)]
    stop = stop_on_signals()
    _keys, bus = _session(args, mode="router")
    print(f"zenform router listening on {', '.join(args.listen)}", file=sys.stderr, flush=True)
    try:
        stop.wait()
    finally:
        _close(bus)
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    """`zenform info`: print what a log holds and the run's metrics recomputed from it, as text or
    `--json`."""
    from .logs.info import describe, format_info
    from .logs.multi import load_runs

    info = describe(load_runs(args.log, progress="info: reading", quiet=args.quiet))
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def cmd_resim(args: argparse.Namespace) -> int:
    """`zenform resim`: rebuild a run's world from its log, drive it with the logged commands and
    report the largest difference and the verdict; exits 1 if a lockstep run differs beyond rounding."""
    from world.scenario.file import load_scenario

    from .logs.multi import load_runs
    from .logs.resim import resimulate, verdict_words, whole_across_seams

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

    from .logs.multi import load_runs
    from .logs.replay import PuppetRobots, Replayer, terminal_control

    load_runs(args.log, states=False)  # a bad file or set is refused before any connection is tried
    if args.foxglove is not None:
        return _replay_to_foxglove(args)
    stop = stop_on_signals()
    if args.into_world:
        keys, bus = _session(args)
        try:
            puppets = PuppetRobots(bus, args.log, swarm=args.swarm if args.swarm != "default" else None)
            print(f"replaying the commands of robots {puppets.robots} into a world on {puppets.keys.ns}",
                  file=sys.stderr, flush=True)
            puppets.fetch_goals(stop)
            why = puppets.wait_done(stop)
        finally:
            _close(bus)
        end = {"run_end": "the world's run ended", "used up": "the log's commands are used up",
               "stopped": "stopped"}[why]
        print(f"answered {puppets.answered} sensing messages; {puppets.unknown_ticks} had no logged command "
              f"({end})", file=sys.stderr)
        return 0
    keys, bus = _session(args)
    try:
        replayer = Replayer(bus, args.log, rate=args.rate, max_speed=args.max_speed, topics=args.topics,
                            start_s=args.start, end_s=args.end, loop=args.loop, paused=args.paused,
                            wait_subscribers_s=args.wait_subscribers,
                            swarm=args.swarm if args.swarm != "default" else None, quiet=args.quiet)
        control = replayer.serve_control(keys if args.swarm != "default" else _log_keys(args.log))
        terminal_control(replayer.control, stop)
        stats = replayer.run(stop)
        del control
    finally:
        _close(bus)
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

    _need_foxglove()
    from .logs.multi import iter_messages
    from .viz.live import FoxgloveServer, serve_log

    keys = _log_keys(args.log)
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


def _log_keys(paths: list[str]):
    from protocol import Keys

    from .logs.multi import load_runs

    return Keys(load_runs(paths, states=False).swarm or "default")


def cmd_monitor(args: argparse.Namespace) -> int:
    """`zenform monitor`: a live terminal view of a running swarm, redrawn every `--interval` (or
    printed as snapshots with `--plain`)."""
    from protocol.process import stop_on_signals

    from .monitor import SwarmView, run_monitor

    stop = stop_on_signals()
    keys, bus = _session(args)
    try:
        run_monitor(SwarmView(bus, keys), stop, duration_s=args.duration, interval_s=args.interval, plain=args.plain)
    finally:
        _close(bus)
    return 0


def _need_foxglove() -> None:
    import importlib.util

    if importlib.util.find_spec("foxglove") is None:
        raise BadInput("the Foxglove server needs foxglove-sdk: pip install 'zenform[foxglove]'")


def cmd_foxglove(args: argparse.Namespace) -> int:
    """`zenform foxglove`: a Foxglove WebSocket server fed from the bus (the scene, plot channels,
    events), until a signal or `--duration`."""
    from protocol.process import stop_on_signals

    _need_foxglove()
    from .viz.live import FoxgloveServer, serve_bus

    server = FoxgloveServer(args.host, args.port)  # a port in use is refused before connecting
    stop = stop_on_signals()
    try:
        keys, bus = _session(args)
        print(f"zenform foxglove: serving swarm {keys.swarm} on ws://{args.host}:{server.port} "
              "(Foxglove: Open connection)", file=sys.stderr, flush=True)
        try:
            served = serve_bus(bus, keys, server, stop, rate_hz=args.rate, duration_s=args.duration)
        finally:
            _close(bus)
    finally:
        server.stop()
    print(f"served {served.scenes} scenes, {served.rows} plot rows, {served.events} events", file=sys.stderr)
    return 0


def cmd_chaos(args: argparse.Namespace) -> int:
    """`zenform chaos`: inject the faults of a plan file or of the flags into a running swarm, then
    print what was done."""
    from protocol.process import stop_on_signals

    from .host.chaos import build_plan, run_chaos

    plan = build_plan(args)
    stop = stop_on_signals()
    keys, bus = _session(args)
    try:
        lines = run_chaos(bus, keys, plan, args.connect or [_default_endpoint(args)], stop, args.timeout,
                          secure=args.secure)
    finally:
        _close(bus)
    for line in lines:
        print(line)
    return 0


def cmd_soak(args: argparse.Namespace) -> int:
    """`zenform soak`: a realtime swarm under continual seeded chaos, and the report of what it
    lost and kept (exit code 1 if anything failed)."""
    from .host.soak import run_soak

    return run_soak(args)


def _register_plot(sub) -> None:
    # zenform.logs.plot imports numpy (0.5 s and ~15 MB a process): only `zenform plot` may pay for it, not
    # every robot process that builds this parser. Same arguments as zenform.logs.plot.register.
    p = sub.add_parser("plot", help="the paper's figures from a log: trajectories, errors, separation")
    p.add_argument("log", nargs="+", help=LOG_HELP)
    p.add_argument("--out", metavar="DIR", type=output_dir,
                   help="directory for the PNG figures (default: <log stem>-plots/ next to the (first) log)")
    p.add_argument("--quiet", "-q", action="store_true", help=QUIET_HELP)
    p.set_defaults(func=_cmd_plot)


def _cmd_plot(args: argparse.Namespace) -> int:
    from .logs.plot import cmd_plot

    return cmd_plot(args)


def _cmd_export(args: argparse.Namespace) -> int:
    from .logs.ros2_export import cmd_export

    return cmd_export(args)


def cmd_ros2(args: argparse.Namespace) -> int:
    """`zenform ros2`: a running swarm as live ROS 2 topics (zenform.ros2.bridge), until a signal."""
    from .ros2.bridge import run

    return run(args, _close)


def cmd_run(args: argparse.Namespace) -> int:
    """`zenform run`: a whole run on this machine (world, recorder, one process per robot); the
    launcher is imported only by this verb, not by every robot that builds the parser."""
    from .host.launch import run

    return run(args)


def build_parser() -> argparse.ArgumentParser:
    """The `zenform` parser: one subcommand per verb, each setting `func` to its `cmd_*`; nothing
    heavy (numpy for plot) is imported, since every robot process builds it."""
    p = _Parser(prog="zenform", description="Formation control of anonymous robots as a real swarm over Zenoh.")
    sub = p.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    sub.required = True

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

    w = sub.add_parser("world", help="the world process: physics, sensors, tick loop")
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
    _zenoh_args(w, listen=True)
    w.set_defaults(func=cmd_world)

    b = sub.add_parser("robot", help="one robot process")
    who = b.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", type=integer(0), help="this robot's slot id")
    who.add_argument("--join", action="store_true", help="no id: ask the world for a free slot")
    b.add_argument("--host", type=host_name, default=this_host(), metavar="NAME",
                   help="the host name this robot declares (token <ns>/alive/host/NAME/<id>), so that "
                        "host's relay serves it (default: this machine's host name)")
    from . import ros2

    ros2.controller_arguments(b)
    _zenoh_args(b)
    b.set_defaults(func=cmd_robot)

    rs = sub.add_parser("robots", help="this host's robots, one process each, supervised")
    rs.add_argument("--ids", type=robot_ids(), metavar="IDS", help="fixed slots, e.g. 0-4 or 0,2,5-7")
    rs.add_argument("--count", type=integer(1), metavar="N", help="this many robots (with --join)")
    rs.add_argument("--join", action="store_true", help="each robot asks the world for a free slot")
    rs.add_argument("--restart", choices=("no", "on-failure"), default="no",
                    help="on-failure: start a robot again when it crashes or is killed (default no)")
    rs.add_argument("--host", type=host_name, default=this_host(), metavar="NAME",
                    help="the host name the robots declare, and whose robots the relay serves "
                         "(default: this machine's host name)")
    rs.add_argument("--relay", action="store_true",
                    help="also run a sensing relay for these robots, fixed (--ids) or joined (--count N --join) "
                         "(the world needs --relays)")
    rs.add_argument("--relay-name", type=host_name, metavar="NAME",
                    help="the relay's name (default: the --host name)")
    rs.add_argument("--log-dir", default="zenform-robots.logs", type=output_dir, metavar="DIR",
                    help="one log file a robot (default zenform-robots.logs)")
    _zenoh_args(rs)
    rs.set_defaults(func=cmd_robots)

    rl = sub.add_parser("relay", help="compute this host's robots' sensing from world/state (scale-out)")
    rl.add_argument("--robots", type=robot_ids(), metavar="IDS",
                    help="fixed robot ids to serve, e.g. 0-4 (default: the robots of --host, as they come and go)")
    rl.add_argument("--host", type=host_name, metavar="NAME",
                    help="serve the robots that declare this host name (zenform robot --host; default: this "
                         "machine's host name)")
    rl.add_argument("--name", type=host_name, metavar="NAME",
                    help="this relay's name in liveliness (default: the host name)")
    _zenoh_args(rl)
    rl.set_defaults(func=cmd_relay)

    bb = sub.add_parser("babble", help="a babbling robot (fault injection): garbage and others' commands")
    bb.add_argument("--id", type=integer(0), required=True, help="the slot it babbles as")
    bb.add_argument("--rate", type=number(0, strict=True), default=200.0, metavar="HZ", help="messages per second")
    _zenoh_args(bb)
    bb.set_defaults(func=cmd_babble)

    c = sub.add_parser("record", help="record every message of a swarm to MCAP")
    c.add_argument("--output", "-o", required=True, type=output_file, metavar="FILE",
                   help="the MCAP file (with splitting, <stem>_0.mcap, <stem>_1.mcap, ... beside it)")
    c.add_argument("--keep-existing", action="store_true",
                   help="if FILE holds a recording already (a recorder restarted by its supervisor), record "
                        "to FILE's stem.restart-K.mcap beside it instead of overwriting it")
    add_record_arguments(c)
    _zenoh_args(c)
    c.set_defaults(func=cmd_record)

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
    _zenoh_args(y)
    y.set_defaults(func=cmd_replay)

    m = sub.add_parser("monitor", help="a live terminal view of a running swarm")
    m.add_argument("--duration", type=duration(0, strict=True), metavar="S", help="stop after S seconds")
    m.add_argument("--interval", type=duration(0, strict=True), default=0.2, metavar="S", help="refresh period (default 0.2)")
    m.add_argument("--plain", action="store_true", help="print snapshots instead of redrawing the terminal")
    _zenoh_args(m)
    m.set_defaults(func=cmd_monitor)

    fx = sub.add_parser("foxglove", help="watch a running swarm in Foxglove (a WebSocket server fed from the bus)")
    fx.add_argument("--port", type=integer(1, 65535), default=8765, metavar="PORT", help="default 8765")
    fx.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; 0.0.0.0 for all)")
    fx.add_argument("--rate", type=number(0, strict=True), default=20.0, metavar="HZ",
                    help="frames a second (default 20)")
    fx.add_argument("--duration", type=duration(0, strict=True), metavar="S", help="stop after S seconds")
    _zenoh_args(fx)
    fx.set_defaults(func=cmd_foxglove)

    ch = sub.add_parser("chaos", help="inject faults into a running swarm (zenform run or by hand)")
    from .host.chaos import add_arguments as chaos_arguments

    chaos_arguments(ch)
    _zenoh_args(ch)
    ch.set_defaults(func=cmd_chaos)

    sk = sub.add_parser("soak", help="a realtime swarm under continual random chaos, and what it lost and kept")
    from .host.soak import add_arguments as soak_arguments

    soak_arguments(sk)
    sk.set_defaults(func=cmd_soak)

    from .bench.measure import add_arguments as bench_arguments
    from .bench.measure import cmd_bench

    bn = sub.add_parser("bench", help="how many robots, how fast: throughput, real time, start-up, memory, replay")
    bench_arguments(bn)
    bn.set_defaults(func=cmd_bench)

    _register_plot(sub)
    recover.register(sub)
    from . import ros2

    ex = sub.add_parser("export", help="a log as a ROS 2 bag (--ros2 DIR: rosbag2, MCAP, CDR, standard types)")
    ros2.export_arguments(ex)
    ex.set_defaults(func=_cmd_export)
    rb = sub.add_parser("ros2", help="a running swarm as live ROS 2 topics, in rmw_zenoh's wire format")
    ros2.bridge_arguments(rb)
    _zenoh_args(rb)
    rb.set_defaults(func=cmd_ros2)
    from .study.cli import register as register_sweep

    register_sweep(sub)
    secure.register(sub)

    o = sub.add_parser("router", help="a Zenoh router (Python, mode router)")
    _zenoh_args(o, listen=True)
    o.set_defaults(func=cmd_router)
    return p


def main(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> int:
    """`parser`: one `build_parser()` made beforehand (the fork server builds it once for all robots)."""
    from protocol.process import Stopped

    args = (parser or build_parser()).parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except Stopped as stopped:  # a signal before the work began (waiting for a router): no error, its code
        print(f"zenform {args.verb}: {_one_line(str(stopped))}", file=sys.stderr, flush=True)
        return stopped.exit_code
    except ZenformError as err:
        print(f"zenform: error: {_one_line(str(err))}", file=sys.stderr, flush=True)
        return err.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `zenform info LOG | head`: the reader has all it wanted
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - the interpreter's final flush must not fail too
        except OSError:
            pass
        return 141
