"""`zenform resim`: rebuild a lockstep run's world from its log and check it reproduces.

The world is rebuilt from the scenario in the log's run_start event (or another
scenario, to ask "what would these same commands have done in that world?"),
driven tick by tick with the commands the log shows were applied, and its states
are compared with the logged `world/state`. A lockstep log must reproduce bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from world.scenario import Scenario
from world.sim import WorldSim

from .reader import LogError, RunLog


@dataclass(frozen=True)
class ResimResult:
    ticks: int
    max_pos_diff_m: float
    max_vel_diff_mps: float
    first_diff_tick: int | None
    identical: bool


def resimulate(run: RunLog, scenario: Scenario | None = None) -> ResimResult:
    """Replay the logged commands into a fresh WorldSim; compare with the logged states."""
    sc = scenario or run.scenario()
    if not run.states:
        raise LogError(f"{run.path}: no world/state messages to compare with")
    sim = WorldSim(sc)
    if sim.n != run.robots:
        raise LogError(f"{run.path}: the log has {run.robots} robots, the scenario {sim.n}")
    missed: dict[int, set[int]] = {}
    for e in run.events_of("deadline_miss") + run.events_of("tick_abandoned") + run.events_of("robot_resumed"):
        robots = e.data.get("robots", [])
        if isinstance(e.data.get("tick"), int) and isinstance(robots, list):
            missed.setdefault(e.data["tick"], set()).update(r for r in robots if isinstance(r, int))
    for e in run.events_of("commands_ignored"):  # first answers the world did not apply
        for pair in e.data.get("commands", []):
            if isinstance(pair, list) and len(pair) == 2 and all(isinstance(x, int) for x in pair):
                missed.setdefault(pair[1], set()).add(pair[0])
    holders: dict[int, set[str]] = {}  # the processes the world let command each slot
    for e in run.events_of("robot_ready"):
        if e.robot is not None and isinstance(e.data.get("inc"), str):
            holders.setdefault(e.robot, set()).add(e.data["inc"])
    applied: dict[int, dict[int, tuple[float, float]]] = {}
    for rid, cmds in run.cmds.items():
        for c in cmds:
            if holders and c.inc not in holders.get(rid, set()):
                continue  # refused by the world (a babbler, a stale process)
            if c.tick not in missed or rid not in missed[c.tick]:
                applied.setdefault(c.tick, {}).setdefault(rid, c.u)  # the first answer is the applied one
    max_pos = max_vel = 0.0
    first_diff = None
    last = run.states[-1].tick
    for state in run.states:
        k = state.tick

        def logged_commands(tick, _changed, state=state):
            nonlocal max_pos, max_vel, first_diff
            dp = float(np.max(np.abs(sim.pos - state.pos))) if sim.n else 0.0
            dv = float(np.max(np.abs(tick.vel - state.vel))) if sim.n else 0.0
            if (dp or dv) and first_diff is None:
                first_diff = tick.k
            max_pos, max_vel = max(max_pos, dp), max(max_vel, dv)
            if tick.k == last:
                return None
            return {rid: u for rid, u in applied.get(tick.k, {}).items() if 0 <= rid < sim.n}

        # The bodies alive and present as the log has them; then the one tick order of WorldSim.
        sim.step(k, state.alive, logged_commands, present=state.present)
    return ResimResult(last, max_pos, max_vel, first_diff, first_diff is None)
