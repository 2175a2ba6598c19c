"""Every robot's law in one process: what `world.model.sim.reference_run` and the `exact` study
executor run in place of robot processes.

Each robot's law goes through its goal's robot model (`agents.models.controller`); a plug-in
law runs under a `agents.plugin.Guard`, so a failing law holds its command and counts the
failure as a robot process does.
"""

from __future__ import annotations

from protocol.messages import Goal, Sense

from . import law as paper
from .models import controller
from .plugin import Guard, Vec2, load_for_goal

__all__ = ["InProcessRobots"]


class InProcessRobots:
    """Every robot's law in one process (`world.model.sim.reference_run`, the `exact` study executor):
    the paper's law called as a robot process calls it, a plug-in law through a `Guard` each
    (no deadline: in one process nothing can be cut short), so a failing law holds and counts."""

    def __init__(self, goal: Goal, n: int) -> None:
        self._law = load_for_goal(goal)
        self._step = controller(goal)
        self._plugin = bool(goal.law)
        self._guards = [self._guard() for _ in range(n)] if self._plugin else []
        self._states = [] if self._plugin else [paper.initial_state() for _ in range(n)]
        self._retired: dict[str, int] = {}

    def _guard(self) -> Guard:
        return Guard(self._step, self._law.initial_state())

    def answer(self, i: int, sense: Sense, goal: Goal) -> Vec2:
        """Robot i's command for `sense`."""
        if self._plugin:
            return self._guards[i].answer(sense, goal)
        u, self._states[i] = self._step(sense, goal, self._states[i])
        return u

    def restart(self, i: int) -> None:
        """Robot i's process starts afresh (a kill, a restart)."""
        if self._plugin:
            for kind, count in self._guards[i].counts.items():
                self._retired[kind] = self._retired.get(kind, 0) + count
            self._guards[i] = self._guard()
        else:
            self._states[i] = paper.initial_state()

    def failures(self) -> dict[str, int]:
        """The law's failures so far, by kind, over every robot (and every process it had)."""
        out = dict(self._retired)
        for g in self._guards:
            for kind, count in g.counts.items():
                out[kind] = out.get(kind, 0) + count
        return out
