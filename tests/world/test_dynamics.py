"""Target motion, disturbance fields and the RK4 step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from world.model.dynamics import Disturbance, build_disturbance, step, velocity
from world.scenario.specs import (
    CircleTarget,
    ConstantVelocityTarget,
    RandomDisturbance,
    SinusoidDisturbance,
    StaticTarget,
    VortexDisturbance,
    WaypointsTarget,
    WindDisturbance,
)
from world.scenario.target import target_state


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# --- target ----------------------------------------------------------------------------------


def test_static_target() -> None:
    pos, vel = target_state(StaticTarget((3.0, -4.0)), 12.0)
    assert np.array_equal(pos, [3.0, -4.0]) and np.array_equal(vel, [0.0, 0.0])


def test_constant_velocity_target() -> None:
    spec = ConstantVelocityTarget(velocity_mps=(2.0, 1.0), position_m=(1.0, 1.0))
    pos, vel = target_state(spec, 2.5)
    assert np.allclose(pos, [6.0, 3.5]) and np.array_equal(vel, [2.0, 1.0])


def test_circle_target() -> None:
    spec = CircleTarget(radius_m=20.0, rate_rad_s=0.1, position_m=(5.0, 0.0))
    pos0, vel0 = target_state(spec, 0.0)
    assert np.allclose(pos0, [25.0, 0.0]) and np.allclose(vel0, [0.0, 2.0])
    t, h = 7.3, 1e-6
    pos, vel = target_state(spec, t)
    assert np.allclose(pos, [5 + 20 * math.cos(0.73), 20 * math.sin(0.73)])
    numeric = (target_state(spec, t + h)[0] - target_state(spec, t - h)[0]) / (2 * h)
    assert np.allclose(vel, numeric, atol=1e-6)


def test_waypoints_target() -> None:
    spec = WaypointsTarget(xy=((0.0, 0.0), (10.0, 0.0), (10.0, 10.0)), speed_mps=2.0)
    assert np.allclose(target_state(spec, 0.0)[0], [0, 0])
    pos, vel = target_state(spec, 2.5)
    assert np.allclose(pos, [5, 0]) and np.allclose(vel, [2, 0])
    pos, vel = target_state(spec, 7.5)
    assert np.allclose(pos, [10, 5]) and np.allclose(vel, [0, 2])
    pos, vel = target_state(spec, 100.0)  # stops at the last point
    assert np.allclose(pos, [10, 10]) and np.allclose(vel, [0, 0])


def test_waypoints_loop_and_degenerate_paths() -> None:
    loop = WaypointsTarget(xy=((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), speed_mps=1.0, loop=True)
    assert np.allclose(target_state(loop, 35.0)[0], [0, 5])  # on the closing leg
    pos, vel = target_state(loop, 35.0 + 40.0)  # period 40 s
    assert np.allclose(pos, [0, 5]) and np.allclose(vel, [0, -1])
    repeated = WaypointsTarget(xy=((0.0, 0.0), (0.0, 0.0), (4.0, 0.0)), speed_mps=1.0)
    pos, vel = target_state(repeated, 1.0)
    assert np.allclose(pos, [1, 0]) and np.allclose(vel, [1, 0])
    single = WaypointsTarget(xy=((3.0, 3.0),), speed_mps=1.0, loop=True)
    pos, vel = target_state(single, 5.0)
    assert np.allclose(pos, [3, 3]) and np.allclose(vel, [0, 0])


# --- disturbances ------------------------------------------------------------------------------


def test_no_disturbance_is_zero() -> None:
    g = build_disturbance((), 5, rng())
    assert g.empty and not g.position_dependent
    assert np.array_equal(g(np.ones((5, 2)), 1.0), np.zeros((5, 2)))


def test_wind_is_constant_and_adds_up() -> None:
    g = build_disturbance((WindDisturbance((1.0, 2.0)), WindDisturbance((0.5, -1.0))), 3, rng())
    assert np.allclose(g(np.zeros((3, 2)), 0.0), [[1.5, 1.0]] * 3)
    assert np.allclose(g(np.full((3, 2), 99.0), 50.0), [[1.5, 1.0]] * 3)


def test_sinusoid_has_constant_magnitude_and_seeded_phases() -> None:
    spec = SinusoidDisturbance(amplitude_mps=0.5, frequency_hz=0.2)
    g = build_disturbance((spec,), 20, rng(1))
    pos = np.zeros((20, 2))
    for t in (0.0, 1.3, 4.0):
        assert np.allclose(np.linalg.norm(g(pos, t), axis=1), 0.5)
    g0 = g(pos, 0.0)
    # Period 5 s, and the phases differ between robots.
    assert np.allclose(g(pos, 5.0), g0)
    assert np.ptp(np.arctan2(g0[:, 1], g0[:, 0])) > 1.0
    phase = np.arctan2(g0[:, 1], g0[:, 0])
    t = 0.7
    expected = 0.5 * np.stack([np.cos(2 * math.pi * 0.2 * t + phase), np.sin(2 * math.pi * 0.2 * t + phase)], 1)
    assert np.allclose(g(pos, t), expected)


def test_random_disturbance_never_exceeds_its_amplitude() -> None:
    specs = (RandomDisturbance(amplitude_mps=0.8, max_frequency_hz=2.0),)
    g = build_disturbance(specs, 200, rng(5))
    pos = np.zeros((200, 2))
    mags = np.array([np.linalg.norm(g(pos, t), axis=1) for t in np.linspace(0.0, 60.0, 1201)])
    assert mags.max() <= 0.8 + 1e-12
    assert mags.max() > 0.5  # bounded, not trivially small
    assert mags.mean() > 0.1
    assert np.ptp(g(pos, 3.0), axis=0).min() > 0.1  # robots feel different gusts


def test_random_disturbance_is_deterministic_from_the_seed() -> None:
    specs = (RandomDisturbance(amplitude_mps=1.0), SinusoidDisturbance(amplitude_mps=0.3))
    pos = np.zeros((10, 2))
    a = build_disturbance(specs, 10, rng(7))(pos, 3.3)
    b = build_disturbance(specs, 10, rng(7))(pos, 3.3)
    c = build_disturbance(specs, 10, rng(8))(pos, 3.3)
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_random_disturbance_is_smooth_and_slow() -> None:
    g = build_disturbance((RandomDisturbance(amplitude_mps=1.0, max_frequency_hz=0.5),), 50, rng(2))
    pos = np.zeros((50, 2))
    dt = 1e-3
    rate = np.abs(g(pos, 10.0 + dt) - g(pos, 10.0)) / dt
    # |g'| <= 2π f_max A per axis (A/√2 per axis in fact)
    assert rate.max() <= 2 * math.pi * 0.5 * 1.0


def test_vortex_field() -> None:
    spec = VortexDisturbance(strength_mps=2.0, core_radius_m=10.0, centre_m=(5.0, 5.0))
    g = build_disturbance((spec,), 5, rng())
    assert g.position_dependent
    rel = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [-30.0, 0.0], [3.0, 4.0]])
    v = g(rel + [5.0, 5.0], 0.0)
    assert np.allclose(v[0], 0.0)  # calm at the centre
    assert np.allclose(np.einsum("ij,ij->i", v, rel), 0.0)  # purely tangential
    assert np.allclose(v[1], [0.0, 2.0]) and np.allclose(v[2], [-2.0, 0.0])  # peak at the core, CCW
    d = np.hypot(rel[:, 0], rel[:, 1]) / 10.0
    assert np.allclose(np.linalg.norm(v, axis=1), 2.0 * 2 * d / (1 + d * d))
    cw = build_disturbance((VortexDisturbance(-2.0, 10.0, (5.0, 5.0)),), 5, rng())
    assert np.allclose(cw(rel + [5.0, 5.0], 0.0), -v)


def test_disturbance_checks_the_robot_count() -> None:
    g = Disturbance((WindDisturbance((1.0, 0.0)),), 3, rng())
    with pytest.raises(ValueError):
        g(np.zeros((4, 2)), 0.0)


# --- integration -------------------------------------------------------------------------------


def test_step_without_disturbance_is_exact() -> None:
    pos = rng(1).normal(size=(30, 2)) * 100
    u = rng(2).normal(size=(30, 2))
    assert np.array_equal(step(pos, u, 1.0, 0.01), pos + u * 0.01)
    assert np.array_equal(step(pos, u, 1.0, 0.01, build_disturbance((), 30, rng())), pos + u * 0.01)


def test_step_with_wind_is_exact() -> None:
    pos, u = np.zeros((4, 2)), np.ones((4, 2))
    g = build_disturbance((WindDisturbance((0.5, -1.0)),), 4, rng())
    assert np.allclose(step(pos, u, 0.0, 0.1, g), [[0.15, 0.0]] * 4, atol=1e-15)


def test_rk4_on_a_linear_field() -> None:
    """r' = u - r has r(dt) = u + (r0 - u) e^{-dt}; RK4's local error is O(dt^5)."""
    pos = rng(3).normal(size=(8, 2)) * 10
    u = rng(4).normal(size=(8, 2))
    dt = 0.01
    exact = u + (pos - u) * math.exp(-dt)
    assert np.allclose(step(pos, u, 0.0, dt, lambda p, t: -p), exact, atol=1e-10, rtol=0)


def test_time_only_shortcut_matches_full_rk4() -> None:
    g = build_disturbance((SinusoidDisturbance(0.5, 0.2), RandomDisturbance(1.0)), 6, rng(9))
    assert not g.position_dependent
    pos, u = rng(1).normal(size=(6, 2)), rng(2).normal(size=(6, 2))
    full = step(pos, u, 2.0, 0.05, lambda p, t: g(p, t))  # a plain callable: the general path
    assert np.allclose(step(pos, u, 2.0, 0.05, g), full, atol=1e-15, rtol=0)
    # And it integrates the sinusoid accurately over a tick.
    one = build_disturbance((SinusoidDisturbance(0.5, 0.2),), 1, rng(9))
    phase = math.atan2(*one(np.zeros((1, 2)), 0.0)[0][::-1])
    w, t0, dt = 2 * math.pi * 0.2, 2.0, 0.05
    exact = 0.5 / w * np.array([math.sin(w * (t0 + dt) + phase) - math.sin(w * t0 + phase),
                                -math.cos(w * (t0 + dt) + phase) + math.cos(w * t0 + phase)])
    assert np.allclose(step(np.zeros((1, 2)), np.zeros((1, 2)), t0, dt, one)[0], exact, atol=1e-12)


def test_velocity_is_a_fresh_array() -> None:
    u = np.ones((3, 2))
    v = velocity(np.zeros((3, 2)), u, 0.0)
    v[0] = 5.0
    assert np.array_equal(u, np.ones((3, 2)))
    g = build_disturbance((WindDisturbance((1.0, 0.0)),), 3, rng())
    assert np.allclose(velocity(np.zeros((3, 2)), u, 0.0, g), [[2.0, 1.0]] * 3)
