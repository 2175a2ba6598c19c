"""`zenform monitor`: a live terminal view of a running swarm.

It listens to what an observer may see (world/state, commands, events, liveliness)
and asks the world for the goals, then redraws in place a few times a second: on a
terminal in the alternate screen without flicker, elsewhere as plain snapshots.
"""

from __future__ import annotations

import collections
import sys
import threading
import time

import numpy as np

from protocol import Event, Goal, Keys, ProtocolError, WorldState, decode_event
from protocol.bus import Bus, query_typed
from world.metrics import min_pair_distance, radial_errors, spacing_errors
from world.sensing import ring_order_ok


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

    def frame(self, width: int = 100) -> list[str]:
        """The view as terminal lines: the world, the errors, the rates, a row per robot (40 at most), the latest events (cut at `width`)."""
        with self._lock:
            state, goals, alive = self.state, dict(self.goals), set(self.alive)
            events = list(self.events)
        now = time.monotonic()
        rates = self.rates()
        lines = [f"zenform monitor  {self.keys.ns}   world {'up' if self.world_alive else 'down'}   "
                 f"robots alive {len(alive)}" + (f"/{len(state.alive)}" if state is not None else "")]
        if state is None:
            lines.append("waiting for world/state …")
        else:
            n = len(state.alive)
            tpos = np.asarray(state.target[:2])
            # Not len(): goals may name robots beyond n. A state of no robot has no error to show.
            have_goals = n > 0 and all(i in goals for i in range(n))
            if have_goals:
                radii = np.array([goals[i].radius_m for i in range(n)])
                gaps = np.array([goals[i].gap_next_rad for i in range(n)])
                rad = radial_errors(state.pos, tpos, radii, state.present)
                spc = spacing_errors(state.pos, tpos, gaps, state.present)
            order = ring_order_ok(state.pos, tpos, state.present)
            lines.append(f"tick {state.tick}   t = {state.t_ns * 1e-9:8.2f} s   "
                         f"min pair distance {min_pair_distance(state.pos[state.present]):8.2f} m   "
                         f"order {'ok' if order else 'BROKEN'}")
            if have_goals:
                lines.append(f"radial error max {np.nanmax(np.abs(rad)):9.4f} m   "
                             f"spacing error max {np.nanmax(np.abs(spc)):8.4f} rad")
            else:
                lines.append("goals not known yet (asking the world)")
            lines.append("rates: " + "   ".join(f"{k} {v:7.1f}/s" for k, v in rates.items()))
            lines.append("")
            lines.append(" id  alive   radial m   spacing rad   cmd age ms")
            shown = range(min(n, 40))
            for i in shown:
                age = now - self.last_cmd_s[i] if i in self.last_cmd_s else None
                r = f"{rad[i]:+10.4f}" if have_goals and np.isfinite(rad[i]) else f"{'-':>10}"
                s = f"{spc[i]:+12.4f}" if have_goals and np.isfinite(spc[i]) else f"{'-':>12}"
                a = f"{age * 1e3:11.0f}" if age is not None else f"{'-':>11}"
                lines.append(f"{i:3d}  {'yes' if bool(state.alive[i]) else 'NO ':>5}  {r}  {s}  {a}")
            if n > len(shown):
                lines.append(f"… and {n - len(shown)} more robots")
        lines.append("")
        lines.append("recent events:")
        for ev in events[-8:]:
            lines.append(f"  {ev.t_ns * 1e-9:8.2f} s  {ev.kind:<16} {ev.source:<10} {ev.detail}"[:width])
        return lines


def _ignore(key: str, error: ProtocolError) -> None:
    """A goal that is not one: the monitor only draws, it has nobody to tell."""


def run_monitor(view: SwarmView, stop: threading.Event, *, duration_s: float | None, interval_s: float,
                plain: bool) -> None:
    """Redraw `view` every `interval_s` until `stop` or `duration_s`, in place on a terminal (plain lines if `plain`)."""
    tty = sys.stdout.isatty() and not plain
    end = None if duration_s is None else time.monotonic() + duration_s
    out = sys.stdout
    if tty:
        out.write("\x1b[?1049h\x1b[?25l")  # alternate screen, hidden cursor
    try:
        view.fetch_goals()
        last_goal_ask = time.monotonic()
        while not stop.is_set() and (end is None or time.monotonic() < end):
            if len(view.goals) < (len(view.state.alive) if view.state is not None else 1) and \
                    time.monotonic() - last_goal_ask > 2.0:
                view.fetch_goals()
                last_goal_ask = time.monotonic()
            frame = view.frame()
            if tty:
                out.write("\x1b[H" + "\x1b[K\n".join(frame) + "\x1b[K\n\x1b[J")  # redraw in place: no flicker
            else:
                out.write("\n".join(frame) + "\n\n")
            out.flush()
            stop.wait(interval_s)
    finally:
        if tty:
            out.write("\x1b[?25h\x1b[?1049l")
            out.flush()
