"""`zenform resim`: rebuild a lockstep run's world from its log and check it reproduces.

The world is rebuilt from the scenario in the log's run_start event (or another
scenario, to ask "what would these same commands have done in that world?"),
driven tick by tick with the commands the log shows were applied, and its states
are compared with the logged `world/state` (positions, velocities and, for a model with one,
headings). A lockstep log must reproduce bit for bit, whatever the robot model, on a machine
whose floating point gives the same bits (see docs/logs.md, "Reproducible on which machines").

Three verdicts (`ResimResult.verdict`):
- "identical": the world, running on its own from the scenario's start, gives every logged
  state bit for bit.
- "within_rounding": it does not, but every tick is the log's up to rounding: re-simulated
  from the *logged* state before it (the bodies put where the log has them, the same
  commands held), each position, velocity and heading is within `ROUNDING_ULPS` units in
  the last place of that tick's magnitudes (see `tick_scales`). A world running on its own
  re-integrates its own state, so a rounding difference carries on and grows with the ticks
  of a closed loop; re-simulated tick by tick it stays at rounding level however long the
  run, so this bound does not grow with the tick count. That is a log from a machine whose
  floating point differs (another numpy SIMD level, BLAS kernel, libm), or from an older
  zenform that summed in another order.
- "differs": some tick is not the log's even from the logged state before it.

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
import dataclasses
import math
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
from world.model.resume_point import ResumePoint
from world.model.sim import WorldSim
from world.scenario.file import disturbance_bound
from world.scenario.specs import DoubleIntegratorModel, Scenario, UnicycleModel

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
    # The verdict (see the module doc): "identical", "within_rounding" or "differs". For a log that
    # is not identical, the per-tick check's largest difference, in the quantity's unit, and where;
    # `rounding_ulps` is it in units in the last place of its tick's magnitude (`tick_scales`).
    verdict: str = "identical"
    rounding_diff: float = 0.0
    rounding_quantity: str = ""  # "position" (m), "velocity" (m/s) or "heading" (rad)
    rounding_tick: int | None = None
    rounding_robot: int | None = None
    rounding_ulps: float = 0.0
    beyond_rounding_tick: int | None = None  # the first tick beyond ROUNDING_ULPS, per tick

    def plain(self) -> dict:
        """The fields as JSON values (`zenform resim --json`)."""
        out = dataclasses.asdict(self)
        return {k: (v if not isinstance(v, float) or math.isfinite(v) else str(v)) for k, v in out.items()}


# "Within rounding": per tick, at most this many units in the last place (2^-52 relative) of the
# magnitude of the values that tick's arithmetic combines (`tick_scales`). Rounding in a
# tick's few dozen operations (an RK4 step, a disturbance's sum, a sine one ulp apart) stays
# well under it; a wrong command, a different disturbance or placement is orders beyond it.
ROUNDING_ULPS = 64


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


def scenario_with_law(run: RunLog) -> Scenario:
    """The log's scenario, its plug-in law imported as the run's robots imported it; a law not
    importable here is one line naming the law (and the version the run had) the log needs."""
    from world.scenario.file import ScenarioError

    try:
        return run.scenario(check_law=True)
    except ScenarioError as err:
        law = run.law()
        if law is None or not err.field.startswith("control."):
            raise
        version = f" ({law['distribution']} {law['version']})" if "version" in law else ""
        raise LogError(f"{run.path}: this log's robots ran the law {law['law']!r}{version}; "
                       f"resim needs it importable: {err.problem}") from None


def resimulate(run: RunLog, scenario: Scenario | None = None, *, quiet: bool = True) -> ResimResult:
    """Replay the logged commands into a fresh WorldSim; compare with the logged states (with a
    bar of the ticks on a terminal, unless `quiet`)."""
    from ..progress import bar

    sc = scenario or scenario_with_law(run)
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
    if first_diff is None:
        return ResimResult(last, max_pos, max_vel, first_diff, True, source, max_heading)
    check = _per_tick(run, sc, applied)
    verdict = "within_rounding" if check.beyond is None and math.isfinite(check.ulps) else "differs"
    return ResimResult(last, max_pos, max_vel, first_diff, False, source, max_heading, verdict, check.diff,
                       check.quantity, check.tick, check.robot, check.ulps, check.beyond)


def verdict_words(res: ResimResult) -> str:
    """`zenform resim`'s verdict in words (the module doc says what each means)."""
    if res.identical:
        return "reproduces bit for bit"
    units = {"position": "m", "velocity": "m/s", "heading": "rad"}
    where = (f"{res.rounding_diff:.3g} {units.get(res.rounding_quantity, '')} in {res.rounding_quantity}, robot "
             f"{res.rounding_robot} at tick {res.rounding_tick}: {res.rounding_ulps:.2g} ulps of that tick's magnitudes"
             if res.rounding_quantity else "none")
    if res.verdict == "within_rounding":
        return (f"equal within rounding, not bit for bit from tick {res.first_diff_tick} (tick by tick from the "
                f"logged states, the largest difference is {where}; the bound is {ROUNDING_ULPS})")
    return (f"differs from tick {res.first_diff_tick} (tick by tick from the logged states, beyond rounding from tick "
            f"{res.beyond_rounding_tick}; the largest difference is {where})")


