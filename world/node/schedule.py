"""The run's fault schedule: the scenario's plan, what `zenform chaos` adds, and when each
fault's window opens and closes.

The world asks `due(t_s)` every tick and announces each start and end once, at the first
tick at or after its time; process faults (kill, freeze, restart, babble) are then announced
on the bus for whoever owns the robots to carry out and acknowledge (`WorldNode._process_fault`;
`by_chaos` marks those `zenform chaos` sent, which never hold the tick). Plans from `zenform
chaos` arrive as the payload of a Zenoh query (a `protocol.control.FaultPlan`, its size and
shape checked at decode), with times relative to the world's now; each fault is validated like
a scenario's `[[faults]]`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

from protocol.control import FaultPlan
from world.scenario.faultplan import (
    LINK_KINDS,
    PROCESS_KINDS,
    SENSOR_KINDS,
    Fault,
    parse_chaos_plan,
)
from world.scenario.toml_reader import ScenarioError


class PlanRefused(ValueError):
    """A chaos plan the world does not take; the message is the one-line answer."""


class FaultSchedule:
    """Every fault of the run, in the order they became known, and their announced windows."""

    def __init__(self, faults: Sequence[Fault], robots: int, duration_s: float, relays: bool = False) -> None:
        self.faults: list[Fault] = list(faults)
        self.robots, self.duration_s, self.relays = robots, duration_s, relays
        self.pending: list[Fault] = []  # accepted from chaos, not yet in the run (guarded by the world's lock)
        self.by_chaos: set[int] = set()  # indices of process faults chaos carries out itself
        self._announced: dict[str, set[int]] = {"start": set(), "end": set()}

    def parse(self, plan: FaultPlan, now_s: float) -> list[Fault]:
        """A chaos plan (decoded from the query's payload) as faults starting from `now_s`;
        PlanRefused with a one-line reason for a fault that is not one."""
        try:
            faults = parse_chaos_plan([dict(f) for f in plan.faults], self.robots, self.duration_s, now_s)
        except (ScenarioError, ValueError, TypeError, ArithmeticError, RecursionError) as err:
            # ArithmeticError: float() of a huge integer
            raise PlanRefused(str(err).replace("chaos: ", "", 1)) from None
        if self.relays and any(f.kind in SENSOR_KINDS or (f.kind in LINK_KINDS and f.link == "sense")
                               for f in faults):
            raise PlanRefused("sensing relays compute sensing from the scenario's faults only: "
                              "sensor and sense-link faults cannot be added to a running relay run")
        return faults

    def accept(self, faults: list[Fault]) -> list[int]:
        """Queue faults for the next tick (under the world's lock); their indices in the run."""
        first = len(self.faults) + len(self.pending)
        self.pending.extend(faults)
        return list(range(first, first + len(faults)))

    def take_pending(self) -> list[Fault]:
        """The queued faults, now part of the run (under the world's lock)."""
        pending, self.pending = self.pending, []
        for f in pending:
            self.faults.append(f)
            if f.kind in PROCESS_KINDS:
                self.by_chaos.add(len(self.faults) - 1)
        return pending

    def due(self, t_s: float) -> Iterator[tuple[int, Fault, str]]:
        """(index, fault, "start" | "end") for every window edge at or before t_s not yet announced."""
        for idx, f in enumerate(self.faults):
            for phase, at in (("start", f.start_s), ("end", f.end_s)):
                announced = self._announced[phase]
                if at is None or idx in announced or at > t_s:
                    continue
                announced.add(idx)
                yield idx, f, phase
