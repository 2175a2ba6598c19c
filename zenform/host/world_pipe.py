"""The world's progress to its launcher (`zenform run`, `zenform soak`): the world, started with
`topology.WORLD_PIPE` (`--progress --process-faults wait`), writes JSON lines on stdout (its
progress, the end of its run); the launcher releases it at the end with SIGTERM. Process faults
do not travel here: they are announced and acknowledged on the bus (zenform.host.faults).
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading

from .children import signal_group


class WorldProgress:
    """Reads the world's JSON lines: progress (drawn as one status line on a terminal) and the end
    of the run (`finished`: the summary is written; the world keeps its session open until `release`)."""

    def __init__(self, world: subprocess.Popen, enabled: bool) -> None:
        self.latest: dict = {}
        self.enabled = enabled
        self.finished = threading.Event()
        if world.stdout is None:
            raise ValueError("the world must be started with capture_stdio=True: its progress comes on stdout")
        self._world = world
        self._from_world = world.stdout
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        from ..progress import Bar

        self._bar = Bar("run", quiet=not enabled)  # drawn (rich, on stderr) from the first progress line
        self._drawn = False

    def release(self, timeout_s: float) -> None:
        """Tell the world it may close its session and exit (SIGTERM); wait for it."""
        if self._world.poll() is None:
            signal_group(self._world, signal.SIGTERM)
        try:
            self._world.wait(timeout_s)
        except subprocess.TimeoutExpired:
            pass  # the caller's stop() signals it

    def _read(self) -> None:
        for raw in self._from_world:
            try:
                line = json.loads(raw)
            except ValueError:
                continue
            if not isinstance(line, dict):
                continue
            if line.get("finished") is True:
                self.finished.set()
            else:
                self.latest = line

    def draw(self) -> None:
        """The world's last progress line as the bar: ticks done of the run's, sim time, ticks/s."""
        p = self.latest
        if not self.enabled or not p:
            return
        try:
            tick, ticks, wall_s, sim_s = int(p["tick"]), int(p["ticks"]), float(p["wall_s"]), float(p["sim_time_s"])
        except (KeyError, TypeError, ValueError):
            return
        if not self._drawn:
            self._bar.total = ticks
            self._bar.__enter__()
            self._drawn = True
        rate = tick / wall_s if wall_s > 0 else 0.0
        self._bar.update(tick, total=ticks if ticks != self._bar.total else None,
                         description=f"run: t = {sim_s:7.2f} s {rate:7.0f} ticks/s")

    def finish(self, ticks_run: int | None = None) -> None:
        """Leave the bar on a line of its own, at `ticks_run` (the summary's: the world reports its
        progress every 0.2 s, not at its last tick) or as it last was."""
        if ticks_run is not None and self._drawn:
            self._bar.update(ticks_run)
        self._bar.close()
