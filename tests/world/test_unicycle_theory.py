"""What docs/theory.md says a unicycle's heading does, in the real world (world.model.sim.reference_run:
the world's arcs and each robot's near-identity map): free, it turns to the direction of motion as
tan(psi/2) = tan(psi0/2) e^{-s/l}, settles arcsin(l/R) behind the tangent on a turning circle, and
stops where it is when the robot stops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from world.model.sim import WorldSim, reference_run
from world.scenario.file import parse_scenario


def _scenario(xy, duration_s: float, *, radius: float, offset: float, omega0: float = 0.0, k_w: float = 0.0):
    return parse_scenario({
        "name": "uni-theory", "seed": 2, "duration_s": duration_s, "tick_hz": 100.0, "mode": "lockstep",
        "robots": {"count": len(xy), "initial": {"kind": "points", "xy": xy}, "model": "unicycle",
                   "offset_m": offset, "max_speed_mps": 1000.0, "max_turn_rate_rad_s": 1000.0},
        "formation": {"kind": "uniform", "radius_m": radius},
        "control": {"k_r": 1.0, "k_theta": 1.0, "k_w": k_w, "omega0": omega0, "feedforward": "known"},
        "target": {"kind": "static", "position_m": [0.0, 0.0]},
    })


def _wrap(x):
    return np.angle(np.exp(1j * np.asarray(x)))


@pytest.mark.parametrize("start", [(30.0, 0.0), (-12.0, 25.0)])
def test_moving_straight_the_misalignment_shrinks_by_e_per_offset_length(start):
    """One robot (no neighbour; k_w = 1 damps its free angle) from rest, beyond its radius, moves
    straight at the target's circle. Its heading's misalignment psi with that direction follows
    tan(psi/2) = tan(psi0/2) e^{-s/l}, s the offset point's path, to 0.02 rad (the world's arcs turn
    each tick's step by omega dt/2: the path is straight to 0.01 rad). At rest, the heading stays."""
    offset = 2.0

    def run(seconds: float):
        return reference_run(_scenario([list(start)], seconds, radius=10.0, offset=offset, k_w=1.0))[1]

    p0 = np.array(start)
    phi = math.atan2(-p0[1], -p0[0])  # u points at the target
    psi0 = _wrap(phi - WorldSim(_scenario([list(start)], 1.0, radius=10.0, offset=offset)).heading[0])
    assert abs(psi0) > 1.0  # the seeded heading is well off the direction of motion
    for seconds in (0.5, 1.0, 2.0, 4.0):
        sim = run(seconds)
        s = float(np.hypot(*(sim.pos[0] - p0)))
        want = 2 * math.atan(math.tan(psi0 / 2) * math.exp(-s / offset))
        assert _wrap(phi - sim.heading[0]) == pytest.approx(want, abs=0.02)
    stopped, later = run(20.0), run(30.0)
    assert np.hypot(*stopped.u[0]) < 1e-5  # v and omega
    assert later.heading[0] == pytest.approx(stopped.heading[0], abs=1e-8)
    assert abs(_wrap(phi - later.heading[0])) < 0.01  # frozen along its last motion


def test_on_a_turning_circle_the_heading_settles_arcsin_l_over_r_behind_the_tangent():
    """Four robots on their circle (R = 20 m) turning at omega0 = 0.5 rad/s: each heading settles
    where sin(psi) = l/R, tilted outwards from the tangent, the axle on the circle of radius
    sqrt(R^2 - l^2)."""
    n, radius, offset = 4, 20.0, 1.0
    ang = np.arange(n) * 2 * math.pi / n
    xy = [[radius * math.cos(a), radius * math.sin(a)] for a in ang]
    _, sim = reference_run(_scenario(xy, 30.0, radius=radius, offset=offset, omega0=0.5, k_w=1.0))
    bearing = np.arctan2(sim.pos[:, 1], sim.pos[:, 0])
    tangent = bearing + math.pi / 2  # CCW motion
    psi = _wrap(tangent - sim.heading)
    np.testing.assert_allclose(psi, math.asin(offset / radius), atol=2e-3)
    axle = sim.pos - offset * np.stack([np.cos(sim.heading), np.sin(sim.heading)], axis=1)
    np.testing.assert_allclose(np.hypot(*axle.T), math.sqrt(radius**2 - offset**2), atol=0.01)
