"""`zenform resim`: rebuild a lockstep run's world from its log and check it reproduces.

The world is rebuilt from the scenario in the log's run_start event (or another
scenario, to ask "what would these same commands have done in that world?"),
driven tick by tick with the commands the log shows were applied, and its states
are compared with the logged `world/state` (positions, velocities and, for a model with one,
headings). A lockstep log must reproduce bit for bit, whatever the robot model.

Which commands were applied: a log whose world says so (`commands_applied` events,
one a tick, naming the robots whose command it applied) is taken at its word; each
named robot's command is its first logged answer to that tick from the process then
holding its slot (the latest `robot_ready` at or before the tick). An older log is
read by inference: every first answer of a slot's holders, except those the world's
events say it did not apply (`deadline_miss`, `tick_abandoned`, `robot_resumed`,
`commands_ignored`).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from protocol import EventKind, payload_as
from protocol.events import (
    CommandsApplied,
    CommandsIgnored,
    DeadlineMiss,
    RobotReady,
    RobotResumed,
    RunStart,
    TickAbandoned,
)
from world.resume import ResumePoint
from world.scenario import Scenario
from world.sim import WorldSim

from .reader import LogError, RunLog


@dataclass(frozen=True)
class ResimResult:
    """How a resimulation compared with the log: the largest position and velocity gaps, and the first tick that differed."""
    ticks: int
    max_pos_diff_m: float
    max_vel_diff_mps: float
    first_diff_tick: int | None
    identical: bool
    applied_from: str = "inferred"  # or "commands_applied": the world logged what it applied
    max_heading_diff_rad: float = 0.0  # a model with a heading (a unicycle); inf: one side has none


def whole_across_seams(run: RunLog) -> None:
    """Refuse, in one line, a run read from several files that resim cannot drive through: ticks
    that no file holds at a seam, or a world that resumed (its state there was not the tick order's)."""
    for seam in run.seams:
        if seam.kind == "world" and seam.states_before:  # (a resumed world's own log alone: it resims)
            raise LogError(f"{seam.after}: the world resumed there (at tick {seam.tick_after}): resim the files "
                           "before and after it apart")
        if seam.lost_ticks or seam.lost:
            first = (seam.tick_before or 0) + 1
            raise LogError(f"{seam.after}: ticks {first}-{first + max(seam.lost_ticks, 1) - 1} are in no file "
                           f"(the seam after {seam.before}): resim needs every tick")


def resimulate(run: RunLog, scenario: Scenario | None = None, *, quiet: bool = True) -> ResimResult:
    """Replay the logged commands into a fresh WorldSim; compare with the logged states (with a
    bar of the ticks on a terminal, unless `quiet`)."""
    from ..progress import bar

    sc = scenario or run.scenario()
    if not run.states:
        raise LogError(f"{run.path}: no world/state messages to compare with")
    sim = WorldSim(sc, _resumed_at(run, sc))
    if sim.n != run.robots:
        raise LogError(f"{run.path}: the log has {run.robots} robots, the scenario {sim.n}")
    if run.events_of(EventKind.COMMANDS_APPLIED):
        applied, source = logged_commands(run), "commands_applied"
    else:
        applied, source = inferred_commands(run), "inferred"
    max_pos = max_vel = max_heading = 0.0
    first_diff = None
    last = run.states[-1].tick
    with bar("resim: ticks", len(run.states), quiet=quiet) as shown:
        for state in shown.track(run.states):
            k = state.tick

            def compare_then_apply(tick, _changed, state=state):
                nonlocal max_pos, max_vel, max_heading, first_diff
                dp = float(np.max(np.abs(sim.pos - state.pos))) if sim.n else 0.0
                dv = float(np.max(np.abs(tick.vel - state.vel))) if sim.n else 0.0
                dh = _heading_diff(sim.heading, state.heading)
                if (dp or dv or dh) and first_diff is None:
                    first_diff = tick.k
                max_pos, max_vel, max_heading = max(max_pos, dp), max(max_vel, dv), max(max_heading, dh)
                if tick.k == last:
                    return None
                return {rid: u for rid, u in applied.get(tick.k, {}).items() if 0 <= rid < sim.n}

            # The bodies alive and present as the log has them; then the one tick order of WorldSim.
            sim.step(k, state.alive, compare_then_apply, present=state.present)
    return ResimResult(last, max_pos, max_vel, first_diff, first_diff is None, source, max_heading)


def _heading_diff(ours: np.ndarray | None, logged: np.ndarray | None) -> float:
    """The largest heading difference, rad (0 for two models without one, inf if only one has it)."""
    if ours is None and logged is None:
        return 0.0
    if ours is None or logged is None or ours.shape != logged.shape:
        return float("inf")
    return float(np.max(np.abs(ours - logged))) if ours.size else 0.0


def _resumed_at(run: RunLog, sc: Scenario) -> ResumePoint | None:
    """A resumed world's log starts at the state it resumed from (see `world.resume`): rebuild that
    world from the log's first state, as the resumed world built it from the crashed one's last."""
    starts = [payload_as(e, RunStart) for e in run.events_of(EventKind.RUN_START)]
    if not starts or not starts[0].resumed_from:
        return None
    first = run.states[0]
    if first.pos.shape[0] != sc.count:
        return None  # the robot count check below says so
    return ResumePoint.of_state(first, tuple(sc.goals()))


Applied = dict[int, dict[int, tuple[float, float]]]  # tick -> robot -> the command applied


def logged_commands(run: RunLog) -> Applied:
    """The commands the world applied, as its `commands_applied` events name them."""
    ready: dict[int, list[tuple[int, str]]] = {}  # robot -> (t_ns, incarnation), in time order
    for e in run.events_of(EventKind.ROBOT_READY):
        if e.robot is not None:
            ready.setdefault(e.robot, []).append((e.t_ns, payload_as(e, RobotReady).inc))
    for grants in ready.values():
        grants.sort(key=lambda g: g[0])

    def holder(rid: int, t_ns: int) -> str | None:
        grants = ready.get(rid)
        if not grants:
            return None  # a log with no robot_ready: any process's answer
        i = bisect.bisect_right([t for t, _ in grants], t_ns)
        return grants[i - 1][1] if i else ""

    wanted: dict[tuple[int, int], tuple[float, float] | None] = {}
    for e in run.events_of(EventKind.COMMANDS_APPLIED):
        done = payload_as(e, CommandsApplied)
        for rid in done.robots:
            wanted[(rid, done.tick)] = None
    for rid, cmds in run.cmds.items():
        for c in cmds:
            key = (rid, c.tick)
            if key in wanted and wanted[key] is None:
                inc = holder(rid, c.t_ns)
                if inc is None or c.inc == inc:
                    wanted[key] = c.u  # the first answer of the holder is the applied one
    applied: Applied = {}
    for (rid, tick), u in wanted.items():
        if u is not None:  # not in the log (a recording that lost it): the comparison will tell
            applied.setdefault(tick, {})[rid] = u
    return applied


def inferred_commands(run: RunLog) -> Applied:
    """The commands a log without `commands_applied` shows were applied (see the module doc)."""
    missed: dict[int, set[int]] = {}
    for kind in (EventKind.DEADLINE_MISS, EventKind.TICK_ABANDONED, EventKind.ROBOT_RESUMED):
        for e in run.events_of(kind):
            late = e.payload
            assert isinstance(late, (DeadlineMiss, TickAbandoned, RobotResumed))  # these kinds' payloads
            missed.setdefault(late.tick, set()).update(late.robots)
    for e in run.events_of(EventKind.COMMANDS_IGNORED):  # first answers the world did not apply
        for rid, tick in payload_as(e, CommandsIgnored).commands:
            missed.setdefault(tick, set()).add(rid)
    holders: dict[int, set[str]] = {}  # the processes the world let command each slot
    for e in run.events_of(EventKind.ROBOT_READY):
        if e.robot is not None:
            holders.setdefault(e.robot, set()).add(payload_as(e, RobotReady).inc)
    applied: Applied = {}
    for rid, cmds in run.cmds.items():
        for c in cmds:
            if holders and c.inc not in holders.get(rid, set()):
                continue  # refused by the world (a babbler, a stale process)
            if c.tick not in missed or rid not in missed[c.tick]:
                applied.setdefault(c.tick, {}).setdefault(rid, c.u)  # the first answer is the applied one
    return applied
