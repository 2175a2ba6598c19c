"""`zenform robots`: this host's share of a swarm, one OS process a robot, supervised.

Robots either have fixed slots (`--ids 0-4`) or join anonymously (`--count 5 --join`:
each asks the world for a free slot). With `--restart on-failure` a robot that exits
with an error (or is killed) is started again, with a growing pause, so a crash loop
cannot spin the host. SIGINT or SIGTERM stops them all; nothing outlives the supervisor
(each child gets PR_SET_PDEATHSIG). The robots are forked from a fork server
(`zenform.host.spawn`; ZENFORM_SPAWN=exec starts them as plain subprocesses).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from protocol.errors import BadInput
from protocol.process import WAITING

from ..args import RobotIds, host_name, integer, output_dir, robot_ids, this_host
from ..roles.common import ZenohOptions, add_zenoh_arguments, zenoh_options
from .children import interrupt_on_signals, zenform_argv
from .faults import DEFAULT_ENDPOINT
from .spawn import ForkingChildren

MAX_BACKOFF_S = 10.0


@dataclass(frozen=True)
class SupervisorConfig:
    """The supervisor role (`zenform robots`): which robots (fixed `ids`, or `count` that `join`),
    the restart policy, the host they declare, a relay for them, where their logs go."""

    ids: RobotIds | None = None
    count: int | None = None
    join: bool = False
    restart: str = "no"  # "on-failure": start a robot again when it crashes or is killed
    host: str | None = None
    relay: bool = False
    relay_name: str | None = None
    log_dir: str = "zenform-robots.logs"
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)


def add_arguments(rs: argparse.ArgumentParser) -> None:
    """The flags of `zenform robots` (its Zenoh options included)."""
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
    add_zenoh_arguments(rs)


def config_from(args: argparse.Namespace) -> SupervisorConfig:
    """The config the flags of `add_arguments` gave."""
    return SupervisorConfig(ids=args.ids, count=args.count, join=args.join, restart=args.restart, host=args.host,
                            relay=args.relay, relay_name=args.relay_name, log_dir=args.log_dir,
                            zenoh=zenoh_options(args))


def main(config: SupervisorConfig) -> int:
    """Supervise this host's robots until they are done or a signal stops them: exit code 0, 1 if
    a robot failed for good, or the stopping signal's. The swarm name and endpoints are refused
    here if bad, before any robot starts."""
    from protocol.keys import check_swarm
    from protocol.session import check_endpoint

    check_swarm(config.zenoh.swarm)
    for ep in config.zenoh.connect:
        check_endpoint(ep)
    return supervise(config, config.zenoh.forward())


@dataclass
class _Slot:
    name: str
    argv: list[str]
    restarts: int = 0
    started_at: float = 0.0
    restart_at: float | None = None  # pending restart
    done: bool = False
    codes: list[int] = field(default_factory=list)


def supervise(args: SupervisorConfig, zenoh_argv: list[str]) -> int:
    """Start the robots, keep them running as asked, stop them all on a signal."""
    if (args.ids is None) == (args.count is None):
        raise BadInput("give either --ids (fixed slots) or --count N --join (anonymous slots)")
    if args.count is not None and not args.join:
        raise BadInput("--count N starts anonymous robots: add --join (or give --ids)")
    if args.ids is not None and args.join:
        raise BadInput("--join takes no ids: use --count N --join, or --ids without --join")
    got = interrupt_on_signals()
    slots: list[_Slot] = []
    if args.ids is not None:
        slots = [_Slot(f"robot-{i}", zenform_argv("robot", "--id", str(i), *host_argv(args), *zenoh_argv))
                 for i in args.ids.ids or ()]
        what = f"robots {args.ids.text}"
    else:
        slots = [_Slot(f"joiner-{k}", zenform_argv("robot", "--join", *host_argv(args), *zenoh_argv))
                 for k in range(args.count or 0)]
        what = f"{args.count} robots that join a free slot"
    if args.relay:
        slots.append(_Slot(f"relay-{relay_name(args)}", relay_argv(args, zenoh_argv)))
    try:
        children = ForkingChildren(Path(args.log_dir))  # robots and their restarts come from a fork server
    except OSError as exc:
        raise BadInput(f"--log-dir {args.log_dir}: {exc.strerror}") from None
    policy = args.restart
    say = lambda line: print(f"zenform robots: {line}", file=sys.stderr, flush=True)  # noqa: E731
    listener, supervised = _process_faults(args, children, zenoh_argv, say)
    where = " ".join(list(args.zenoh.connect) or [DEFAULT_ENDPOINT])
    try:
        children.prestart()
        for s in slots:
            s.started_at = time.monotonic()
            supervised.start(s.name, s.argv)
        say(f"started {what}{' and a sensing relay' if args.relay else ''}; logs in {children.logdir}")
        told_waiting, next_look = False, time.monotonic() + 1.0
        children_up_at: float | None = None
        while True:
            if listener is not None:
                listener.drain()  # the world's process faults for our robots, done here: no race with the loop
            now = time.monotonic()
            if not told_waiting and now >= next_look:  # no router yet for this supervisor's session: said once,
                next_look = now + 1.0  # once its children are forked and have had the second each takes to wait
                if listener is not None and not listener.opened.is_set():
                    if children_up_at is None:
                        _forked(children)
                        children_up_at = time.monotonic() + 1.0
                    elif now >= children_up_at:
                        told_waiting = True
                        say(f"{WAITING} {where} …")
            for s in slots:
                proc = children.procs[s.name]
                if s.done or s.restart_at is not None or proc.poll() is None:
                    if s.restart_at is not None and now >= s.restart_at:
                        s.restart_at, s.started_at = None, now
                        s.restarts += 1
                        supervised.start(s.name, s.argv)
                        say(f"{s.name} restarted (restart {s.restarts})")
                    continue
                s.codes.append(proc.returncode)
                if proc.returncode != 0 and policy == "on-failure":
                    # Back off when it dies young: 0.5 s, 1 s, 2 s … up to 10 s.
                    quick = now - s.started_at < MAX_BACKOFF_S
                    pause = min(MAX_BACKOFF_S, 0.5 * 2 ** min(s.restarts, 5)) if quick else 0.5
                    s.restart_at = now + pause
                    say(f"{s.name} exited with code {proc.returncode}; restarting in {pause:g} s "
                        f"(last line of {children.logdir / (s.name + '.log')}: "
                        f"{children.last_line(s.name) or 'none'})")
                else:
                    s.done = True
                    last = children.last_line(s.name) if proc.returncode else ""
                    say(f"{s.name} exited with code {proc.returncode}" + (f": {last}" if last else ""))
            if all(s.done for s in slots):
                failed = [s.name for s in slots if s.codes and s.codes[-1] != 0]
                return 1 if failed else 0
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        if listener is not None:
            listener.close()
        children.stop(list(children.procs), 5.0)
        children.close()
    # A robot stopped while it still waited for its router exits 143 (128 + SIGTERM, which it got from
    # here): then this supervisor never got going either, and says so with its own signal's code.
    waited = any(p.returncode == 128 + signal.SIGTERM for p in children.procs.values())
    if waited and got.signum is not None:
        say(f"stopped {len(slots)} processes by {signal.Signals(got.signum).name} while they waited for a router")
        return 128 + got.signum
    say(f"stopped {len(slots)} processes")
    return 130 if got.signum == signal.SIGINT else 0


def host_argv(args: SupervisorConfig) -> list[str]:
    """The robots' `--host`: the name they declare, so this host's relay serves them."""
    return ["--host", args.host] if args.host else []


def relay_name(args: SupervisorConfig) -> str:
    """The relay's name: `--relay-name`, or the host name."""
    return args.relay_name or args.host or "host"


