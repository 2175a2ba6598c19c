"""`zenform monitor`: a live terminal view of a running swarm.

It listens to what an observer may see (world/state, commands, events, liveliness)
and asks the world for the goals, then redraws a few times a second. On a terminal it
is a `rich` Live display in the alternate screen, fitted to the terminal's size at
every frame: the header (world, errors, rates) always shows; the robot table gets the
rows left after the header and the latest events, and says how many robots it leaves
out. Elsewhere (or `--plain`) it prints plain snapshots.
"""

from __future__ import annotations

import collections
import sys
import threading
import time

import numpy as np

from protocol import Event, Goal, Keys, ProtocolError, WorldState, decode_event
from protocol.bus import Bus, query_typed
from world.model.metrics import min_pair_distance, radial_errors, spacing_errors
from world.model.sensing import ring_order_ok


class SwarmView:
    """What the monitor knows, updated from bus callbacks."""

    def __init__(self, bus: Bus, keys: Keys) -> None:
        self.bus, self.keys = bus, keys
        self._lock = threading.Lock()
        self.state: WorldState | None = None
        self.goals: dict[int, Goal] = {}
        self.alive: set[int] = set()
        self.world_alive = False
        self.last_cmd_s: dict[int, float] = {}
        self.events: collections.deque[Event] = collections.deque(maxlen=8)
        self.counts: collections.Counter[str] = collections.Counter()
        self._rate_window: list[tuple[float, collections.Counter]] = []
        bus.subscribe_typed(keys.world_state, WorldState.decode, self._on_state, self._on_bad_state)
        bus.subscribe(keys.all_cmds, self._on_cmd)
        bus.subscribe_typed(keys.events, decode_event, self._on_event, self._on_bad_event)
        bus.subscribe_typed(keys.all_goals, Goal.decode, self._on_goal, _ignore)
        bus.watch_liveliness(keys.alive_all, self._on_alive)

    def _on_state(self, key: str, state: WorldState) -> None:
        self.counts["world/state"] += 1
        with self._lock:
            self.state = state

    def _on_bad_state(self, key: str, error: ProtocolError) -> None:
        self.counts["world/state"] += 1
        self.counts["rejected"] += 1

    def _on_cmd(self, key: str, payload: bytes) -> None:
        self.counts["cmd"] += 1
        rk = self.keys.robot_of(key)
        if rk is not None:
            self.last_cmd_s[rk[0]] = time.monotonic()

    def _on_event(self, key: str, ev: Event) -> None:
        self.counts["events"] += 1
        with self._lock:
            self.events.append(ev)

    def _on_bad_event(self, key: str, error: ProtocolError) -> None:
        self.counts["events"] += 1
        self.counts["rejected"] += 1

    def _on_goal(self, key: str, goal: Goal) -> None:
        rk = self.keys.robot_of(key)
        if rk is not None:
            with self._lock:
                self.goals[rk[0]] = goal

    def _on_alive(self, key: str, alive: bool) -> None:
        if key == self.keys.alive_world:
            self.world_alive = alive
            return
        rk = self.keys.robot_of(key)
        if rk is not None:
            with self._lock:
                (self.alive.add if alive else self.alive.discard)(rk[0])

    def fetch_goals(self) -> None:
        """Ask the world for every robot's goal (what the error lines need), waiting up to 1 s."""
        for key, goal in query_typed(self.bus, self.keys.all_goals, 1.0, Goal.decode):
            self._on_goal(key, goal)

    def rates(self) -> dict[str, float]:
        """Messages per second over the last ~2 s, per stream."""
        now = time.monotonic()
        self._rate_window.append((now, collections.Counter(self.counts)))
        while len(self._rate_window) > 2 and now - self._rate_window[0][0] > 2.0:
            self._rate_window.pop(0)
        t0, c0 = self._rate_window[0]
        dt = now - t0
        return {k: (self.counts[k] - c0[k]) / dt for k in ("world/state", "cmd", "events")} if dt > 0 else {}

    def _snapshot(self):
        with self._lock:
            return self.state, dict(self.goals), set(self.alive), list(self.events)

    def header_lines(self) -> list[str]:
        """The lines that always show: the world, the tick, the errors, the rates."""
        state, goals, alive, _ = self._snapshot()
        rates = self.rates()
        lines = [f"zenform monitor  {self.keys.ns}   world {'up' if self.world_alive else 'down'}   "
                 f"robots alive {len(alive)}" + (f"/{len(state.alive)}" if state is not None else "")]
        if state is None:
            lines.append("waiting for world/state …")
            return lines
        n = len(state.alive)
        tpos = np.asarray(state.target[:2])
        present = np.asarray(state.present, dtype=bool)
        order = ring_order_ok(state.pos, tpos, state.present)
        closest = f"{min_pair_distance(state.pos[present]):8.2f} m" if present.sum() > 1 else "-"
        lines.append(f"tick {state.tick}   t = {state.t_ns * 1e-9:8.2f} s   "
                     f"min pair distance {closest}   order {'ok' if order else 'BROKEN'}")
        errors = self._errors(state, goals)
        if errors is None:
            lines.append("goals not known yet (asking the world)")
        else:
            rad, spc = errors
            rmax = f"{np.nanmax(np.abs(rad)):9.4f} m" if np.isfinite(rad).any() else "-"
            smax = f"{np.nanmax(np.abs(spc)):8.4f} rad" if n > 1 and np.isfinite(spc).any() else "-"
            lines.append(f"radial error max {rmax}   spacing error max {smax}")
        lines.append("rates: " + "   ".join(f"{k} {v:7.1f}/s" for k, v in rates.items()))
        return lines

    @staticmethod
    def _errors(state: WorldState, goals: dict[int, Goal]) -> tuple[np.ndarray, np.ndarray] | None:
        n = len(state.alive)
        # Not len(): goals may name robots beyond n. A state of no robot has no error to show.
        if n == 0 or not all(i in goals for i in range(n)):
            return None
        tpos = np.asarray(state.target[:2])
        rad = radial_errors(state.pos, tpos, np.array([goals[i].radius_m for i in range(n)]), state.present)
        spc = spacing_errors(state.pos, tpos, np.array([goals[i].gap_next_rad for i in range(n)]), state.present)
        return rad, spc

    def robot_rows(self, limit: int | None = None) -> list[tuple[str, str, str, str, str]]:
        """Per robot (the first `limit`): id, alive, radial error, spacing error, command age."""
        state, goals, _, _ = self._snapshot()
        if state is None:
            return []
        n = len(state.alive)
        errors = self._errors(state, goals)
        now = time.monotonic()
        out = []
        for i in range(n if limit is None else min(n, limit)):
            age = now - self.last_cmd_s[i] if i in self.last_cmd_s else None
            r = f"{errors[0][i]:+.4f}" if errors is not None and np.isfinite(errors[0][i]) else "-"
            sp = f"{errors[1][i]:+.4f}" if errors is not None and n > 1 and np.isfinite(errors[1][i]) else "-"
            out.append((str(i), "yes" if bool(state.alive[i]) else "NO", r, sp,
                        f"{age * 1e3:.0f}" if age is not None else "-"))
        return out

    def frame(self, width: int = 100, max_robots: int = 40, max_events: int = 8) -> list[str]:
        """The view as plain lines (`--plain`, or no terminal): the header, a row per robot
        (`max_robots` at most), the latest events (cut at `width`)."""
        lines = self.header_lines()
        state = self.state
        if state is not None:
            n = len(state.alive)
            lines += ["", " id  alive   radial m   spacing rad   cmd age ms"]
            for i, alive, r, sp, age in self.robot_rows(limit=max_robots):
                lines.append(f"{int(i):3d}  {'yes' if alive == 'yes' else 'NO ':>5}  {r:>10}  {sp:>12}  {age:>11}")
            if n > max_robots:
                lines.append(f"… and {n - max_robots} more robots")
        lines += ["", "recent events:"]
        for ev in self._snapshot()[3][-max_events:] if max_events else []:
            lines.append(f"  {ev.t_ns * 1e-9:8.2f} s  {ev.kind:<16} {ev.source:<10} {ev.detail}"[:width])
        return lines

    def render(self, width: int, height: int):
        """The view as a `rich` renderable that fits `width` × `height`: the header always, then as
        many robot rows as fit above the latest events (a line says how many are left out)."""
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        header = self.header_lines()
        state = self.state
        n = len(state.alive) if state is not None else 0
        events = self._snapshot()[3]
        # Below the header: a blank, the table's header, its rows, a "… more" line; a blank,
        # "recent events:", the events. The events give way first (down to a third of the
        # room), then the robots.
        free = max(0, height - len(header))
        shown_events = min(len(events), 8, free // 3)
        room = free - (2 + shown_events if shown_events else 0)
        parts: list = [Text(ln, overflow="ellipsis", no_wrap=True) for ln in header]
        if n and room >= 3:
            rows = room - 2 if n <= room - 2 else room - 3  # the blank and the table's header; "… more"
            table = Table(box=None, pad_edge=False, show_edge=False, padding=(0, 1), header_style="bold")
            for name in ("id", "alive", "radial m", "spacing rad", "cmd age ms"):
                table.add_column(name, justify="right", no_wrap=True)
            for row in self.robot_rows(limit=rows):
                table.add_row(*row, style=None if row[1] == "yes" else "bold red")
            parts += [Text(""), table]
            if rows < n:
                parts.append(Text(f"… and {n - rows} more robots (a taller terminal shows them)", style="dim",
                                  no_wrap=True, overflow="ellipsis"))
        if shown_events:
            parts += [Text(""), Text("recent events:", style="bold")]
            for ev in events[-shown_events:]:
                parts.append(Text(f"  {ev.t_ns * 1e-9:8.2f} s  {ev.kind:<16} {ev.source:<10} {ev.detail}",
                                  overflow="ellipsis", no_wrap=True))
        return Group(*parts)


def _ignore(key: str, error: ProtocolError) -> None:
    """A goal that is not one: the monitor only draws, it has nobody to tell."""


def run_monitor(view: SwarmView, stop: threading.Event, *, duration_s: float | None, interval_s: float,
                plain: bool) -> None:
    """Redraw `view` every `interval_s` until `stop` or `duration_s`: a `rich` Live display fitted
    to the terminal, or plain snapshots (`plain`, or stdout not a terminal)."""
    tty = sys.stdout.isatty() and not plain
    end = None if duration_s is None else time.monotonic() + duration_s
    live = None
    if tty:
        from rich.console import Console
        from rich.live import Live

        console = Console()
        live = Live(console=console, screen=True, auto_refresh=False, vertical_overflow="crop")
        live.start()
    try:
        view.fetch_goals()
        last_goal_ask = time.monotonic()
        while not stop.is_set() and (end is None or time.monotonic() < end):
            if len(view.goals) < (len(view.state.alive) if view.state is not None else 1) and \
                    time.monotonic() - last_goal_ask > 2.0:
                view.fetch_goals()
                last_goal_ask = time.monotonic()
            if live is not None:
                width, height = live.console.size
                live.update(view.render(width, height), refresh=True)
            else:
                sys.stdout.write("\n".join(view.frame()) + "\n\n")
                sys.stdout.flush()
            stop.wait(interval_s)
    finally:
        if live is not None:
            live.stop()
