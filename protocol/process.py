"""What every zenform process shares: a stop flag set by SIGINT/SIGTERM, one-line errors."""

from __future__ import annotations

import signal
import sys
import threading

_signalled: list[int] = []  # the signals the current stop flag was set by (open_session reads it)


def stop_on_signals() -> threading.Event:
    """An Event set on SIGINT or SIGTERM, so a main loop can finish cleanly instead of dying."""
    stop = threading.Event()
    _signalled.clear()

    def handler(signum: int, _frame: object) -> None:
        _signalled.append(signum)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return stop


def stop_signal() -> int | None:
    """The signal that set the current stop flag (`stop_on_signals`), or None while none came."""
    return _signalled[0] if _signalled else None


def fail(message: str, code: int = 1) -> int:
    """Print one line naming what was wrong; return the exit code."""
    print(f"zenform: error: {message}", file=sys.stderr, flush=True)
    return code