def relay_argv(args: SupervisorConfig, zenoh_argv: list[str]) -> list[str]:
    """`zenform relay` for these robots: their fixed ids (`--ids`), or, for robots that join, the
    robots that declare this host (it learns their slots from their tokens)."""
    whom = ["--robots", args.ids.text] if args.ids is not None else ["--host", args.host]
    return zenform_argv("relay", *whom, "--name", relay_name(args), *zenoh_argv)


def _process_faults(args: SupervisorConfig, children: ForkingChildren, zenoh_argv: list[str], say):
    """(a listener or None, the children by slot): this supervisor carries out the world's process
    faults on its own robots, by slot, from its loop (see zenform.host.faults). In secure mode it
    does so as the `supervisor` identity of `--secure DIR` (a DIR made before there was one has
    none: then it says so once, and the world reports those faults as unhandled)."""
    from protocol import Keys

    from .faults import DEFAULT_ENDPOINT, FaultListener, ProcessFaults, SupervisedRobots, client_bus

    supervised = SupervisedRobots(children, lambda i: zenform_argv("babble", "--id", str(i), *zenoh_argv))
    profile = None
    z = args.zenoh
    if z.secure:
        from protocol.secure import SecureProfile

        if not (Path(z.secure) / "supervisor.crt").exists():
            say(f"--secure {z.secure} has no supervisor identity (made by an older `zenform secure init`): "
                "process faults will not be carried out here")
            return None, supervised
        profile = SecureProfile.load(z.secure, "supervisor", z.swarm)
    connect = list(z.connect) or [DEFAULT_ENDPOINT]
    listener = FaultListener(lambda: client_bus(connect, z.lease_ms, z.zenoh_config, secure=profile),
                             Keys(z.swarm), ProcessFaults(supervised), "robots", "robots", worker=False,
                             say=say, directory=supervised.directory)
    return listener, supervised


def _forked(children: ForkingChildren) -> None:
    """Until every child has been forked (a fork request may still be in flight)."""
    for proc in list(children.procs.values()):
        try:
            proc.pid  # noqa: B018 - a forked child's pid waits for its fork
        except ProcessLookupError:
            pass  # its fork failed: the loop sees it exit
