"""The world's pipe to its launcher (`zenform run`, `zenform soak`): the world, started with
`topology.WORLD_PIPE` (`--progress --process-faults stdio`), writes JSON lines on stdout
(progress, its process faults, the end of its run) and reads on stdin the launcher's
acknowledgement of each process fault and, at the end, its release.
"""

from __future__ import annotations

import json
import subprocess
import threading


class WorldProgress:
    """Reads the world's JSON lines: progress (drawn as one status line on a terminal), process
    faults, which `on_fault` carries out before the world is told to go on, and the end of the
    run (`finished`: the summary is written; the world keeps its session open until `release`)."""

    def __init__(self, world: subprocess.Popen, enabled: bool, on_fault) -> None:
        self.latest: dict = {}
        self.enabled = enabled
        self.finished = threading.Event()
        self._on_fault = on_fault
        if world.stdout is None or world.stdin is None:
            raise ValueError("the world must be started with capture_stdio=True: progress and faults come on its pipes")
        self._world = world
        self._from_world, self._to_world = world.stdout, world.stdin
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        from ..progress import Bar

        self._bar = Bar("run", quiet=not enabled)  # drawn (rich, on stderr) from the first progress line
        self._drawn = False

    def release(self, timeout_s: float) -> None:
        """Tell the world it may close its session and exit (a line, then EOF); wait for it."""
        try:
            self._to_world.write(b"exit\n")
            self._to_world.close()
        except (BrokenPipeError, OSError, ValueError):
            pass  # it has gone already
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
            elif "process_fault" in line:
                try:
                    self._on_fault(line["process_fault"])
                finally:
                    try:
                        self._to_world.write(b"done\n")
                        self._to_world.flush()
                    except (BrokenPipeError, OSError, ValueError):  # ValueError: released meanwhile
                        pass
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
