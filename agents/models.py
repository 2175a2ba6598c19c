"""Robot models other than points, robot side: the law's velocity into the body's input.

The law (`agents.law.step`) commands a velocity u of the robot's reference point, the
point it senses from and is sensed at. Each model turns u into what its actuators take,
within their limits, and tells the law what was really applied (`law.applied`, the
anti-windup of the law's speed limit), so v* stays consistent:

- unicycle, reference point l ahead of the axle: (v, ω) = (cos θ ux + sin θ uy,
  (-sin θ ux + cos θ uy)/l), |v| and |ω| clipped at the limits; the reference point then
  moves at M(θ)(v, ω) = (v cos θ - l ω sin θ, v sin θ + l ω cos θ) (= u when nothing
  clipped: the offset point is a single integrator, the standard near-identity map).
- double integrator: a = k_v (u - v), v its own velocity, scaled down to |a| <= a_max (the
  direction kept); what it achieves within one loop time constant is v + a/k_v (= u
  when unsaturated).

`controller(goal)` is the step a robot calls per sense: `law.step` itself for a point. A
plug-in law (`agents.plugin`, named by the goal) goes through the same models: its command is
the reference point's velocity too, and its optional `applied(state, u_applied)` is told what
was applied (without one, its state is kept as it left it). Pure functions, plain floats, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from protocol.messages import Goal, Sense

from . import law
from .law import LawState, Vec2

__all__ = ["Controller", "controller", "double_integrator_input", "double_integrator_step", "unicycle_input",
           "unicycle_step"]

Controller = Callable[[Sense, Goal, Any], tuple[Vec2, Any]]  # the state: LawState for the paper's law

# Pulls a scaled acceleration a few ulps inside the limit, so the world's own saturation
# (|a| > a_max scales it) leaves it unchanged, bit for bit.
_SHRINK = 1.0 - 2.0**-50
_ZERO: Vec2 = (0.0, 0.0)


def unicycle_input(u: Vec2, heading: float, offset_m: float, max_speed_mps: float,
                   max_turn_rate_rad_s: float) -> tuple[Vec2, Vec2]:
    """((v, ω), the reference point's velocity they give): the near-identity map, saturated."""
    c, s = math.cos(heading), math.sin(heading)
    v = c * u[0] + s * u[1]
    w = (c * u[1] - s * u[0]) / offset_m
    v_sat = min(max(v, -max_speed_mps), max_speed_mps)
    w_sat = min(max(w, -max_turn_rate_rad_s), max_turn_rate_rad_s)
    if v_sat == v and w_sat == w:
        return (v, w), u
    lw = offset_m * w_sat
    return (v_sat, w_sat), (v_sat * c - lw * s, v_sat * s + lw * c)


def double_integrator_input(u: Vec2, vel: Vec2, inner_gain_per_s: float, max_accel_mps2: float) -> tuple[Vec2, Vec2]:
    """(a, the velocity it reaches within one loop time constant): a = k_v (u - v), saturated."""
    k = inner_gain_per_s
    ax, ay = k * (u[0] - vel[0]), k * (u[1] - vel[1])
    norm = math.hypot(ax, ay)
    if norm <= max_accel_mps2:
        return (ax, ay), u
    scale = max_accel_mps2 / norm * _SHRINK
    ax, ay = ax * scale, ay * scale
    return (ax, ay), (vel[0] + ax / k, vel[1] + ay / k)


def unicycle_step(sense: Sense, goal: Goal, state: LawState) -> tuple[Vec2, LawState]:
    """`law.step`, then its velocity as a unicycle's (v, ω); no heading sensed: stand still."""
    u, state = law.step(sense, goal, state)
    if sense.heading is None:
        return _ZERO, state
    cmd, done = unicycle_input(u, sense.heading, goal.offset_m, goal.model_max_speed_mps, goal.max_turn_rate_rad_s)
    return cmd, (state if done is u else law.applied(state, done))


def double_integrator_step(sense: Sense, goal: Goal, state: LawState) -> tuple[Vec2, LawState]:
    """`law.step`, then its velocity tracked by the inner loop; no velocity sensed: no acceleration."""
    u, state = law.step(sense, goal, state)
    if sense.vel is None:
        return _ZERO, state
    cmd, done = double_integrator_input(u, sense.vel, goal.inner_gain_per_s, goal.max_accel_mps2)
    return cmd, (state if done is u else law.applied(state, done))


def _plugin_controller(goal: Goal) -> Controller:
    """A plug-in law's step through the goal's robot model."""
    from .plugin import load_for_goal

    made = load_for_goal(goal)
    law_step = made.step
    applied = getattr(made, "applied", None)
    if goal.model == "point":
        return law_step

    def told(state: Any, u: Vec2, done: Vec2) -> Any:
        return state if done is u or applied is None else applied(state, done)

    if goal.model == "unicycle":
        def unicycle(sense: Sense, goal: Goal, state: Any) -> tuple[Vec2, Any]:
            u, state = law_step(sense, goal, state)
            if sense.heading is None:
                return _ZERO, state
            cmd, done = unicycle_input(u, sense.heading, goal.offset_m, goal.model_max_speed_mps,
                                       goal.max_turn_rate_rad_s)
            return cmd, told(state, u, done)
        return unicycle

    def double_integrator(sense: Sense, goal: Goal, state: Any) -> tuple[Vec2, Any]:
        u, state = law_step(sense, goal, state)
        if sense.vel is None:
            return _ZERO, state
        cmd, done = double_integrator_input(u, sense.vel, goal.inner_gain_per_s, goal.max_accel_mps2)
        return cmd, told(state, u, done)
    return double_integrator


def controller(goal: Goal) -> Controller:
    """The step for the goal's law and robot model: `law.step` itself for a point and the paper's law."""
    if goal.law:
        return _plugin_controller(goal)
    if goal.model == "unicycle":
        return unicycle_step
    if goal.model == "double_integrator":
        return double_integrator_step
    return law.step
