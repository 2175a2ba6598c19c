"""The law with one, two and three robots (issue 17: swarms of every size).

N = 1: no neighbour is sensed, the spacing term drops and the radial law runs alone.
N = 2: each robot's next and previous neighbour are the same robot, sensed on both sides;
alpha+ + alpha- = 2π and the paper's Δα is exactly alpha+ - a*_i, whatever the split of
the turn between the pair. N = 3: the smallest true ring. Each size is checked against
docs/theory.md's closed forms (continuous law) and for convergence (the 100 Hz robot loop),
with the world's neighbour rule: none for one robot, the other one on both sides for two.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.law import frame, initial_state, rates, step
from protocol.messages import Goal, Sense

from .test_law import (
    TICK_NS,
    angular_push,
    continuous_run,
    linear_gap_errors,
    make_goals,
    polar,
    radial_closed_form,
    ring_angles,
)

TWO_PI = 2.0 * math.pi
DT_S = TICK_NS * 1e-9

sizes = st.sampled_from([1, 2, 3])
angles = st.floats(-math.pi, math.pi)


def lone_continuous_run(p0: tuple[float, float], goal: Goal, t_end_s: float = 10.0,
                        dt_s: float = 0.01) -> np.ndarray:
    """One robot, the continuous law (no neighbour: None on both sides), RK4 on (r, v*); static target."""
    def derivative(x: np.ndarray) -> np.ndarray:
        p = (float(x[0]), float(x[1]))
        rho, (erx, ery) = frame(p, None, None, goal)
        swirl = goal.omega0_rad_s * rho
        u = (swirl * -ery + float(x[2]), swirl * erx + float(x[3]))
        _, vdot = rates(p, u, None, None, None, None, goal, (float(x[2]), float(x[3])), (0.0, 0.0))
        return np.array([u[0], u[1], vdot[0], vdot[1]])

    rho0, (erx, ery) = frame(p0, None, None, goal)
    x = np.array([p0[0], p0[1], goal.omega0_rad_s * rho0 * ery, -goal.omega0_rad_s * rho0 * erx])  # v(0) = 0
    out = [x[:2].copy()]
    for _ in range(int(round(t_end_s / dt_s))):
        k1 = derivative(x)
        k2 = derivative(x + 0.5 * dt_s * k1)
        k3 = derivative(x + 0.5 * dt_s * k2)
        k4 = derivative(x + dt_s * k3)
        x = x + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out.append(x[:2].copy())
    return np.array(out)


def robot_loop(pos0: np.ndarray, goals: Sequence[Goal], ticks: int, target_vel: tuple[float, float] = (0.0, 0.0),
               noise_m: float = 0.0, seed: int = 0) -> np.ndarray:
    """The robots' 100 Hz loop without the bus, with the world's neighbours: none for one robot,
    the other one on both sides for two, i +- 1 otherwise. With `noise_m`, each neighbour view
    gets its own Gaussian position noise, as the world's sensing adds it (the one partner of
    N = 2 is then seen at two slightly different places). Returns positions relative to the
    target, (ticks + 1, N, 2)."""
    n = len(goals)
    rng = np.random.default_rng(seed)
    pos = [(float(x), float(y)) for x, y in pos0]
    vel = [target_vel] * n
    cx = cy = 0.0
    states = [initial_state()] * n
    rel = np.empty((ticks + 1, n, 2))
    rel[0] = pos0

    def view(i: int, j: int) -> tuple[float, float, float, float]:
        ex, ey = rng.normal(0.0, noise_m, 2) if noise_m else (0.0, 0.0)
        return (pos[j][0] - pos[i][0] + ex, pos[j][1] - pos[i][1] + ey, vel[j][0] - vel[i][0], vel[j][1] - vel[i][1])

    for k in range(ticks):
        cmds = []
        for i in range(n):
            (x, y), (vx, vy) = pos[i], vel[i]
            nxt = view(i, (i + 1) % n) if n > 1 else None
            prv = view(i, (i - 1) % n) if n > 1 else None
            sense = Sense(tick=k, t_ns=k * TICK_NS, target=(cx - x, cy - y, target_vel[0] - vx, target_vel[1] - vy),
                          next=nxt, prev=prv, target_vel=target_vel)
            u, states[i] = step(sense, goals[i], states[i])
            cmds.append(u)
        vel = cmds
        pos = [(x + DT_S * vx, y + DT_S * vy) for (x, y), (vx, vy) in zip(pos, vel, strict=True)]
        cx, cy = cx + DT_S * target_vel[0], cy + DT_S * target_vel[1]
        rel[k + 1] = np.array(pos) - (cx, cy)
    return rel


def start(n: int, phi0: float, spread: Sequence[float], radii: Sequence[float]) -> np.ndarray:
    """n robots labelled CCW: robot i at phi0 + spread[0] + ... + spread[i-1], at radii[i]."""
    theta = phi0 + np.concatenate([[0.0], np.cumsum(spread[: n - 1])])
    return np.array(radii[:n])[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])


def split_gaps(n: int, weights: Sequence[float]) -> np.ndarray:
    """n goal gaps a*_i > 0 summing to 2π, in the proportions of `weights`."""
    w = np.array(weights[:n], dtype=float)
    return TWO_PI * w / w.sum()


# ---------------------------------------------------------------- the continuous law at N = 1, 2, 3


@settings(max_examples=12, deadline=None, derandomize=True)
@given(n=sizes, phi0=angles, spread=st.lists(st.floats(0.3, 2.5), min_size=2, max_size=2),
       radii0=st.lists(st.floats(15.0, 180.0), min_size=3, max_size=3),
       goal_radii=st.lists(st.floats(20.0, 150.0), min_size=3, max_size=3),
       weights=st.lists(st.floats(0.3, 1.0), min_size=3, max_size=3),
       k_r=st.floats(0.7, 2.5), k_w=st.sampled_from([0.0, 0.5, 1.0]))
def test_continuous_law_at_small_sizes_matches_the_closed_forms(
        n: int, phi0: float, spread: list[float], radii0: list[float], goal_radii: list[float],
        weights: list[float], k_r: float, k_w: float) -> None:
    radii, gaps = np.array(goal_radii[:n]), split_gaps(n, weights)
    goals = make_goals(radii, gaps, k_r=k_r, k_theta=1.0, k_w=k_w)
    pos0 = start(n, phi0, spread, radii0)
    if n == 1:
        rel = lone_continuous_run((float(pos0[0, 0]), float(pos0[0, 1])), goals[0])[:, None, :]
    else:
        assert float(ring_angles(pos0).sum()) == pytest.approx(TWO_PI, abs=1e-9)  # a CCW-labelled start
        rel = continuous_run(pos0, goals)["rel"]
    t = np.arange(rel.shape[0]) * 0.01
    rho = np.hypot(rel[..., 0], rel[..., 1])
    radial_err = float(np.abs(rho - radial_closed_form(t, rho[0], np.zeros(n), radii, k_r)).max())
    assert radial_err <= 1e-6
    if n == 1:
        # No neighbour: no spacing term. At rest with omega0 = 0, k_w (omega0 - omega) = 0 too:
        # the robot moves only along its ray.
        phi = np.arctan2(rel[:, 0, 1], rel[:, 0, 0])
        assert float(np.abs(phi - phi[0]).max()) <= 1e-9
        return
    e = np.array([ring_angles(r) for r in rel]) - gaps
    oracle = linear_gap_errors(e[0], np.zeros(n), gaps, 1.0, k_w, len(rel) - 1)
    assert float(np.abs(e - oracle).max()) <= 1e-6


# ---------------------------------------------------------------- N = 2: one gap, split between the pair


@settings(max_examples=200, deadline=None, derandomize=True)
@given(theta=angles, x=st.floats(0.01, TWO_PI - 0.01), a0=st.floats(0.05, TWO_PI - 0.05),
       rho_me=st.floats(5.0, 200.0), rho_other=st.floats(5.0, 200.0),
       wobble=st.sampled_from([0.0]) | st.floats(-1e-3, 1e-3), k_theta=st.floats(0.5, 2.0))
def test_with_two_robots_the_spacing_term_is_the_one_gap(theta: float, x: float, a0: float, rho_me: float,
                                                        rho_other: float, wobble: float, k_theta: float) -> None:
    """Robot 0 sees robot 1 as next and prev; its goal gaps are a0 (to it) and 2π - a0 (back).

    dA = (a1 (alpha+ - a0) - a0 (alpha- - a1)) / 2π with alpha- = 2π - alpha+ is alpha+ - a0:
    whatever the split. The prev view may be off by `wobble` rad (another noise draw): then
    alpha+ + alpha- is 2π + wobble, which is no wrap, and dA moves by a0·wobble/2π at most,
    never by a turn.
    """
    goal = Goal(seq=0, t_ns=0, radius_m=100.0, gap_next_rad=a0, gap_prev_rad=TWO_PI - a0, k_theta=k_theta)
    me = polar(rho_me, theta)
    other = polar(rho_other, theta + x)
    other_seen_behind = polar(rho_other, theta + x - wobble)
    dp_next = (other[0] - me[0], other[1] - me[1])
    dp_prev = (other_seen_behind[0] - me[0], other_seen_behind[1] - me[1])
    push = angular_push(me, dp_next, dp_prev, goal)
    expected = rho_me * k_theta**2 * (x - a0)
    assert abs(push - expected) <= rho_me * k_theta**2 * (abs(wobble) + 1e-9)


@settings(max_examples=10, deadline=None, derandomize=True)
@given(phi0=angles, gap0=st.floats(0.05, TWO_PI - 0.05), radii0=st.lists(st.floats(15.0, 180.0), min_size=2, max_size=2),
       radius=st.floats(30.0, 150.0), k=st.floats(0.8, 2.0), k_w=st.sampled_from([0.0, 0.5]),
       noise_m=st.sampled_from([0.0, 0.3]), seed=st.integers(0, 2**16))
def test_two_robots_end_diametrically_opposed_on_a_uniform_circle(
        phi0: float, gap0: float, radii0: list[float], radius: float, k: float, k_w: float,
        noise_m: float, seed: int) -> None:
    goals = make_goals([radius, radius], [math.pi, math.pi], k_r=k, k_theta=k, k_w=k_w)
    rel = robot_loop(start(2, phi0, [gap0], radii0), goals, ticks=3000, noise_m=noise_m, seed=seed)
    last = rel[-200:]  # the last 2 s
    apart = np.abs(np.mod(np.arctan2(last[:, 1, 1], last[:, 1, 0]) - np.arctan2(last[:, 0, 1], last[:, 0, 0]),
                          TWO_PI) - math.pi)
    radial = np.abs(np.hypot(last[..., 0], last[..., 1]) - radius)
    # Noise-free: converged to 1e-3. With 0.3 m of noise on every neighbour view, the pair still
    # holds its spacing to a few mrad (before the fix, the two views of one robot summed past 2π
    # and the law unwrapped a whole turn: 1.5 rad off at 25 s).
    assert float(apart.mean()) <= (1e-3 if noise_m == 0.0 else 0.01)
    assert float(radial.max()) <= 1e-3 * radius
    d = np.hypot(*(last[-1, 1] - last[-1, 0]))
    assert abs(d - 2.0 * radius) <= (2e-3 * radius if noise_m == 0.0 else 0.02 * radius)


# ---------------------------------------------------------------- N = 1: the radial law alone


@settings(max_examples=10, deadline=None, derandomize=True)
@given(phi0=angles, rho0=st.floats(10.0, 200.0), radius=st.floats(20.0, 150.0), k_r=st.floats(0.8, 2.5),
       k_w=st.sampled_from([0.0, 1.0]), omega0=st.sampled_from([0.0, 0.1]),
       feedforward=st.sampled_from(["known", "dob", "none"]),
       target_vel=st.sampled_from([(0.0, 0.0), (2.0, -1.0)]))
def test_one_robot_converges_to_its_radius(phi0: float, rho0: float, radius: float, k_r: float, k_w: float,
                                          omega0: float, feedforward: str, target_vel: tuple[float, float]) -> None:
    # Its goal gaps are a whole turn each way (the world's goals for a lone slot): never used.
    goal = Goal(seq=0, t_ns=0, radius_m=radius, gap_next_rad=TWO_PI, gap_prev_rad=TWO_PI, k_r=k_r,
                k_w=k_w, omega0_rad_s=omega0, feedforward=feedforward)
    rel = robot_loop(start(1, phi0, [], [rho0]), [goal], ticks=2500, target_vel=target_vel)
    rho = np.hypot(rel[:, 0, 0], rel[:, 0, 1])
    assert abs(float(rho[-1]) - radius) <= 1e-3 * radius
    assert np.isfinite(rel).all()
    phi = np.unwrap(np.arctan2(rel[:, 0, 1], rel[:, 0, 0]))
    if k_w > 0.0:  # the damping term turns it at the common rate
        assert abs(float(phi[-1] - phi[-101]) / 1.0 - omega0) <= 1e-3
    elif omega0 == 0.0 and feedforward == "known":  # nothing turns it: it stays on its ray
        assert abs(float(phi[-1] - phi[0])) <= 1e-6
