"""What every zenform process shares: a stop flag set by SIGINT/SIGTERM, stop signals caught
for a blocking call, a wall clock that never jumps, and one-line errors."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time
from collections.abc import Iterator

from .errors import ZenformError

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
WAITING = "waiting for a router at"  # what a process says while it waits (`zenform robots` looks for it)


def stop_on_signals() -> threading.Event:
    """An Event set on SIGINT or SIGTERM, so a main loop can finish cleanly instead of dying."""
    stop = threading.Event()

    def handler(signum: int, _frame: object) -> None:
        stop.set()

    for sig in STOP_SIGNALS:
        signal.signal(sig, handler)
    return stop


class Stopped(ZenformError):
    """SIGINT or SIGTERM came while the process was still getting ready (waiting for its router):
    it stops at once, with exit code 128 + the signal's number (130, 143) and this one line."""

    def __init__(self, signum: int, doing: str) -> None:
        self.signum = signum
        self.exit_code = 128 + signum
        super().__init__(f"stopped by {signal.Signals(signum).name} while {doing}")


class CaughtSignals:
    """The stop signals that came while `catch_stop_signals` held them (first one first)."""

    def __init__(self) -> None:
        self.signums: list[int] = []

    @property
    def first(self) -> int | None:
        """The first stop signal caught, or None."""
        return self.signums[0] if self.signums else None


@contextlib.contextmanager
def catch_stop_signals() -> Iterator[CaughtSignals | None]:
    """While inside, SIGINT and SIGTERM are only noted (the caller polls `first` and stops);
    on the way out the handlers that were there before come back, and a signal caught but not
    acted on is raised again for them, so it is never lost. Gives None (and catches nothing)
    outside the main thread, where Python cannot handle signals."""
    if threading.current_thread() is not threading.main_thread():
        yield None
        return
    caught = CaughtSignals()

    def note(signum: int, _frame: object) -> None:
        caught.signums.append(signum)  # only a list append: safe at any point of the main thread

    previous = {sig: signal.signal(sig, note) for sig in STOP_SIGNALS}
    acted = False
    try:
        yield caught
    except Stopped:
        acted = True
        raise
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if caught.signums and not acted:
            signal.raise_signal(caught.signums[0])  # to the handler that was there before


# A wall clock that never jumps: the wall time at start, then advanced by the monotonic clock
# only. For times that are also compared as durations (a log's message times: replay paces by
# them, a recorder splits by them), so that a step of the system clock (NTP, a VM resumed, an
# operator) neither stalls nor hurries anything. It stays within the clock drift of true time.
_WALL0_NS = time.time_ns()
_MONO0_NS = time.monotonic_ns()


def steady_time_ns() -> int:
    """Nanoseconds since the epoch, from the wall clock at import and the monotonic clock since."""
    return _WALL0_NS + (time.monotonic_ns() - _MONO0_NS)


def fail(message: str, code: int = 1) -> int:
    """Print one line naming what was wrong; return the exit code."""
    print(f"zenform: error: {message}", file=sys.stderr, flush=True)
    return code
