"""Progress bars for the long verbs (`run`, `bench`, `info`, `plot`, `resim`, `replay`,
`recover`), drawn with `rich` on stderr.

A bar draws only when stderr is a terminal and `--quiet` was not given; otherwise `bar()`
returns one that does nothing, so a pipe, a log file or a test's captured output gets only
the verb's own lines. `rich` is imported only when a bar is drawn: robot processes never
import this module, and a verb that draws none does not pay for it.

`Bar.advance` may be called once a message: it adds to a local count and hands it to rich
only every `step` (a five-hundredth of the total), so a bar costs nothing measurable on a
loop of a million messages.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any, TextIO, TypeVar

T = TypeVar("T")

UNITS = ("", "bytes", "s")  # what a bar counts: items (messages, ticks, figures), bytes, seconds


def wanted(quiet: bool = False, stream: TextIO | None = None) -> bool:
    """Whether a bar should draw: not `quiet`, and `stream` (default stderr) is a terminal."""
    stream = sys.stderr if stream is None else stream
    if quiet:
        return False
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a closed or odd stream
        return False


class Bar:
    """One task's bar; a context manager. Does nothing unless drawing (see `wanted`)."""

    def __init__(self, description: str, total: float | None = None, *, unit: str = "",
                 quiet: bool = False, stream: TextIO | None = None) -> None:
        if unit not in UNITS:
            raise ValueError(f"unit {unit!r}: one of {UNITS}")
        self.description, self.total, self.unit = description, total, unit
        self.drawing = wanted(quiet, stream)
        self._stream = sys.stderr if stream is None else stream
        self._progress: Any = None
        self._task: Any = None
        self._pending = 0.0
        self._step = self._step_for(total)
        self._last_push = 0.0
        self.completed = 0.0

    @staticmethod
    def _step_for(total: float | None) -> float:
        return max(total / 500, 1e-9) if total else 1.0

    def __enter__(self) -> Bar:
        if self.drawing:
            self._start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _start(self) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            DownloadColumn,
            MofNCompleteColumn,
            Progress,
            TaskProgressColumn,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        if self.unit == "bytes":
            amount: Any = DownloadColumn()
        elif self.unit == "s":
            amount = TextColumn("{task.completed:.1f}/{task.total:.1f} s")
        else:
            amount = MofNCompleteColumn()
        console = Console(file=self._stream, stderr=self._stream is sys.stderr)
        self._progress = Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(), amount,
                                  TimeElapsedColumn(), TimeRemainingColumn(), console=console,
                                  refresh_per_second=8, redirect_stdout=False,
                                  redirect_stderr=self._stream is sys.stderr)
        self._progress.start()
        self._task = self._progress.add_task(self.description, total=self.total)

    def advance(self, n: float = 1) -> None:
        """`n` more done (a message, a tick, some bytes)."""
        self.completed += n
        if self._progress is None:
            return
        self._pending += n
        if self._pending >= self._step:
            self._push()

    def update(self, completed: float | None = None, *, total: float | None = None,
               description: str | None = None) -> None:
        """Set how much is done (absolute), the total, or the label."""
        if completed is not None:
            self._pending += completed - self.completed
            self.completed = completed
        if total is not None:
            self.total = total
            self._step = self._step_for(total)
        if description is not None:
            self.description = description
        if self._progress is None:
            return
        now = time.monotonic()
        if total is not None or description is not None or self._pending >= self._step or now - self._last_push > 0.1:
            self._push(total=total, description=description)

    def _push(self, **changes: Any) -> None:
        fields = {k: v for k, v in changes.items() if v is not None}
        self._progress.update(self._task, advance=self._pending, **fields)
        self._pending = 0.0
        self._last_push = time.monotonic()

    def track(self, items: Iterable[T], weight: float = 1) -> Iterator[T]:
        """Yield `items`, advancing `weight` for each."""
        for item in items:
            yield item
            self.advance(weight)

    def close(self) -> None:
        """Draw the last state and leave the bar on the terminal (a line of its own)."""
        if self._progress is None:
            return
        if self._pending:
            self._push()
        self._progress.refresh()
        self._progress.stop()
        self._progress = None


def bar(description: str, total: float | None = None, *, unit: str = "", quiet: bool = False) -> Bar:
    """A `Bar` on stderr (a context manager): advance it once a tick, a message or a figure."""
    return Bar(description, total, unit=unit, quiet=quiet)
