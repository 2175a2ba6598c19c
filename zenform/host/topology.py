"""A swarm's topology on this host, as data: which roles run, with which command lines, in which
process groups, in which order they start and stop, what each waits for, and how each restarts.

Like a dora dataflow declaration, a `Topology` is only a description: building one starts
nothing (`zenform.host.launcher.Launcher` starts and stops it), so a test can read what a
scenario and flags produce. `run_topology`, `soak_topology` and `bench_topology` are the three
launchers' swarms (`zenform run`, `zenform soak`, `zenform bench`'s project runs); a change to
how a swarm starts is made here, once.

The roles, in start order: a `zenform router` (when the world's session is not the router),
the world (listening on the endpoint when it is the router), the recorder (the world waits for
it), a relay, one robot per slot. Every role is a process of its own in its own process group
(`Children`); robots are forked from the fork server (`spawn.ForkingChildren`), the rest exec'd.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .children import zenform_argv

# A short lease on every link, so a frozen process is noticed in about a second.
LEASE_MS = 1000
MAX_WORLD_RESTARTS = 5  # --restart-world on-failure: a world that keeps dying is given up on
# The world's channel to its launcher: progress lines on stdout (`world_pipe.WorldProgress` reads
# them); its process faults wait for their acknowledgements on the bus (zenform.host.faults).
WORLD_PIPE = ("--progress", "--process-faults", "wait")

# Process groups, in start order. "robots" also holds what a process fault starts for a slot
# (a restarted robot, a babbler), which is not in the declaration: see `Topology.group_of`.
GROUPS = ("router", "world", "recorder", "relay", "robots", "replay")
DYNAMIC_PREFIXES = {"robot-": "robots", "babbler-": "robots"}


@dataclass(frozen=True)
class Ready:
    """A start-up wait: the role accepts TCP on 127.0.0.1:`port` within `timeout_s`. With
    `name_exit`, a role that exits meanwhile is reported by name with its log's last line."""

    port: int
    timeout_s: float
    name_exit: bool = False


@dataclass(frozen=True)
class Restart:
    """A role's restart policy: `never`; `on-failure` (the launcher starts it again after an exit
    that is not 0 or 2, a refused input, up to `max_restarts` times); `by-fault` (a process fault
    restarts it: robots, through `faults.ProcessFaults`); `by-chaos` (the soak's router restart)."""

    when: str = "never"
    max_restarts: int = 0

    def allows(self, returncode: int | None, restarts: int) -> bool:
        """Whether a role that exited with `returncode`, restarted `restarts` times so far, starts again."""
        return self.when == "on-failure" and returncode not in (0, 2) and restarts < self.max_restarts


@dataclass(frozen=True)
class Role:
    """One process of the topology: its child name (and log file `<name>.log`), command line,
    process group, start-up wait, restart policy, and what its exit means for the run:
    `end` (the world: its exit ends the run), `fail` (the run fails), `warn` (it goes on)."""

    name: str
    argv: tuple[str, ...]
    group: str
    ready: Ready | None = None
    restart: Restart = field(default_factory=Restart)
    on_exit: str = "fail"
    capture_stdio: bool = False  # stdout is a pipe to the launcher (the world's WORLD_PIPE)


@dataclass(frozen=True)
class Topology:
    """A swarm as data: its endpoint and link arguments, its roles in start order, and the stop
    order (group, seconds to wait after SIGTERM before SIGKILL)."""

    endpoint: str
    port: int
    swarm: str
    link: tuple[str, ...]  # what every client role connects with: --connect, --swarm, --lease-ms, --secure
    roles: tuple[Role, ...]
    stop_order: tuple[tuple[str, float], ...]

    def role(self, name: str) -> Role:
        """The role called `name` (KeyError if there is none)."""
        for r in self.roles:
            if r.name == name:
                return r
        raise KeyError(name)

    def has(self, name: str) -> bool:
        """Whether the topology declares a role called `name`."""
        return any(r.name == name for r in self.roles)

    def names(self, *groups: str) -> list[str]:
        """The declared roles of these groups, in start order."""
        return [r.name for r in self.roles if r.group in groups]

    def group_of(self, name: str) -> str | None:
        """The group of a child: its role's, or for a child a fault started (robot-N, babbler-N), robots."""
        for r in self.roles:
            if r.name == name:
                return r.group
        return next((g for prefix, g in DYNAMIC_PREFIXES.items() if name.startswith(prefix)), None)

    def must_live(self) -> list[str]:
        """The roles whose exit fails the run while the world runs, in start order."""
        return [r.name for r in self.roles if r.on_exit == "fail"]

    def robot_argv(self, rid: int) -> list[str]:
        """The command line of the robot for slot `rid` (a restart by a process fault too)."""
        return zenform_argv("robot", "--id", str(rid), *self.link)

    def babble_argv(self, rid: int) -> list[str]:
        """The command line of a babbler for slot `rid` (a babble fault)."""
        return zenform_argv("babble", "--id", str(rid), *self.link)


