"""Where a crashed world's run picks up again: the last state its log holds.

The world is the run's one process that knows positions; when it dies mid-run, the
recorder still has every world state it published. `zenform world --resume LOG` reads
the last of them (from the file the recorder is still writing, or a closed one) (`zenform.logs.resume` does the reading and the checks) into a
`ResumePoint`, and the new world starts at that tick, with those positions, velocities,
goals and slot holders, so the robots, still running, carry on where they were.

What cannot be carried over bit for bit is said here, once:
- The random streams (sensing noise, fault draws): a generator's state is not in the
  log, so the resumed part draws from a new seeded segment of each stream,
  `Scenario.rng(stream, segment=tick)`: as reproducible, not the same numbers.
- The command each body held (`u`): the log has the body's velocity `u + g(r, t)`, so
  `u = v - g(r, t)`, exact up to rounding. It only matters for a robot that misses the
  resumed tick; every other one answers that tick's sensing with a fresh command.
  A unicycle's heading is in the log (`heading`), and its inputs (v, ω) follow from the
  velocity the same way, `M(θ)⁻¹ (v - g)`, up to rounding; the resumed tick itself observes
  the logged velocities as they are (`State.resumed_vel`), so its senses and state are the
  log's bytes. A double integrator's velocity is its logged
  `vel` (exact), but the acceleration it held is not in the world's state: the resumed
  world holds none (a = 0) for a robot that misses the resumed tick.
- Faults that `zenform chaos` added to the crashed world, and messages a link fault held
  in flight when it died: gone with it. The scenario's own faults are timed by sim time,
  which goes on from the resumed tick, so they carry on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol import Goal, WorldState
from world.scenario.specs import DoubleIntegratorModel, UnicycleModel

from . import dynamics
from .transition import Model, State


@dataclass(frozen=True)
class ResumePoint:
    """The last state a crashed world's log holds, and who held each slot then."""

    tick: int
    pos: np.ndarray  # (N, 2) m, the bodies at the start of `tick`
    vel: np.ndarray  # (N, 2) m/s, each body's velocity u + g(r, t) at `tick`
    alive: np.ndarray  # (N,) robots whose commands moved their bodies
    present: np.ndarray  # (N,) bodies on the plane
    goals: tuple[Goal, ...]  # each robot's last goal
    holders: dict[int, str] = field(default_factory=dict)  # slot -> the incarnation holding it
    log: str = ""  # the log it came from
    log_end_unix_ns: int = 0  # when the recorder received the log's last world state (wall clock)
    heading: np.ndarray | None = None  # (N,) rad, a unicycle's heading at `tick`

    @classmethod
    def of_state(cls, state: WorldState, goals: tuple[Goal, ...], **more) -> ResumePoint:
        """The point at a logged world state (absent `present` means every body alive is present)."""
        present = state.alive.copy() if state.present is None else state.present
        more.setdefault("heading", state.heading)
        return cls(state.tick, state.pos, state.vel, state.alive, present, goals, **more)

    @property
    def goal_seq(self) -> int:
        """The newest goal sequence number the robots hold."""
        return max((g.seq for g in self.goals), default=0)

    def state(self, model: Model) -> State:
        """The world's `State` at the resumed tick, for `model`'s scenario."""
        n = model.n
        for name in ("pos", "vel"):
            if getattr(self, name).shape != (n, 2):
                raise ValueError(f"resume point: {name} has shape {getattr(self, name).shape}, the scenario {n} robots")
        if len(self.goals) != n or self.alive.shape != (n,) or self.present.shape != (n,):
            raise ValueError(f"resume point: not {n} robots")
        t_s = self.tick / model.sc.tick_hz
        g = model.disturbance
        zero = np.zeros((n, 2))
        pos, alive, present = np.array(self.pos, dtype=float), np.array(self.alive, dtype=bool), \
            np.array(self.present, dtype=bool)
        robot = model.robot_model
        if isinstance(robot, DoubleIntegratorModel):
            return State(self.tick, pos, zero, alive, present, tuple(self.goals), self.goal_seq,
                         body_vel=np.array(self.vel, dtype=float))
        # u = v - g(r, t): what each body held (velocity() with u = 0 gives g alone).
        u = np.asarray(self.vel, dtype=float) - dynamics.velocity(self.pos, zero, t_s, g)
        if isinstance(robot, UnicycleModel):
            if self.heading is None or np.shape(self.heading) != (n,):
                raise ValueError("resume point: a unicycle's state without its heading")
            heading = np.array(self.heading, dtype=float)
            u = dynamics.saturate(robot, dynamics.unicycle_inputs(heading, u, robot.offset_m))
            return State(self.tick, pos, u, alive, present, tuple(self.goals), self.goal_seq, heading=heading,
                         resumed_vel=np.array(self.vel, dtype=float))
        return State(self.tick, pos, u, alive, present, tuple(self.goals), self.goal_seq)
