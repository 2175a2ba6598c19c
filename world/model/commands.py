"""The commands that reach the world for one tick, written as they arrive, applied at once.

At 10,000 robots a dict of commands costs the world's loop most of a millisecond to
turn into arrays each tick; here each command goes straight into a preallocated
(N, 2) array as it is received, with a "received" mask beside it, and applying a
tick's commands is one gather and one scatter.
"""

from __future__ import annotations

import operator
from collections.abc import Iterable, Mapping
from typing import cast

import numpy as np


class CommandBuffer:
    """One tick's commands for robots 0..n-1: `put` each as it arrives, `take_into` the held
    commands, `clear` for the next tick.

    Not locked: the world's command callback and its loop share it under the world's lock,
    as they share the inbox. A robot's later `put` in one tick replaces its earlier one.
    """

    def __init__(self, n: int) -> None:
        if n < 0:
            raise ValueError("n must be >= 0")
        self.n = n
        self.inbox = np.zeros((n, 2))  # (ux, uy) of robot i in row i, valid where `received`
        self.received = np.zeros(n, dtype=bool)
        # Item writes through memoryviews cost a third of numpy's scalar assignments. `.data` is
        # the array's memoryview; its items are floats ("d"), which no stub can tell from the array.
        self._u = cast("memoryview[float]", self.inbox.reshape(-1).data)  # flat: 2 rid, 2 rid + 1
        self._got = self.received.view(np.uint8).data

    def put(self, rid: int, ux: float, uy: float) -> None:
        """Robot `rid`'s command for this tick (IndexError outside 0..n-1)."""
        if not 0 <= rid < self.n:
            raise IndexError(f"robot {rid} is not in 0..{self.n - 1}")
        k = 2 * rid
        self._u[k] = ux
        self._u[k + 1] = uy
        self._got[rid] = 1

    def put_many(self, commands: Mapping[int, tuple[float, float]] | Iterable[tuple[int, tuple[float, float]]]) -> None:
        """`put` every (rid, (ux, uy)) of a mapping or of an iterable of pairs."""
        items = commands.items() if isinstance(commands, Mapping) else commands
        for rid, (ux, uy) in items:
            self.put(rid, ux, uy)

    def __len__(self) -> int:
        return int(np.count_nonzero(self.received))

    def __contains__(self, rid: object) -> bool:
        try:
            i = operator.index(rid)  # type: ignore[arg-type]
        except TypeError:
            return False
        return 0 <= i < self.n and bool(self._got[i])

    def ids(self) -> np.ndarray:
        """The robots with a command this tick, increasing."""
        return np.flatnonzero(self.received)

    def take_into(self, u: np.ndarray) -> np.ndarray:
        """Copy the received commands into the held commands `u` (N, 2), in place; the others
        keep theirs (zero-order hold). Returns the ids copied. The buffer is left as it is:
        `clear()` opens the next tick."""
        ids = np.flatnonzero(self.received)
        if ids.size:
            if u.dtype == np.float64 and u.shape == (self.n, 2) and u.flags.c_contiguous:
                # Rows as complex numbers: a 1-D gather and scatter, ten times cheaper than rows.
                dst = u.view(np.complex128).reshape(self.n)
                dst[ids] = self.inbox.view(np.complex128).reshape(self.n)[ids]
            else:
                u[ids] = self.inbox[ids]
        return ids

    def to_dict(self) -> dict[int, tuple[float, float]]:
        """The received commands as {rid: (ux, uy)}, for code that still takes a dict."""
        ids = self.ids()
        return dict(zip(ids.tolist(), map(tuple, self.inbox[ids].tolist()), strict=True))

    def clear(self) -> None:
        """Forget every command (the rows are left as they are: only the mask says what is valid)."""
        self.received[:] = False