RUN_STOP = (("robots", 5.0), ("relay", 5.0), ("recorder", 30.0), ("world", 5.0), ("router", 5.0))
BENCH_STOP = (("robots", 10.0), ("recorder", 60.0), ("world", 2.0), ("router", 2.0))


def _swarm(*, scenario: Path, count: int, endpoint: str, port: int, swarm: str, secure: Sequence[str] = (),
           router_ready_s: float | None, world_ready: Ready | None, world_args: Sequence[str],
           world_stdio: bool, world_restart: Restart = Restart(), recorder: Sequence[str] | None,
           relay: bool = False, stop_order: tuple[tuple[str, float], ...] = RUN_STOP) -> Topology:
    """The roles every launcher's swarm is made of. `router_ready_s` None: the world's session is
    the router (it listens on `endpoint`); else a `zenform router` listens there, waited for that
    long. `recorder`: its arguments after `-o` (None: no recorder)."""
    link = ("--swarm", swarm, "--lease-ms", str(LEASE_MS), *secure)
    common = ("--connect", endpoint, *link)
    roles: list[Role] = []
    if router_ready_s is not None:
        roles.append(Role("router", tuple(zenform_argv("router", "--listen", endpoint, *link)), "router",
                          Ready(port, router_ready_s), Restart("by-chaos")))
    world_link = common if router_ready_s is not None else ("--listen", endpoint, *link)
    roles.append(Role("world", tuple(zenform_argv("world", str(scenario), *world_link, *world_args)), "world",
                      world_ready, world_restart, "end", world_stdio))
    if recorder is not None:
        roles.append(Role("recorder", tuple(zenform_argv("record", "-o", *recorder[:1], *common, *recorder[1:])),
                          "recorder"))
    if relay:
        roles.append(Role("relay", tuple(zenform_argv("relay", "--robots", f"0-{count - 1}", "--name", "local",
                                                      *common)), "relay"))
    topology = Topology(endpoint, port, swarm, common, tuple(roles), stop_order)
    robots = tuple(Role(f"robot-{i}", tuple(topology.robot_argv(i)), "robots", restart=Restart("by-fault"),
                        on_exit="warn") for i in range(count))
    return Topology(endpoint, port, swarm, common, (*topology.roles, *robots), stop_order)


def run_topology(*, scenario: Path, count: int, endpoint: str, port: int, swarm: str, log_path: Path,
                 summary_file: Path, start_timeout_s: float, separate_router: bool = False,
                 secure: str | None = None, relay: bool = False, overrides: Sequence[str] = (),
                 resume: Path | None = None, timing_json: str | None = None,
                 restart_world: str = "no") -> Topology:
    """`zenform run`'s swarm: the world as the router (or, with `separate_router` and always in
    secure mode, a `zenform router`), talking to its launcher on WORLD_PIPE, with the scenario's
    `overrides` (--robots, --duration, --seed), recording to `log_path` (a restarted world:
    resuming from `resume`, recording to a new file), a relay if asked, one robot per slot."""
    separate = separate_router or secure is not None
    world_args = [*overrides, *(["--relays", "1"] if relay else []), "--wait-recorder", *WORLD_PIPE,
                  "--start-timeout", str(start_timeout_s), "--summary-json", str(summary_file),
                  *(["--resume", str(resume)] if resume else []), *(["--timing-json", timing_json] if timing_json else [])]
    return _swarm(scenario=scenario, count=count, endpoint=endpoint, port=port, swarm=swarm,
                  secure=("--secure", secure) if secure else (), router_ready_s=10.0 if separate else None,
                  world_ready=None if separate else Ready(port, 30.0, name_exit=True), world_args=world_args,
                  world_stdio=True, recorder=[str(log_path)], relay=relay,
                  world_restart=Restart("on-failure", MAX_WORLD_RESTARTS) if restart_world == "on-failure" else Restart())


