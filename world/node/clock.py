"""The world process's clock: where its loop reads the time, sleeps and waits.

`WorldNode` takes a `Clock` (`REAL_CLOCK` by default: `time.monotonic`, `time.sleep` and the
waitable's own `wait`), so a test can drive a whole world with a `SteppedClock`, whose time moves
only when the world sleeps or waits, and never really sleeps: a run of many seconds of sim time
over the in-memory bus takes milliseconds. Wall-clock *dates* (`time.time`) stay the real ones.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol

__all__ = ["REAL_CLOCK", "Clock", "RealClock", "SteppedClock"]


class Clock(Protocol):
    """Monotonic time in seconds, a sleep, and a wait on an event or a condition."""

    def monotonic(self) -> float:
        """Seconds from an arbitrary origin; never goes back."""
        ...

    def sleep(self, seconds: float) -> None:
        """Let `seconds` pass."""

    def wait(self, on: threading.Event | threading.Condition, timeout_s: float) -> bool:
        """Wait up to `timeout_s` for `on` (an Event; or a Condition whose lock the caller holds);
        what `on.wait` returns."""
        ...


class RealClock:
    """The machine's: `time.monotonic`, `time.sleep`, `on.wait(timeout)`."""

    monotonic = staticmethod(time.monotonic)
    sleep = staticmethod(time.sleep)

    @staticmethod
    def wait(on: threading.Event | threading.Condition, timeout_s: float) -> bool:
        """`on.wait(timeout_s)`."""
        return on.wait(timeout_s)


REAL_CLOCK: Clock = RealClock()


class SteppedClock:
    """A clock whose time moves only when its owner sleeps or waits, by exactly that long, at once.

    For one thread driving everything (a world and its robots over `protocol.bus.MemoryBus`, where
    every delivery is inline): a wait on a condition returns at once with its time spent, as a wait
    nobody notified does; a wait on an event returns whether it is set.
    """

    def __init__(self, start: float = 0.0) -> None:
        self.now = start
        self.slept = 0.0  # the total time spent in sleep() and wait()

    def monotonic(self) -> float:
        """The current time."""
        return self.now

    def advance(self, seconds: float) -> None:
        """Move the time on by `seconds` (not negative)."""
        if seconds < 0:
            raise ValueError(f"a clock never goes back: advance({seconds!r})")
        self.now += seconds

    def sleep(self, seconds: float) -> None:
        """The time moves on by `seconds` (a negative sleep is none, as `time.sleep(0)`)."""
        seconds = max(0.0, seconds)
        self.slept += seconds
        self.advance(seconds)

    def wait(self, on: threading.Event | threading.Condition, timeout_s: float) -> bool:
        """An event already set returns True at once; otherwise the whole timeout passes."""
        if isinstance(on, threading.Event) and on.is_set():
            return True
        self.sleep(timeout_s)
        return on.is_set() if isinstance(on, threading.Event) else False
