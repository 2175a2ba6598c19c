"""A second law, shipped as a plug-in: cyclic pursuit with a rotation, about the target.

Marshall, Broucke & Francis (IEEE TAC 2004, "Formations of vehicles in cyclic pursuit")
make each vehicle pursue the next, its pursuit direction rotated: z_i' = k R(α)(z_{i+1} - z_i),
a circulant system whose eigenvalues give the formations and their rates. This law adapts
it to zenform's sensing (each robot senses its ring neighbour's and the target's relative
positions, and knows only its own goal): robot i pursues where it would be if the next
robot were in its slot, the next robot's position turned back by the goal gap a*_i about
the target, and is pulled to its goal radius R_i:

    x_i = p_i - p_target                      (the sense: -target, and next = x_{i+1} - x_i)
    u_i = k (e^{-j a*_i} x_{i+1} - x_i) + k_r (R_i - |x_i|) x_i/|x_i| + v_target

(complex notation, e^{-j a} a rotation by -a; v_target only under feedforward "known" with a
broadcast target velocity). With R_i = R for all (uniform circles, any spacings of one
radius) the formation {x_i = R e^{j(φ + θ_i)}} is an equilibrium for any φ, and about it,
in each robot's radial/tangential frame, the tangential offsets b and radial offsets a obey

    b' = k (S - I) b,    a' = (k (S - I) - k_r I) a,    S the cyclic shift,

circulant: eigenvalues k (e^{2πjm/N} - 1) and those minus k_r, m = 0..N-1. m = 0 of b is the
formation's free rotation; all others decay. Predictions (docs/your-controller.md):

- spacing errors decay at σ = k (1 - cos(2π/N)), oscillating at k sin(2π/N) rad/s;
- the radius converges at k_r (the m = 0 radial mode);
- the equilibrium is the goal's polygon itself: radius R, gaps a*_i, whatever the start.

Parameters (`[control.params]`): `k` (pursuit gain, 1/s, > 0, default 1), `k_r` (radial
gain, 1/s, > 0, default 1). A robot that does not sense its next neighbour keeps only the
radial term; on the target (|x_i| = 0) it has no radial direction and holds still there.
"""

from __future__ import annotations

import math
from typing import Any

from protocol.messages import Goal, Sense

from .plugin import FunctionLaw, positive_params

__all__ = ["make", "predicted_rates"]

Vec2 = tuple[float, float]
_PARAMS = {"k": 1.0, "k_r": 1.0}


def predicted_rates(n: int, k: float, k_r: float) -> dict[str, float]:
    """The closed-form rates of the linearised law for N robots on one radius (module docstring)."""
    return {"spacing_decay_per_s": k * (1.0 - math.cos(2.0 * math.pi / n)),
            "spacing_oscillation_rad_s": k * math.sin(2.0 * math.pi / n), "radius_decay_per_s": k_r}


def make(params: dict[str, Any]) -> FunctionLaw:
    """The law with gains from `params` (ValueError naming a bad one)."""
    k, k_r = positive_params(params, _PARAMS)

    def step(sense: Sense, goal: Goal, state: None) -> tuple[Vec2, None]:
        tx, ty = sense.target[0], sense.target[1]
        x, y = -tx, -ty  # me relative to the target
        rho = math.hypot(x, y)
        ux = uy = 0.0
        if sense.next is not None:
            nx, ny = x + sense.next[0], y + sense.next[1]  # the next robot relative to the target
            c, s = math.cos(goal.gap_next_rad), math.sin(goal.gap_next_rad)
            # e^{-j a} x_{i+1}: where I would be if it were in its slot, a* ahead of me
            ux += k * ((c * nx + s * ny) - x)
            uy += k * ((-s * nx + c * ny) - y)
        if rho > goal.eps_rho_m:
            pull = k_r * (goal.radius_m - rho) / rho
            ux += pull * x
            uy += pull * y
        if goal.feedforward == "known" and sense.target_vel is not None:
            ux += sense.target_vel[0]
            uy += sense.target_vel[1]
        return (ux, uy), None

    return FunctionLaw(lambda: None, step)