def soak_topology(*, scenario: Path, count: int, endpoint: str, port: int, swarm: str, log_path: Path,
                  summary_file: Path, start_timeout_s: float, split_size: int | None) -> Topology:
    """`zenform soak`'s swarm: always a `zenform router` (the soak restarts it), the world as its
    client on WORLD_PIPE, the recorder (splitting its files past `split_size`), one robot per slot."""
    world_args = ["--wait-recorder", *WORLD_PIPE, "--start-timeout", str(start_timeout_s),
                  "--summary-json", str(summary_file)]
    return _swarm(scenario=scenario, count=count, endpoint=endpoint, port=port, swarm=swarm, router_ready_s=30.0,
                  world_ready=None, world_args=world_args, world_stdio=True,
                  recorder=[str(log_path), *(["--split-size", str(split_size)] if split_size else [])])


def bench_topology(*, scenario: Path, count: int, endpoint: str, port: int, swarm: str, timing_json: Path,
                   log_path: Path | None) -> Topology:
    """`zenform bench`'s project runs: the world as the router, writing its timing, the recorder if
    `log_path` (the world waits for it then), one robot per slot; robots get 10 s to stop."""
    world_args = ["--timing-json", str(timing_json), "--start-timeout", "120",
                  *(["--wait-recorder"] if log_path else [])]
    return _swarm(scenario=scenario, count=count, endpoint=endpoint, port=port, swarm=swarm, router_ready_s=None,
                  world_ready=Ready(port, 30.0), world_args=world_args, world_stdio=False,
                  recorder=[str(log_path)] if log_path else None, stop_order=BENCH_STOP)


def bare_topology(*, count: int, endpoint: str, port: int, swarm: str, rounds: int, timing_json: Path) -> Topology:
    """`zenform bench`'s bare loop (`zenform.bench.bare`): the same message pattern as the project's
    lockstep run with nothing else, its world the router, writing its timing after `rounds`
    rounds; its robots stop as the project's do (BENCH_STOP)."""
    bare = (sys.executable, "-m", "zenform.bench.bare")
    world = Role("world", (*bare, "world", "--listen", endpoint, "--robots", str(count), "--rounds", str(rounds),
                           "--swarm", swarm, "--json", str(timing_json)), "world", Ready(port, 30.0), on_exit="end")
    robots = tuple(Role(f"robot-{i}", (*bare, "robot", "--id", str(i), "--connect", endpoint, "--swarm", swarm),
                        "robots", on_exit="warn") for i in range(count))
    return Topology(endpoint, port, swarm, ("--connect", endpoint, "--swarm", swarm), (world, *robots),
                    (("robots", 10.0), ("world", 2.0)))


def replay_topology(*, endpoint: str, port: int, swarm: str, log: Path, out: Path, stats_json: Path) -> Topology:
    """`zenform bench`'s replay: a `zenform router`, a recorder of the log's `swarm` into `out` (so
    every key has a subscriber), and `zenform replay --max-speed` of `log`, writing its stats; the
    recorder gets 60 s to close its file."""
    link = ("--connect", endpoint, "--swarm", swarm)
    roles = (Role("router", tuple(zenform_argv("router", "--listen", endpoint)), "router", Ready(port, 30.0)),
             Role("recorder", tuple(zenform_argv("record", "-o", str(out), *link)), "recorder"),
             Role("replay", tuple(zenform_argv("replay", str(log), "--max-speed", "--connect", endpoint,
                                               "--wait-subscribers", "10", "--stats-json", str(stats_json))),
                  "replay", on_exit="end"))
    return Topology(endpoint, port, swarm, link, roles, (("replay", 5.0), ("recorder", 60.0), ("router", 2.0)))
