"""Starts and stops a `topology.Topology` on this host: `zenform run`, `zenform soak` and
`zenform bench` all start their swarms through a `Launcher`.

It starts the declared roles group by group, in the declaration's order, each through the
launcher's `Children` (its own process group, its log, SIGTERM if the launcher dies; robots
forked from the fork server), and waits where a role declares a start-up wait. While the run
goes it says which role that must live has exited. At the end it stops the groups in the
declared stop order (every child thawed first: a frozen robot must hear SIGTERM), with a hook
before a group's stop (the world is released from its pipe before it is stopped).
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Container
from pathlib import Path
from typing import Any

from protocol.errors import BadInput, ZenformError

from .children import signal_group, wait_for_port
from .topology import Role, Topology


def forking_children(logdir: Path, out: Path | str) -> Any:
    """The launcher's children, robots forked from the fork server; BadInput naming `--out` if
    `logdir` cannot be made."""
    from .spawn import ForkingChildren

    try:
        return ForkingChildren(logdir)
    except OSError as exc:
        raise BadInput(f"--out {out}: cannot hold {logdir.name}/ ({exc.strerror})") from None


class Launcher:
    """One topology's processes: `start` groups of roles, `check` them while the run goes,
    `stop` them all in order. `children` is a `Children` (or anything with its start, stop,
    procs, logdir, last_line and close); `topology` may be replaced (a restarted world's)."""

    def __init__(self, topology: Topology, children: Any) -> None:
        self.topology = topology
        self.children = children

    @property
    def procs(self) -> dict:
        """Child name -> its live process (the latest started under that name)."""
        return self.children.procs

    def prestart(self) -> None:
        """Start the fork server now (if robots are forked), so it imports while the world starts."""
        prestart = getattr(self.children, "prestart", None)
        if prestart is not None:
            prestart()

    def start(self, *groups: str, together: bool = False) -> dict[str, Any]:
        """Start every role of these groups, in the declaration's order, each waited for as it
        declares; the processes by name. `together`: every one is started before any is waited
        for, for roles that need none of the others up to start (a client waits for its router
        itself: the recorder starts beside the world whose session is the router)."""
        started = {}
        roles = [role for role in self.topology.roles if role.group in groups]
        for role in roles:
            started[role.name] = self._start(role, wait=not together)
        if together:
            for role in roles:
                self._wait(role, started[role.name])
        return started

    def start_role(self, name: str) -> Any:
        """Start the role `name` (again, for a restart) and wait for it as it declares."""
        return self._start(self.topology.role(name))

    def _start(self, role: Role, wait: bool = True) -> Any:
        proc = self.children.start(role.name, list(role.argv), capture_stdio=role.capture_stdio)
        if wait:
            self._wait(role, proc)
        return proc

    def _wait(self, role: Role, proc: Any) -> None:
        """Until `role` is up as it declares (its port listening), or a ZenformError."""
        name = role.name
        if role.ready is not None:
            try:
                wait_for_port(role.ready.port, proc, role.ready.timeout_s)
            except ZenformError:
                if not role.ready.name_exit or proc.poll() is None:
                    raise
                raise ZenformError(f"the {name} exited at start-up ({self.children.last_line(name) or 'no message'})"
                                   f"; logs in {self.children.logdir}") from None

    def check(self, skip: Container[str] = ()) -> None:
        """ZenformError naming the first role that must live (router, recorder, relay; not those in
        `skip`) and has exited, with its log's last line."""
        for name in self.topology.must_live():
            proc = self.procs.get(name)
            if name not in skip and proc is not None and proc.poll() is not None:
                raise ZenformError(f"the {name} exited ({self.children.last_line(name) or 'no message'}); "
                                   f"logs in {self.children.logdir}")

    def robots(self) -> list[str]:
        """The declared robots' names."""
        return self.topology.names("robots")

    def end_world_early(self, finished: threading.Event | None, timeout_s: float = 10.0) -> None:
        """SIGTERM a running world (it ends its run early and writes its summary) and wait up to
        `timeout_s` for it to exit or say it has finished."""
        world = self.procs.get("world")
        if world is None or world.poll() is not None:
            return
        signal_group(world, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        while world.poll() is None and not (finished and finished.is_set()) and time.monotonic() < deadline:
            time.sleep(0.05)

    def stop(self, before: dict[str, Callable[[], None]] | None = None) -> None:
        """Thaw every child, then stop the groups in the declared order (SIGTERM, SIGKILL after
        the group's time), calling `before[group]` first where given; close the children."""
        before = before or {}
        for name in list(self.procs):  # a frozen robot must be thawed to hear SIGTERM
            signal_group(self.procs[name], signal.SIGCONT)
        for group, timeout_s in self.topology.stop_order:
            if group in before:
                before[group]()
            self.children.stop([n for n in self.procs if self.topology.group_of(n) == group], timeout_s)
        self.children.close()
