"""The formation law against the closed-loop facts of docs/theory.md, in-process and without I/O.

Two harnesses: a continuous one (all r_i and v*_i integrated together with RK4, the law
as an ODE) checked against the exact radial closed form and the linear angular theory,
and a discrete one (100 Hz, `step` with the command held over each tick) checked against
the paper's reference figures. Measured figures are printed (see them with `pytest -s`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agents.law import LawState, ccw, frame, initial_state, rates, step
from protocol.messages import Goal, Sense

TWO_PI = 2.0 * math.pi
DT_S = 0.01
TICK_NS = 10_000_000

Vec = tuple[float, float]


# ---------------------------------------------------------------- scenarios


def make_goals(radii: Sequence[float], gaps: Sequence[float], **gains: float | str) -> list[Goal]:
    """Robot i's goal in a ring labelled CCW: gaps[i] is a*_i, from robot i to robot i+1."""
    n = len(radii)
    return [Goal(seq=0, t_ns=0, radius_m=float(radii[i]), gap_next_rad=float(gaps[i]),
                 gap_prev_rad=float(gaps[i - 1]), **gains) for i in range(n)]  # type: ignore[arg-type]


def uniform_ring(n: int = 9, radius_m: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    return np.full(n, radius_m), np.full(n, TWO_PI / n)


def spiral_ring(n: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """The paper's non-uniform formation: equal arc length on r = 50 + 10 θ over one turn."""
    theta = np.linspace(0.0, TWO_PI, 200_001)
    speed = np.hypot(50.0 + 10.0 * theta, 10.0)
    arc = np.concatenate(([0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(theta))))
    at = np.interp(np.arange(n) * arc[-1] / n, arc, theta)
    gaps = np.diff(np.append(at, TWO_PI))
    return 50.0 + 10.0 * at, gaps


def random_start(rng: np.random.Generator, n: int, half_m: float = 150.0,
                 min_target_m: float = 10.0, min_apart_m: float = 5.0) -> np.ndarray:
    """The paper's start: uniform in the square, away from the target and each other, sorted CCW."""
    points: list[np.ndarray] = []
    while len(points) < n:
        x = rng.uniform(-half_m, half_m, 2)
        if np.hypot(*x) >= min_target_m and all(np.hypot(*(x - y)) >= min_apart_m for y in points):
            points.append(x)
    pos = np.array(points)
    return pos[np.argsort(np.arctan2(pos[:, 1], pos[:, 0]))]


def ring_angles(rel: np.ndarray) -> np.ndarray:
    """CCW angle from robot i to robot i+1 about the target, in [0, 2π); rel = r - r_c."""
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    return np.mod(np.roll(ang, -1) - ang, TWO_PI)


def order_kept(rel: np.ndarray) -> bool:
    """The cyclic order is intact iff the ring of CCW gaps goes round exactly once."""
    return abs(float(ring_angles(rel).sum()) - TWO_PI) < 1e-6


def wrap_pi(x: np.ndarray) -> np.ndarray:
    return np.mod(x + math.pi, TWO_PI) - math.pi


# ---------------------------------------------------------------- continuous harness


def continuous_run(pos0: np.ndarray, goals: Sequence[Goal], t_end_s: float = 10.0,
                   target_vel: Vec = (0.0, 0.0), dt_s: float = DT_S) -> dict[str, np.ndarray]:
    """Kinematic points r_i' = u_i with the continuous law, RK4 on (all r_i, all v*_i).

    The target starts at the origin and moves at target_vel; feed-forward is `known`
    (d = v_c); v*_i(0) makes v_i(0) = v_c. Sensing is exact, neighbours are i +- 1.
    """
    n = len(goals)
    vcx, vcy = target_vel
    d = (vcx, vcy)

    def derivative(t: float, x: np.ndarray) -> np.ndarray:
        rows = x.tolist()
        cx, cy = vcx * t, vcy * t
        pos = [(r[0], r[1]) for r in rows]
        p = [(px - cx, py - cy) for px, py in pos]
        dp_next = [(pos[(i + 1) % n][0] - pos[i][0], pos[(i + 1) % n][1] - pos[i][1]) for i in range(n)]
        dp_prev = [(pos[i - 1][0] - pos[i][0], pos[i - 1][1] - pos[i][1]) for i in range(n)]
        # u depends on positions and v* only, so all velocities are known before any rates.
        u = []
        for i in range(n):
            rho, (erx, ery) = frame(p[i], dp_next[i], dp_prev[i], goals[i])
            swirl = goals[i].omega0_rad_s * rho
            u.append((vcx + swirl * -ery + rows[i][2], vcy + swirl * erx + rows[i][3]))
        out = np.empty_like(x)
        for i in range(n):
            j, k = (i + 1) % n, i - 1
            q = (u[i][0] - vcx, u[i][1] - vcy)
            dv_next = (u[j][0] - u[i][0], u[j][1] - u[i][1])
            dv_prev = (u[k][0] - u[i][0], u[k][1] - u[i][1])
            _, vdot = rates(p[i], q, dp_next[i], dv_next, dp_prev[i], dv_prev, goals[i],
                            (rows[i][2], rows[i][3]), d)
            out[i] = (u[i][0], u[i][1], vdot[0], vdot[1])
        return out

    x = np.zeros((n, 4))
    x[:, :2] = pos0
    for i in range(n):
        rho, (erx, ery) = frame(tuple(pos0[i]), None, None, goals[i])
        x[i, 2:] = (-goals[i].omega0_rad_s * rho * -ery, -goals[i].omega0_rad_s * rho * erx)
    steps = int(round(t_end_s / dt_s))
    rel = np.empty((steps + 1, n, 2))
    rel[0] = x[:, :2]
    for s in range(steps):
        t = s * dt_s
        k1 = derivative(t, x)
        k2 = derivative(t + 0.5 * dt_s, x + 0.5 * dt_s * k1)
        k3 = derivative(t + 0.5 * dt_s, x + 0.5 * dt_s * k2)
        k4 = derivative(t + dt_s, x + dt_s * k3)
        x = x + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        rel[s + 1] = x[:, :2] - np.array(target_vel) * ((s + 1) * dt_s)
    return {"t": np.arange(steps + 1) * dt_s, "rel": rel, "x": x}


def radial_closed_form(t: np.ndarray, rho0: np.ndarray, rho0_dot: np.ndarray, radius: np.ndarray,
                       k_r: float) -> np.ndarray:
    """docs/theory.md: rho(t) = R + ((rho0-R) + (rho0' + k_r (rho0-R)) t) e^{-k_r t}."""
    t = t[:, None]
    return radius + ((rho0 - radius) + (rho0_dot + k_r * (rho0 - radius)) * t) * np.exp(-k_r * t)


def gap_matrix(gaps: np.ndarray) -> np.ndarray:
    """K = (I - S) P of docs/theory.md, for gaps[i] = a*_i."""
    n = len(gaps)
    prev = np.roll(gaps, 1)
    p_mat = np.zeros((n, n))
    for i in range(n):
        p_mat[i, i] += prev[i] / (prev[i] + gaps[i])
        p_mat[i, (i - 1) % n] += -gaps[i] / (prev[i] + gaps[i])
    shift = np.roll(np.eye(n), 1, axis=1)  # (S x)_i = x_{i+1}
    return (np.eye(n) - shift) @ p_mat


def linear_gap_errors(e0: np.ndarray, de0: np.ndarray, gaps: np.ndarray, k_th: float, k_w: float,
                      steps: int, dt_s: float = DT_S) -> np.ndarray:
    """e'' = -k_th² K e - (2 k_th K + k_w I) e', RK4 at the harness's step, from (e0, e0')."""
    k_mat = gap_matrix(gaps)
    stiff, damp = k_th**2 * k_mat, 2.0 * k_th * k_mat + k_w * np.eye(len(gaps))

    def f(y: np.ndarray) -> np.ndarray:
        e, de = y
        return np.array([de, -stiff @ e - damp @ de])

    y = np.array([e0, de0])
    out = np.empty((steps + 1, len(gaps)))
    out[0] = e0
    for s in range(steps):
        k1 = f(y)
        k2 = f(y + 0.5 * dt_s * k1)
        k3 = f(y + 0.5 * dt_s * k2)
        k4 = f(y + dt_s * k3)
        y = y + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out[s + 1] = y[0]
    return out


# ---------------------------------------------------------------- continuous-law tests

CONTINUOUS_CASES = [
    # (non-uniform a*, k_r, moving target, k_w, seed)
    (False, 1.0, False, 0.0, 1),
    (False, 1.0, True, 1.0, 2),
    (False, 2.5, False, 1.0, 3),
    (False, 2.5, True, 0.0, 4),
    (True, 1.0, False, 0.0, 5),
    (True, 1.0, True, 1.0, 6),
    (True, 2.5, False, 1.0, 7),
    (True, 2.5, True, 0.0, 8),
]


@pytest.mark.parametrize(("non_uniform", "k_r", "moving", "k_w", "seed"), CONTINUOUS_CASES)
def test_continuous_law_matches_radial_closed_form_and_linear_angular_theory(
        non_uniform: bool, k_r: float, moving: bool, k_w: float, seed: int) -> None:
    radii, gaps = spiral_ring() if non_uniform else uniform_ring()
    goals = make_goals(radii, gaps, k_r=k_r, k_theta=1.0, k_w=k_w)
    pos0 = random_start(np.random.default_rng(seed), len(goals))
    target_vel = (3.0, -2.0) if moving else (0.0, 0.0)
    run = continuous_run(pos0, goals, target_vel=target_vel)
    rel = run["rel"]
    assert all(order_kept(r) for r in rel), "this start breaks order: the linear theory does not apply"

    rho = np.hypot(rel[..., 0], rel[..., 1])
    expected = radial_closed_form(run["t"], rho[0], np.zeros(len(goals)), radii, k_r)
    radial_err = float(np.abs(rho - expected).max())

    e = np.array([ring_angles(r) for r in rel]) - gaps
    oracle = linear_gap_errors(e[0], np.zeros(len(goals)), gaps, 1.0, k_w, len(rel) - 1)
    angular_err = float(np.abs(e - oracle).max())
    print(f"\ncontinuous non_uniform={non_uniform} k_r={k_r} moving={moving} k_w={k_w}: "
          f"max radial err {radial_err:.2e} m, max angular err {angular_err:.2e} rad")
    assert radial_err <= 1e-6
    assert angular_err <= 1e-6


@pytest.mark.parametrize("gaps", [np.full(9, TWO_PI / 9), spiral_ring()[1], np.full(50, TWO_PI / 50)])
def test_gap_matrix_eigenvalues_are_real_in_0_2(gaps: np.ndarray) -> None:
    mu = np.linalg.eigvals(gap_matrix(gaps))
    assert np.abs(mu.imag).max() < 1e-9
    assert mu.real.min() > -1e-12 and mu.real.max() < 2.0 + 1e-12
    if np.allclose(gaps, gaps[0]):
        n = len(gaps)
        expected = 1.0 - np.cos(TWO_PI * np.arange(n) / n)
        np.testing.assert_allclose(np.sort(mu.real), np.sort(expected), atol=1e-12)


def test_two_robots_follow_the_same_theory() -> None:
    # N = 2: next and prev are one robot and alpha+ + alpha- is exactly 2π (no wrap).
    radii, gaps = np.array([40.0, 70.0]), np.array([2.0, TWO_PI - 2.0])
    goals = make_goals(radii, gaps, k_w=1.0)
    pos0 = np.array([[60.0, 10.0], [20.0, 30.0]])
    run = continuous_run(pos0, goals)
    rel = run["rel"]
    rho = np.hypot(rel[..., 0], rel[..., 1])
    radial_err = float(np.abs(rho - radial_closed_form(run["t"], rho[0], np.zeros(2), radii, 1.0)).max())
    e = np.array([ring_angles(r) for r in rel]) - gaps
    angular_err = float(np.abs(e - linear_gap_errors(e[0], np.zeros(2), gaps, 1.0, 1.0, len(rel) - 1)).max())
    print(f"\nN=2: max radial err {radial_err:.2e} m, max angular err {angular_err:.2e} rad, "
          f"final gap err {np.abs(e[-1]).max():.2e} rad")
    assert radial_err <= 1e-6 and angular_err <= 1e-6
    assert np.abs(e[-1]).max() < 0.05 * np.abs(e[0]).max()  # slow mode: s² + 5 s + 2


def test_omega0_rotates_the_converged_formation() -> None:
    radii, gaps = uniform_ring()
    goals = make_goals(radii, gaps, k_w=1.0, omega0_rad_s=0.1)
    run = continuous_run(random_start(np.random.default_rng(11), 9), goals, t_end_s=30.0, dt_s=0.02)
    rel, t = run["rel"], run["t"]
    theta = np.unwrap(np.arctan2(rel[..., 1], rel[..., 0]), axis=0)
    last = t >= t[-1] - 5.0
    rate = float(np.mean((theta[-1] - theta[last][0]) / (t[-1] - t[last][0])))
    # The instantaneous rate each robot would measure: v = v* + omega0 rho e_th (static target).
    p = rel[-1]
    v = run["x"][:, 2:] + 0.1 * np.stack((-p[:, 1], p[:, 0]), axis=1)
    omega_now = (p[:, 0] * v[:, 1] - p[:, 1] * v[:, 0]) / (p ** 2).sum(axis=1)
    print(f"\nomega0=0.1: mean rate over the last 5 s {rate:.6f} rad/s, "
          f"final omega {omega_now.min():.6f}..{omega_now.max():.6f} rad/s")
    assert abs(rate - 0.1) < 1e-3
    assert np.abs(omega_now - 0.1).max() < 1e-3


# ---------------------------------------------------------------- invariance


def rot(v: Vec, c: float, s: float) -> Vec:
    return (c * v[0] - s * v[1], s * v[0] + c * v[1])


def rot_opt(v: Vec | None, c: float, s: float) -> Vec | None:
    return None if v is None else rot(v, c, s)


finite = st.floats(-20.0, 20.0, allow_nan=False)
vectors = st.tuples(finite, finite)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(theta=st.floats(-math.pi, math.pi), rho=st.sampled_from([0.0, 1e-7]) | st.floats(0.5, 200.0),
       gap_next=st.floats(0.05, 3.0), gap_prev=st.floats(0.05, 3.0),
       rho_next=st.floats(1.0, 200.0), rho_prev=st.floats(1.0, 200.0),
       q=vectors, dv_next=vectors, dv_prev=vectors, vstar=vectors, d=vectors,
       has_next=st.booleans(), has_prev=st.booleans(), phi=st.floats(-math.pi, math.pi),
       omega0=st.sampled_from([0.0, 0.1]))
def test_rates_are_rotation_invariant(theta: float, rho: float, gap_next: float, gap_prev: float,
                                      rho_next: float, rho_prev: float, q: Vec, dv_next: Vec,
                                      dv_prev: Vec, vstar: Vec, d: Vec, has_next: bool,
                                      has_prev: bool, phi: float, omega0: float) -> None:
    assume(rho >= 1e-6 or has_next or has_prev)  # on the target alone there is no direction to keep
    goal = Goal(seq=0, t_ns=0, radius_m=100.0, gap_next_rad=2.0 * math.pi / 9,
                gap_prev_rad=1.1, k_r=1.3, k_theta=0.7, k_w=1.0, omega0_rad_s=omega0)
    p = (rho * math.cos(theta), rho * math.sin(theta))
    big_p_next = (rho_next * math.cos(theta + gap_next), rho_next * math.sin(theta + gap_next))
    big_p_prev = (rho_prev * math.cos(theta - gap_prev), rho_prev * math.sin(theta - gap_prev))
    dp_next = (big_p_next[0] - p[0], big_p_next[1] - p[1]) if has_next else None
    dp_prev = (big_p_prev[0] - p[0], big_p_prev[1] - p[1]) if has_prev else None
    dvn, dvp = (dv_next if has_next else None), (dv_prev if has_prev else None)
    u, vdot = rates(p, q, dp_next, dvn, dp_prev, dvp, goal, vstar, d)
    c, s = math.cos(phi), math.sin(phi)
    u_r, vdot_r = rates(rot(p, c, s), rot(q, c, s), rot_opt(dp_next, c, s), rot_opt(dvn, c, s),
                        rot_opt(dp_prev, c, s), rot_opt(dvp, c, s), goal, rot(vstar, c, s),
                        rot(d, c, s))
    for ref, got in ((u, rot(u_r, c, -s)), (vdot, rot(vdot_r, c, -s))):
        # Within eps_rho of the target omega = p x q / eps² amplifies the rounding of a rotated
        # p by |q|/eps²: invariant, but only to that conditioning.
        tol = 1e-12 if rho == 0.0 or rho >= goal.eps_rho_m else 1e-8
        assert math.hypot(got[0] - ref[0], got[1] - ref[1]) <= tol * (1.0 + math.hypot(*ref))


def scene_senses(target: Sequence[float], me: Sequence[float], nxt: Sequence[float],
                 prv: Sequence[float], tick: int) -> Sense:
    """A sense from absolute (x, y, vx, vy) rows: every vector is other minus me."""
    def rel(o: Sequence[float]) -> tuple[float, float, float, float]:
        return (o[0] - me[0], o[1] - me[1], o[2] - me[2], o[3] - me[3])
    return Sense(tick=tick, t_ns=tick * TICK_NS, target=rel(target), next=rel(nxt), prev=rel(prv),
                 target_vel=(target[2], target[3]))


def dyadic(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Multiples of 2^-10: sums and differences of these are exact, so translation is too."""
    return st.integers(int(lo * 1024), int(hi * 1024)).map(lambda k: k / 1024.0)


rows = st.tuples(dyadic(-200, 200), dyadic(-200, 200), dyadic(-20, 20), dyadic(-20, 20))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(target=rows, me=rows, nxt=rows, prv=rows, shift=st.tuples(dyadic(-1e4, 1e4), dyadic(-1e4, 1e4)),
       mode=st.sampled_from(["known", "dob", "none"]), limit=st.sampled_from([0.0, 10.0]))
def test_step_is_translation_invariant(target: tuple[float, ...], me: tuple[float, ...],
                                       nxt: tuple[float, ...], prv: tuple[float, ...],
                                       shift: Vec, mode: str, limit: float) -> None:
    goal = Goal(seq=0, t_ns=0, radius_m=80.0, gap_next_rad=0.9, gap_prev_rad=0.6, k_w=1.0,
                omega0_rad_s=0.1, feedforward=mode, max_speed_mps=limit)

    def moved(row: tuple[float, ...]) -> tuple[float, ...]:
        return (row[0] + shift[0], row[1] + shift[1], row[2], row[3])

    def later(row: tuple[float, ...]) -> tuple[float, ...]:
        return (row[0] + row[2] / 128.0, row[1] + row[3] / 128.0, row[2], row[3])

    scenes = [(target, me, nxt, prv), tuple(later(r) for r in (target, me, nxt, prv))]
    a, b = initial_state(), initial_state()
    for tick, scene in enumerate(scenes):
        u_a, a = step(scene_senses(*scene, tick=tick), goal, a)
        u_b, b = step(scene_senses(*(moved(r) for r in scene), tick=tick), goal, b)
        assert u_a == u_b  # the relative measurements are bit-identical, so is the command
        assert a == b


@settings(max_examples=200, deadline=None, derandomize=True)
@given(target=rows, me=rows, nxt=rows, prv=rows,
       shift=st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)))
def test_step_is_translation_invariant_for_arbitrary_floats(
        target: tuple[float, ...], me: tuple[float, ...], nxt: tuple[float, ...],
        prv: tuple[float, ...], shift: Vec) -> None:
    # Non-dyadic shifts round the relative vectors differently: equal up to that rounding.
    goal = Goal(seq=0, t_ns=0, radius_m=80.0, gap_next_rad=0.9, gap_prev_rad=0.6)
    sense = scene_senses(target, me, nxt, prv, tick=0)
    moved = scene_senses(*((r[0] + shift[0], r[1] + shift[1], r[2], r[3]) for r in (target, me, nxt, prv)),
                         tick=0)
    later = replace(sense, tick=1, t_ns=TICK_NS)
    later_moved = replace(moved, tick=1, t_ns=TICK_NS)
    a = step(sense, goal, initial_state())[1]
    b = step(moved, goal, initial_state())[1]
    u_a, u_b = step(later, goal, a)[0], step(later_moved, goal, b)[0]
    assert math.hypot(u_a[0] - u_b[0], u_a[1] - u_b[1]) <= 1e-9 * (1.0 + math.hypot(*u_a))


# ---------------------------------------------------------------- discrete harness


def discrete_run(pos0: np.ndarray, goals: Sequence[Goal], ticks: int, target_vel: Vec = (0.0, 0.0),
                 wind: Vec = (0.0, 0.0), check_windup: bool = False) -> dict[str, Any]:
    """The robot processes' loop without the bus: 100 Hz senses, `step`, r' = u + g held per tick.

    The world reports each robot's velocity over the last tick; at t = 0 every robot
    moves with the target (commanded v_c) plus the wind. Neighbours are i +- 1.
    """
    n = len(goals)
    dt = TICK_NS * 1e-9
    pos = [(float(x), float(y)) for x, y in pos0]
    vel = [(target_vel[0] + wind[0], target_vel[1] + wind[1])] * n
    cx = cy = 0.0
    states: list[LawState] = [initial_state()] * n
    rel = np.empty((ticks + 1, n, 2))
    cmds = np.empty((ticks, n, 2))
    windup_err = 0.0
    rel[0] = pos0
    for k in range(ticks):
        cmd = []
        for i in range(n):
            j, m = (i + 1) % n, i - 1
            (x, y), (vx, vy) = pos[i], vel[i]
            sense = Sense(tick=k, t_ns=k * TICK_NS,
                          target=(cx - x, cy - y, target_vel[0] - vx, target_vel[1] - vy),
                          next=(pos[j][0] - x, pos[j][1] - y, vel[j][0] - vx, vel[j][1] - vy),
                          prev=(pos[m][0] - x, pos[m][1] - y, vel[m][0] - vx, vel[m][1] - vy),
                          target_vel=target_vel)
            u, states[i] = step(sense, goals[i], states[i])
            if check_windup:
                dp_next, dp_prev = (pos[j][0] - x, pos[j][1] - y), (pos[m][0] - x, pos[m][1] - y)
                rho, (erx, ery) = frame((x - cx, y - cy), dp_next, dp_prev, goals[i])
                swirl = goals[i].omega0_rad_s * rho
                s = states[i]
                rebuilt = (s.d[0] + swirl * -ery + s.vstar[0], s.d[1] + swirl * erx + s.vstar[1])
                windup_err = max(windup_err, math.hypot(rebuilt[0] - u[0], rebuilt[1] - u[1]))
            cmd.append(u)
        vel = [(u[0] + wind[0], u[1] + wind[1]) for u in cmd]
        pos = [(x + dt * vx, y + dt * vy) for (x, y), (vx, vy) in zip(pos, vel, strict=True)]
        cx, cy = cx + dt * target_vel[0], cy + dt * target_vel[1]
        cmds[k] = cmd
        rel[k + 1] = np.array(pos) - (cx, cy)
    return {"rel": rel, "cmds": cmds, "windup_err": windup_err, "states": states}


def errors_at(rel: np.ndarray, radii: np.ndarray, gaps: np.ndarray) -> tuple[float, float]:
    """Max radial error (m) and max spacing error (rad) of one snapshot."""
    radial = float(np.abs(np.hypot(rel[:, 0], rel[:, 1]) - radii).max())
    spacing = float(np.abs(wrap_pi(ring_angles(rel) - gaps)).max())
    return radial, spacing


def min_pair_distance(rel: np.ndarray) -> float:
    diff = rel[:, None, :] - rel[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    return float(dist[np.triu_indices(len(rel), 1)].min())


# ---------------------------------------------------------------- discrete-loop tests


@pytest.mark.parametrize(("scenario", "seed"), [("uniform", 21), ("uniform", 22), ("uniform", 23),
                                                ("spiral", 24)])
def test_discrete_loop_meets_the_papers_reference_figures(scenario: str, seed: int) -> None:
    radii, gaps = uniform_ring() if scenario == "uniform" else spiral_ring()
    goals = make_goals(radii, gaps)
    pos0 = random_start(np.random.default_rng(seed), 9)
    run = discrete_run(pos0, goals, ticks=1000)
    rel = run["rel"]
    radial, spacing = errors_at(rel[-1], radii, gaps)
    min_dist = min(min_pair_distance(r) for r in rel[::10])
    print(f"\ndiscrete {scenario} seed={seed} at 10 s: radial {radial:.4f} m, spacing {spacing:.4f} rad, "
          f"min pair distance {min_dist:.1f} m (initial {min_pair_distance(rel[0]):.1f} m)")
    assert all(order_kept(r) for r in rel)
    assert radial <= 0.07
    assert spacing <= 0.10
    assert min_dist >= 0.5 * min_pair_distance(rel[0])


def test_speed_limit_holds_converges_and_keeps_order() -> None:
    radii, gaps = uniform_ring()
    goals = make_goals(radii, gaps, max_speed_mps=10.0)
    run = discrete_run(random_start(np.random.default_rng(31), 9), goals, ticks=4000, check_windup=True)
    speeds = np.hypot(run["cmds"][..., 0], run["cmds"][..., 1])
    radial, spacing = errors_at(run["rel"][-1], radii, gaps)
    saturated = float((speeds >= 10.0 * (1 - 1e-9)).mean())
    print(f"\nspeed limit 10 m/s: max |u| {speeds.max():.15f}, saturated {saturated:.1%} of commands, "
          f"at 40 s radial {radial:.2e} m spacing {spacing:.2e} rad, windup err {run['windup_err']:.1e}")
    assert speeds.max() <= 10.0
    assert saturated > 0.05  # the limit really was exercised
    assert all(order_kept(r) for r in run["rel"])
    assert radial < 5e-3
    assert run["windup_err"] <= 1e-12


def test_anti_windup_invariant_with_rotation_term() -> None:
    radii, gaps = uniform_ring()
    goals = make_goals(radii, gaps, max_speed_mps=8.0, omega0_rad_s=0.2, k_w=1.0,
                       feedforward="dob")
    run = discrete_run(random_start(np.random.default_rng(32), 9), goals, ticks=300,
                       wind=(1.0, 0.5), check_windup=True)
    speeds = np.hypot(run["cmds"][..., 0], run["cmds"][..., 1])
    print(f"\nanti-windup with omega0 = 0.2, dob, wind: |u - (d + omega0 rho e_th + v*)| "
          f"<= {run['windup_err']:.1e} m/s, max |u| {speeds.max():.15f}")
    assert speeds.max() <= 8.0
    assert (speeds >= 8.0 * (1 - 1e-9)).any()
    assert run["windup_err"] <= 1e-12


@pytest.mark.parametrize("mode", ["dob", "none"])
def test_constant_wind_is_rejected(mode: str) -> None:
    radii, gaps = uniform_ring()
    goals = make_goals(radii, gaps, feedforward=mode, k_w=1.0)
    run = discrete_run(random_start(np.random.default_rng(41), 9), goals, ticks=1500, wind=(1.0, 0.5))
    rho = np.hypot(run["rel"][..., 0], run["rel"][..., 1])
    radial = np.abs(rho - radii).max(axis=1)
    below = np.flatnonzero(radial >= 0.05)
    # dob estimates the observable v_c - g; with `none` v* absorbs g itself.
    d_err = max(math.hypot(s.d[0] + 1.0, s.d[1] + 0.5) for s in run["states"])
    print(f"\nwind (1, 0.5) with {mode}: radial error at 15 s {radial[-1]:.2e} m, "
          f"last above 0.05 m at {(below[-1] + 1) * DT_S if below.size else 0:.2f} s, "
          f"|d - (v_c - g)| {d_err:.1e} m/s")
    assert radial[-1] < 0.05
    if mode == "dob":
        assert d_err < 1e-3
    assert all(order_kept(r) for r in run["rel"])


def test_none_feedforward_absorbs_constant_target_velocity() -> None:
    radii, gaps = uniform_ring()
    goals = make_goals(radii, gaps, feedforward="none", k_w=1.0)
    run = discrete_run(random_start(np.random.default_rng(42), 9), goals, ticks=2000,
                       target_vel=(2.0, -1.0))
    radial, spacing = errors_at(run["rel"][-1], radii, gaps)
    print(f"\nnone, target at (2, -1) m/s: at 20 s radial {radial:.2e} m spacing {spacing:.2e} rad")
    assert radial < 0.05 and spacing < 0.05


def test_discrete_loop_is_deterministic() -> None:
    radii, gaps = spiral_ring()
    goals = make_goals(radii, gaps, feedforward="dob", k_w=1.0, omega0_rad_s=0.1, max_speed_mps=30.0)
    pos0 = random_start(np.random.default_rng(51), 9)
    a = discrete_run(pos0, goals, ticks=300, wind=(1.0, 0.5))
    b = discrete_run(pos0, goals, ticks=300, wind=(1.0, 0.5))
    assert a["cmds"].tobytes() == b["cmds"].tobytes()
    assert a["rel"].tobytes() == b["rel"].tobytes()


# ---------------------------------------------------------------- singularities and edges

GOAL = Goal(seq=0, t_ns=0, radius_m=100.0, gap_next_rad=TWO_PI / 9, gap_prev_rad=TWO_PI / 9)


def polar(r: float, angle: float) -> Vec:
    return (r * math.cos(angle), r * math.sin(angle))


def minus(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1])


def angular_push(p: Vec, dp_next: Vec | None, dp_prev: Vec | None, goal: Goal = GOAL) -> float:
    """The e_th component of v*' for robots at rest: rho a_th, the angular push on this robot."""
    zero = (0.0, 0.0)
    _, vdot = rates(p, zero, dp_next, None if dp_next is None else zero,
                    dp_prev, None if dp_prev is None else zero, goal, zero, zero)
    _, (erx, ery) = frame(p, dp_next, dp_prev, goal)
    return vdot[0] * -ery + vdot[1] * erx


def all_finite(*values: Sequence[float]) -> bool:
    return all(math.isfinite(x) for v in values for x in v)


@pytest.mark.parametrize("p", [(0.0, 0.0), (3e-7, -2e-7), (-0.0, 0.0)])
def test_robot_on_the_target_gets_a_finite_command_towards_the_gap(p: Vec) -> None:
    big_p_next, big_p_prev = polar(100.0, 1.0), polar(100.0, -0.5)
    dp_next = (big_p_next[0] - p[0], big_p_next[1] - p[1])
    dp_prev = (big_p_prev[0] - p[0], big_p_prev[1] - p[1])
    q = (0.3, -0.2)
    u, vdot = rates(p, q, dp_next, (0.1, 0.0), dp_prev, (0.0, 0.1), GOAL, (0.0, 0.0), (0.0, 0.0))
    assert all_finite(u, vdot)
    # The push is radial along the bisector of the gap between the neighbours (angle 0.25).
    bisector = polar(1.0, 0.25)
    assert vdot[0] * bisector[0] + vdot[1] * bisector[1] > 0.9 * math.hypot(*vdot)
    sense = Sense(tick=0, t_ns=0, target=(-p[0], -p[1], -q[0], -q[1]),
                  next=(*dp_next, 0.1, 0.0), prev=(*dp_prev, 0.0, 0.1), target_vel=(0.0, 0.0))
    u1, state = step(sense, GOAL, initial_state())
    u2, _ = step(replace(sense, tick=1, t_ns=TICK_NS), GOAL, state)
    assert all_finite(u1, u2, state.vstar, state.vstar_dot)


def test_robot_on_the_target_without_neighbours_or_with_one() -> None:
    origin = (0.0, 0.0)
    for dp_next, dp_prev in [(None, None), ((50.0, 0.0), None), (None, (0.0, 50.0)), (origin, origin)]:
        rho, e_r = frame(origin, dp_next, dp_prev, GOAL)
        assert rho == 0.0 and abs(math.hypot(*e_r) - 1.0) < 1e-15
        u, vdot = rates(origin, (1.0, 1.0), dp_next, None if dp_next is None else origin,
                        dp_prev, None if dp_prev is None else origin, GOAL, (0.0, 0.0), (0.0, 0.0))
        assert all_finite(u, vdot)
    # With one neighbour, the robot puts itself where its goal gap says.
    _, e_r = frame(origin, (50.0, 0.0), None, GOAL)
    assert abs(ccw(*e_r, 50.0, 0.0) - GOAL.gap_next_rad) < 1e-12


@pytest.mark.parametrize("offset", [0.0, -1e-3, -1e-9])
def test_two_robots_on_one_ray_are_pushed_to_restore_the_gap(offset: float) -> None:
    # Robot i at angle 0, its next at `offset` (on the ray or slightly clockwise: order broken).
    gap = TWO_PI / 9
    me, nxt = polar(100.0, 0.0), polar(110.0, offset)
    prv, nxt_next = polar(100.0, -gap), polar(100.0, offset + gap)
    push_me = angular_push(me, minus(nxt, me), minus(prv, me))
    push_next = angular_push(nxt, minus(nxt_next, nxt), minus(me, nxt))
    # The signed gap from i to i+ must grow back to a*: i turns clockwise, i+ counter-clockwise,
    # each by about k² a*_i/2 rad/s² (not the across-the-ring push a 2π wrap would give).
    assert push_me < 0.0 < push_next
    expected = 100.0 * (gap - offset) / 2.0
    assert abs(push_me + expected) < 1e-6 * expected + 1e-9
    assert abs(push_next / 110.0 * 100.0 - expected) < 1e-6 * expected + 1e-9
    for p, dp_next, dp_prev in ((me, minus(nxt, me), minus(prv, me)),
                                (nxt, minus(nxt_next, nxt), minus(me, nxt))):
        sense = Sense(tick=0, t_ns=0, target=(-p[0], -p[1], 0.0, 0.0), next=(*dp_next, 0.0, 0.0),
                      prev=(*dp_prev, 0.0, 0.0))
        u, state = step(sense, GOAL, initial_state())
        u, state = step(replace(sense, tick=1, t_ns=TICK_NS), GOAL, state)
        assert all_finite(u, state.vstar, state.vstar_dot)


def test_missing_neighbours_drop_their_terms() -> None:
    gap_next, gap_prev = 0.8, 0.5
    goal = replace(GOAL, gap_next_rad=gap_next, gap_prev_rad=gap_prev, k_w=1.0, omega0_rad_s=0.1)
    p = polar(90.0, 0.3)
    dp_next, dp_prev = minus(polar(90.0, 1.4), p), minus(polar(90.0, -0.4), p)
    e_next, e_prev = 1.1 - gap_next, 0.7 - gap_prev  # alpha+ = 1.4 - 0.3, alpha- = 0.3 + 0.4
    omega0 = 0.1
    w_sum = gap_next + gap_prev
    cases = {
        "both": (dp_next, dp_prev, (gap_prev * e_next - gap_next * e_prev) / w_sum),
        "next": (dp_next, None, gap_prev * e_next / w_sum),
        "prev": (None, dp_prev, -gap_next * e_prev / w_sum),
        "none": (None, None, 0.0),
    }
    for name, (dpn, dpp, d_alpha) in cases.items():
        push = angular_push(p, dpn, dpp, goal)
        expected = 90.0 * (d_alpha + goal.k_w * omega0)  # at rest: omega = 0, rho' = 0
        assert abs(push - expected) < 1e-9, name
        sense = Sense(tick=0, t_ns=0, target=(-p[0], -p[1], 0.5, 0.0),
                      next=None if dpn is None else (*dpn, 0.1, 0.2),
                      prev=None if dpp is None else (*dpp, -0.3, 0.0), target_vel=(0.5, 0.0))
        u, state = step(sense, goal, initial_state())
        u, state = step(replace(sense, tick=1, t_ns=TICK_NS), goal, state)
        assert all_finite(u, state.vstar, state.vstar_dot), name


def test_first_step_starts_at_the_current_velocity() -> None:
    goal = replace(GOAL, omega0_rad_s=0.2)
    sense = Sense(tick=0, t_ns=5, target=(-30.0, -40.0, 1.0, 2.0), next=(10.0, 20.0, 0.0, 0.0),
                  prev=(-20.0, 5.0, 0.0, 0.0), target_vel=(3.0, 4.0))
    u, state = step(sense, goal, initial_state())
    assert u == pytest.approx((3.0 - 1.0, 4.0 - 2.0), abs=1e-12)  # v_i = v_c + q
    assert state.t_ns == 5 and state.d == (3.0, 4.0)
    for mode in ("dob", "none"):
        u, state = step(sense, replace(goal, feedforward=mode), initial_state())
        assert u == pytest.approx((-1.0, -2.0), abs=1e-12) and state.d == (0.0, 0.0)
    u, state = step(replace(sense, target_vel=None), goal, initial_state())
    assert state.d == (0.0, 0.0) and u == pytest.approx((-1.0, -2.0), abs=1e-12)


def test_repeated_or_late_sense_does_not_integrate() -> None:
    sense = Sense(tick=0, t_ns=TICK_NS, target=(-30.0, -40.0, 0.0, 0.0), next=(10.0, 20.0, 0.0, 0.0),
                  prev=(-20.0, 5.0, 0.0, 0.0), target_vel=(0.0, 0.0))
    goal = replace(GOAL, feedforward="dob")
    _, s1 = step(sense, goal, initial_state())
    _, s2 = step(replace(sense, tick=1, t_ns=2 * TICK_NS), goal, s1)
    for t_ns in (2 * TICK_NS, TICK_NS):
        _, s3 = step(replace(sense, t_ns=t_ns), goal, s2)
        assert s3.vstar == s2.vstar and s3.d == s2.d and s3.t_ns == s2.t_ns
    _, s4 = step(replace(sense, tick=2, t_ns=3 * TICK_NS), goal, s2)
    dt = (3 * TICK_NS - 2 * TICK_NS) * 1e-9
    # semi-implicit: v* advances with the rate of the new measurement
    assert s4.vstar == (s2.vstar[0] + dt * s4.vstar_dot[0], s2.vstar[1] + dt * s4.vstar_dot[1])


def test_uncomputable_goal_holds_the_previous_command() -> None:
    sense = Sense(tick=0, t_ns=0, target=(-30.0, -40.0, 0.0, 0.0), next=(10.0, 20.0, 0.0, 0.0),
                  prev=(-20.0, 5.0, 0.0, 0.0))
    u, state = step(sense, GOAL, initial_state())
    later = replace(sense, tick=1, t_ns=TICK_NS)
    for bad in (replace(GOAL, gap_next_rad=0.0, gap_prev_rad=0.0), replace(GOAL, k_r=math.nan),
                replace(GOAL, feedforward="dob", dob_tau_s=0.0), replace(GOAL, radius_m=math.inf)):
        held, kept = step(later, bad, state)
        assert held == u and kept is state
