"""The `exact` executor: the world and the law in one process, the same code as a real run.

`run_exact` drives `world.model.sim.WorldSim.step` with each robot's `agents.law.step`, as
`world.model.sim.reference_run` does, so a point's summary metrics are bit for bit those of a
lockstep `zenform run` of the same scenario cut at the same tick. It adds the stopping rule
and the study's metrics (`track.Tracker`), and carries out kill and restart faults at
their tick, as a lockstep world does (it waits for the launcher to act before the tick).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agents.in_process import InProcessRobots
from world.model.sim import Commands, Tick, WorldSim
from world.scenario.specs import Scenario

from .spec import StopRule
from .track import Tracker

__all__ = ["SUMMARY_KEYS", "process_events", "run_exact"]

SUMMARY_KEYS = ("radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m", "initial_min_pair_distance_m",
                "order_violations", "convergence_time_s")


def process_events(scenario: Scenario) -> dict[int, list[tuple[str, tuple[int, ...]]]]:
    """Kill and restart faults by the tick they land at: the first tick at or after their start."""
    out: dict[int, list[tuple[str, tuple[int, ...]]]] = {}
    hz = scenario.tick_hz
    for f in scenario.faults:
        if f.kind in ("kill", "restart"):
            k = math.ceil(f.start_s * hz - 1e-9)
            while k / hz < f.start_s:  # the world's test: the window starts at the first t_s >= start_s
                k += 1
            while k > 0 and (k - 1) / hz >= f.start_s:
                k -= 1
            out.setdefault(k, []).append((f.kind, f.robots or tuple(range(scenario.count))))
    return out


def run_exact(scenario: Scenario, stop: StopRule) -> dict[str, Any]:
    """One point: the scenario to its end or its stopping rule; the study's metrics."""
    sim = WorldSim(scenario)
    n = sim.n
    laws = InProcessRobots(sim.model.base_goals[0], n)  # the law, through the scenario's robot model
    procs_alive = np.ones(n, dtype=bool)
    events = process_events(scenario)
    tracker = Tracker(stop, scenario.tick_hz, np.array([scenario.ticks]),
                      np.array([float(np.mean(scenario.radii_m))]))
    idx = np.zeros(1, dtype=np.int64)
    stopped = False

    def exchange(tick: Tick, _changed: list[int]) -> Commands | None:
        nonlocal stopped
        m = sim.metrics
        radial = m.radial_error_max_m
        spacing = m.spacing_error_max_rad
        pair = m.last_min_pair_distance_m
        ending = tracker.update(idx, tick.k, np.array([math.nan if radial is None else radial]),
                                np.array([math.nan if spacing is None else spacing]),
                                np.array([math.nan if pair is None else pair]), np.array([m.order_ok]),
                                np.array([m.converged_since_s is not None]))
        if ending[0]:
            stopped = True
            return None
        received: Commands = {}
        goals = sim.state.goals
        for i, delivered in enumerate(sim.senses(tick)):
            for sense in delivered:
                received.setdefault(i, laws.answer(i, sense, goals[i]))
        return received

    for k in range(scenario.ticks + 1):
        for kind, robots in events.get(k, ()):
            for r in robots:
                procs_alive[r] = kind == "restart"
                laws.restart(r)  # a killed process forgets; a new one starts afresh
        sim.step(k, procs_alive & ~sim.partitioned(k / scenario.tick_hz), exchange)
        if stopped:
            break
    result = tracker.results[0]
    assert result is not None
    result.update(sim.metrics.summary())
    if scenario.control.law:
        result["law_failures"] = laws.failures()
    return result
