"""Where a crashed world's run picks up again: the last state its log holds.

The world is the run's one process that knows positions; when it dies mid-run, the
recorder still has every world state it published. `zenform world --resume LOG` reads
the last of them (`zenform.logs.resume` does the reading and the checks) into a
`ResumePoint`, and the new world starts at that tick, with those positions, velocities,
goals and slot holders, so the robots, still running, carry on where they were.

What cannot be carried over bit for bit is said here, once:
- The random streams (sensing noise, fault draws): a generator's state is not in the
  log, so the resumed part draws from a new seeded segment of each stream,
  `Scenario.rng(stream, segment=tick)`: as reproducible, not the same numbers.
- The command each body held (`u`): the log has the body's velocity `u + g(r, t)`, so
  `u = v - g(r, t)`, exact up to rounding. It only matters for a robot that misses the
  resumed tick; every other one answers that tick's sensing with a fresh command.
- Faults that `zenform chaos` added to the crashed world, and messages a link fault held
  in flight when it died: gone with it. The scenario's own faults are timed by sim time,
  which goes on from the resumed tick, so they carry on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol import Goal, WorldState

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
    log_end_unix_ns: int = 0  # when the recorder received the log's last message (wall clock)

    @classmethod
    def of_state(cls, state: WorldState, goals: tuple[Goal, ...], **more) -> ResumePoint:
        """The point at a logged world state (absent `present` means every body alive is present)."""
        present = state.alive.copy() if state.present is None else state.present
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
        # u = v - g(r, t): what each body held (velocity() with u = 0 gives g alone).
        u = np.asarray(self.vel, dtype=float) - dynamics.velocity(self.pos, zero, t_s, g)
        return State(self.tick, np.array(self.pos, dtype=float), u, np.array(self.alive, dtype=bool),
                     np.array(self.present, dtype=bool), tuple(self.goals), self.goal_seq)
