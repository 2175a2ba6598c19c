"""The world's command inbox: what the robots answered, and which answers are applied.

`LockstepInbox` opens for one tick with the robots the world waits for and takes each
one's first answer for that tick; the world then waits until all are in or the deadline
passes. `LatestInbox` (realtime) keeps each robot's newest answer. Both record what they
refuse, so the run summary and the log say exactly which answers were applied. Not
thread-safe on their own: the world's Condition guards them (`LockstepInbox.wait` waits
on it), and the world's command callback calls `offer` under it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from enum import Enum

from world.model.commands import CommandBuffer

from .run_summary import Samples

Vec2 = tuple[float, float]
LATENCY_SAMPLES = 100_000  # the newest sense -> cmd latencies kept for the bench's percentiles


class Outcome(Enum):
    """What became of one answer."""

    TAKEN = "taken"  # for the tick the world waits on (lockstep) or the newest (realtime)
    AHEAD = "ahead"  # for a tick the world has not reached: refused as invalid
    LATE = "late"  # an old tick or a duplicate: never applied
    LATE_FIRST = "late_first"  # late, and the robot's first answer for that tick (the log must say)
    STALE = "stale"  # realtime: not newer than the answer held; nothing changes


class LockstepInbox:
    """Commands for the tick in progress (lockstep), written straight into a `CommandBuffer`."""

    def __init__(self, lock: threading.Condition, n: int) -> None:
        self.lock = lock
        self.tick = -1
        self.waiting: set[int] = set()
        self.commands = CommandBuffer(n)
        self.abandoned: set[int] = set()  # lost while the world waited for them
        self.answered_up_to: dict[int, int] = {}  # robot -> newest tick it answered
        self.ignored: list[tuple[int, int]] = []  # (robot, tick): first answers not applied
        self.latency_ms = Samples(LATENCY_SAMPLES)

    @property
    def received(self) -> dict[int, Vec2]:
        """The answers taken for the tick in progress (a copy)."""
        return self.commands.to_dict()

    def open(self, tick: int, expected: set[int]) -> None:
        """Tick `tick` waits for the robots `expected` (called under the lock)."""
        self.tick, self.waiting, self.abandoned = tick, set(expected), set()
        self.commands.clear()

    def offer(self, rid: int, tick: int, u: Vec2, latency_ms: float) -> Outcome:
        """One validated answer from the slot's holder (called under the lock)."""
        if tick > self.tick:
            return Outcome.AHEAD
        if tick < self.tick or rid not in self.waiting:
            if tick > self.answered_up_to.get(rid, -1):
                # The robot's first answer for that tick, not applied (late, or for a tick the world
                # did not wait for it): the log must say so, or resim would apply it.
                self.answered_up_to[rid] = tick
                self.ignored.append((rid, tick))
                return Outcome.LATE_FIRST
            return Outcome.LATE
        self.answered_up_to[rid] = tick
        self.latency_ms.append(latency_ms)
        self.commands.put(rid, u[0], u[1])
        self.waiting.discard(rid)
        if not self.waiting:
            self.lock.notify_all()
        return Outcome.TAKEN

    def robot_lost(self, rid: int) -> None:
        """A robot's liveliness token went: stop waiting for it (called under the lock)."""
        if rid in self.waiting:
            self.abandoned.add(rid)
            self.waiting.discard(rid)
            if not self.waiting:
                self.lock.notify_all()

    def wait(self, deadline: float, stop: threading.Event, clock: Callable[[], float],
             wait_on: Callable[[threading.Condition, float], object] | None = None
             ) -> tuple[CommandBuffer, list[int], list[int], list[tuple[int, int]]]:
        """Until every awaited answer is in, the deadline passes or `stop` is set: (the answers
        taken, missed, abandoned, ignored since the last call). Closes the tick: the answers stay
        in the buffer until the next `open`. `clock` reads the time and `wait_on(lock, s)` waits on
        the lock (the world's `Clock`; by default the lock's own wait)."""
        with self.lock:
            while self.waiting and not stop.is_set():
                left = deadline - clock()
                if left <= 0:
                    break
                if wait_on is None:
                    self.lock.wait(min(left, 0.1))
                else:
                    wait_on(self.lock, min(left, 0.1))
            missed, abandoned = sorted(self.waiting), sorted(self.abandoned)
            received, self.waiting = self.commands, set()
            ignored, self.ignored = self.ignored, []
        return received, missed, abandoned, ignored


class LatestInbox:
    """Each robot's newest answer (realtime)."""

    def __init__(self, lock: threading.Condition) -> None:
        self.lock = lock
        self.tick = -1
        self.latest: dict[int, tuple[int, Vec2, float]] = {}  # robot -> tick, u, received at
        self.latency_ms = Samples(LATENCY_SAMPLES)

    def open(self, tick: int, expected: set[int]) -> None:
        """The world's tick is now `tick` (called under the lock)."""
        self.tick = tick

    def offer(self, rid: int, tick: int, u: Vec2, latency_ms: float, now: float) -> Outcome:
        """One validated answer from the slot's holder (called under the lock)."""
        if tick > self.tick:
            return Outcome.AHEAD
        prev = self.latest.get(rid)
        if prev is not None and tick <= prev[0]:
            return Outcome.STALE
        self.latest[rid] = (tick, u, now)
        if tick < self.tick:
            return Outcome.LATE
        self.latency_ms.append(latency_ms)
        return Outcome.TAKEN

    def robot_lost(self, rid: int) -> None:
        """A lost robot's last answer is not applied any more (called under the lock)."""
        self.latest.pop(rid, None)

    def snapshot(self) -> dict[int, tuple[int, Vec2, float]]:
        """The newest answers, copied under the lock."""
        with self.lock:
            return dict(self.latest)
