"""Gap consensus on a ring: a user's formation law for zenform, loaded as `law = "mylaw:make"`.

Each robot, in polar coordinates about the target (angle θ_i, radius ρ_i), drives its radius to
its goal R_i and its two gaps to their goals by a Laplacian consensus on the gap errors:

    ρ_i' = k_r (R_i - ρ_i)
    θ_i' = k ((g_next - a_next) - (g_prev - a_prev))

g_next is the CCW angle from me to my next neighbour, g_prev from my previous one to me, a_* their
goals (`goal.gap_next_rad`, `goal.gap_prev_rad`). On a ring of N robots the gap errors decay at
the Laplacian's rates 2k(1 - cos 2πm/N); the slowest is 2k(1 - cos 2π/N). A neighbour not
sensed (a drop, an occlusion) contributes nothing to that tick's command. The command is the
velocity ρ' e_r + ρ θ' e_θ, plus the target's broadcast velocity under feedforward "known".

It uses only what a robot senses (`sense.target`, `sense.next`, `sense.prev`,
`sense.target_vel`) and its own goal, as zenform's contract asks (docs/your-controller.md).
"""

from __future__ import annotations

import math
from typing import Any

from agents.plugin import FunctionLaw, positive_params

__all__ = ["make"]

_PARAMS = {"k": 1.0, "k_r": 1.0}
TWO_PI = 2.0 * math.pi


def _ccw(ax: float, ay: float, bx: float, by: float) -> float:
    """The CCW angle from a to b about the origin, in [0, 2π)."""
    return math.atan2(ax * by - ay * bx, ax * bx + ay * by) % TWO_PI


def make(params: dict[str, Any]) -> FunctionLaw:
    """The law with gains `k` (gap consensus, 1/s) and `k_r` (radius, 1/s), both > 0, default 1."""
    k, k_r = positive_params(params, _PARAMS)

    def step(sense, goal, state):
        x, y = -sense.target[0], -sense.target[1]  # me relative to the target
        rho = math.hypot(x, y)
        if rho <= goal.eps_rho_m:  # on the target: no direction to speak of
            return (0.0, 0.0), state
        omega = 0.0
        if sense.next is not None:
            omega += _ccw(x, y, x + sense.next[0], y + sense.next[1]) - goal.gap_next_rad
        if sense.prev is not None:
            omega -= _ccw(x + sense.prev[0], y + sense.prev[1], x, y) - goal.gap_prev_rad
        radial = k_r * (goal.radius_m - rho)
        er_x, er_y = x / rho, y / rho
        ux = radial * er_x - rho * k * omega * er_y
        uy = radial * er_y + rho * k * omega * er_x
        if goal.feedforward == "known" and sense.target_vel is not None:
            ux += sense.target_vel[0]
            uy += sense.target_vel[1]
        return (ux, uy), state

    return FunctionLaw(lambda: None, step)