def _top(a: np.ndarray) -> float:
    """The largest magnitude in `a` (0 for none)."""
    return float(np.max(np.abs(a))) if a.size else 0.0


@dataclass(frozen=True)
class Scales:
    """The magnitude of one tick's values, by kind: what rounding is relative to."""
    pos_m: float
    vel_mps: float
    heading_rad: float


def tick_scales(sc: Scenario, u: np.ndarray, pos: tuple[np.ndarray, ...], vel: tuple[np.ndarray, ...]) -> Scales:
    """The magnitudes a tick's arithmetic combines, largest over the robots: the positions and
    velocities before and after it (`pos`, `vel`), the input held (`u`: a unicycle's |v| + l|ω|, a
    double integrator's acceleration over the tick) and the disturbance's bound (|g| of every
    kind summed; as an acceleration over the tick for a double integrator). Velocities add
    up the input and the disturbance, which can cancel (a robot holding still against a
    wind): their rounding is relative to those terms, not to the velocity's own size."""
    model, dt = sc.robots.model, sc.dt_s
    g = disturbance_bound(sc.disturbances)
    if isinstance(model, UnicycleModel):
        s_u = _top(u[:, 0]) + model.offset_m * _top(u[:, 1])
    elif isinstance(model, DoubleIntegratorModel):
        s_u, g = dt * _top(u), dt * g
    else:
        s_u = _top(u)
    s_vel = sum(_top(v) for v in vel) + s_u + g
    s_pos = sum(_top(p) for p in pos) + dt * s_vel
    s_heading = 2.0 * math.pi + dt * _top(u[:, 1])
    return Scales(s_pos, s_vel, s_heading)


@dataclass
class _PerTick:
    """The per-tick check's largest difference (relative to its tick's scale) and where."""
    diff: float = 0.0
    quantity: str = ""
    tick: int | None = None
    robot: int | None = None
    ulps: float = 0.0
    beyond: int | None = None

    def see(self, quantity: str, tick: int, ours: np.ndarray | None, logged: np.ndarray | None, scale: float) -> None:
        """Take in one quantity's difference at one tick, `scale` its magnitude there."""
        if ours is None and logged is None:
            return
        if ours is None or logged is None or np.shape(ours) != np.shape(logged):
            d = np.array([math.inf])  # one side has it, the other not
        else:
            d = np.abs(np.asarray(ours, dtype=float) - np.asarray(logged, dtype=float))
            d = d.reshape(d.shape[0], -1).max(axis=1) if d.size else d
        if not d.size:
            return
        d[np.isnan(d)] = math.inf
        i = int(np.argmax(d))
        ulps = 0.0 if not d[i] else float(d[i]) / (2.0**-52 * scale) if scale > 0.0 else math.inf
        if ulps > ROUNDING_ULPS and self.beyond is None:
            self.beyond = tick
        if ulps > self.ulps:
            self.diff, self.quantity, self.tick, self.robot, self.ulps = float(d[i]), quantity, tick, i, ulps


def _per_tick(run: RunLog, sc: Scenario, applied: Applied) -> _PerTick:
    """Re-simulate each tick from the logged state before it (see the module doc)."""
    sim = WorldSim(sc, _resumed_at(run, sc))
    worst = _PerTick()
    last = run.states[-1].tick
    prev = None
    for state in run.states:
        if state.pos.shape != sim.pos.shape or state.vel.shape != sim.pos.shape:
            worst.see("position", state.tick, None, state.pos, 1.0)
            break
        # The bodies after the tick from the logged state before it (or the start), and the logged ones.
        before = (prev.pos,) if prev is not None else (state.pos,)
        pv = (prev.vel,) if prev is not None else ()
        s = tick_scales(sc, sim.u, (*before, state.pos), (*pv, state.vel))
        worst.see("position", state.tick, sim.pos, state.pos, s.pos_m)
        worst.see("heading", state.tick, sim.heading, state.heading, s.heading_rad)
        if sim.state.body_vel is not None:
            worst.see("velocity", state.tick, sim.state.body_vel, state.vel, s.vel_mps)
        sim.anchor(state.pos, state.vel, state.heading)

        def compare_then_apply(tick, _changed, state=state):
            if sim.state.body_vel is None:  # a velocity observed from the logged positions
                s = tick_scales(sc, sim.u, (state.pos,), (state.vel,))
                worst.see("velocity", tick.k, tick.vel, state.vel, s.vel_mps)
            if tick.k == last:
                return None
            return {rid: u for rid, u in applied.get(tick.k, {}).items() if 0 <= rid < sim.n}

        sim.step(state.tick, state.alive, compare_then_apply, present=state.present)
        prev = state
    return worst


def _heading_diff(ours: np.ndarray | None, logged: np.ndarray | None) -> float:
    """The largest heading difference, rad (0 for two models without one, inf if only one has it)."""
    if ours is None and logged is None:
        return 0.0
    if ours is None or logged is None or ours.shape != logged.shape:
        return float("inf")
    return float(np.max(np.abs(ours - logged))) if ours.size else 0.0


def _resumed_at(run: RunLog, sc: Scenario) -> ResumePoint | None:
    """A resumed world's log starts at the state it resumed from (see `world.model.resume_point`): rebuild that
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
