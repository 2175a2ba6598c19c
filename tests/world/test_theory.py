"""world.model.theory: the double integrator's linearised closed loop, checked three ways: its polynomials
against numpy's eigenvalues of the state matrices, its one-tick maps against the scheme they stand
for stepped by hand, and the continuous model against the real law (agents.law.rates) integrated
with the inner loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.law import initial_state, rates, step
from protocol import Goal, Sense
from world.model import theory

SPIRAL_GAPS = np.array([1.02, 0.93, 0.85, 0.78, 0.72, 0.66, 0.61, 0.56, 0.52])
SPIRAL_GAPS = SPIRAL_GAPS * 2 * math.pi / SPIRAL_GAPS.sum()


def _same_roots(a: np.ndarray, b: np.ndarray, tol: float = 1e-7) -> None:
    a, b = np.sort_complex(np.asarray(a, complex)), np.sort_complex(np.asarray(b, complex))
    assert a.shape == b.shape
    # match greedily: sort_complex orders by real part, which ties for conjugates and repeats
    left = list(b)
    for z in a:
        j = int(np.argmin([abs(z - w) for w in left]))
        assert abs(z - left[j]) < tol * max(1.0, abs(z)), (z, left[j])
        left.pop(j)


# --- the polynomials against the matrices --------------------------------------------------------
@pytest.mark.parametrize("dob", [None, 0.1, 1.0])
@pytest.mark.parametrize("k_v", [None, 0.3, 0.5, 2.0, 25.0])
@pytest.mark.parametrize("a0,a1", [(1.0, 2.0), (0.23, 1.47), (4.0, 4.0), (1.94, 4.88)])
def test_each_mode_polynomial_is_its_matrix_characteristic(a0, a1, k_v, dob):
    # coefficients, not roots: a point with a1 = 2 sqrt(a0) has a double root (triple with tau = 1)
    np.testing.assert_allclose(np.poly(theory.mode_matrix(a0, a1, k_v, dob)).real,
                               theory.mode_polynomial(a0, a1, k_v, dob), rtol=1e-9, atol=1e-9)


def test_uniform_ring_modes_are_ks_eigenvalues_and_spiral_ones_are_real_in_0_2():
    for n in (2, 3, 9, 10, 30):
        np.testing.assert_allclose(theory.ring_modes(np.full(n, 2 * math.pi / n)), theory.uniform_ring_modes(n),
                                   atol=1e-12)
    mu = np.linalg.eigvals(theory.ring_matrix(SPIRAL_GAPS))
    assert np.abs(mu.imag).max() < 1e-9 and mu.real.min() > -1e-12 and mu.real.max() <= 2.0


@pytest.mark.parametrize("gaps", [np.full(9, 2 * math.pi / 9), np.full(10, math.pi / 5), SPIRAL_GAPS])
@pytest.mark.parametrize("k_w", [0.0, 1.0])
@pytest.mark.parametrize("k_v,dob", [(None, None), (0.45, None), (3.0, None), (None, 0.1), (4.0, 0.1)])
def test_the_whole_rings_angular_matrix_has_the_modes_poles(gaps, k_w, k_v, dob):
    """The 3N-state ring (every robot's angle, rate and commanded rate; and observer) has exactly the
    poles of the per-mode polynomials over K's eigenvalues: the decoupling the docs' table rests on."""
    k_theta = 1.3
    poles = theory.closed_loop_poles(1.0, k_theta, k_w, k_v, gaps=gaps, dob_tau_s=dob)
    _same_roots(np.linalg.eigvals(theory.ring_angular_matrix(k_theta, k_w, k_v, gaps, dob)), poles.angular.ravel(),
                1e-6)


def test_the_radial_poles_are_the_papers_double_pole_for_a_fast_inner_loop():
    poles = theory.closed_loop_poles(1.0, 1.0, 0.0, 1e6, n=9)
    slow = poles.radial[np.abs(poles.radial) < 100]
    np.testing.assert_allclose(slow, [-1.0, -1.0], atol=2e-3)  # the point model's critically damped pair


# --- the critical gain ---------------------------------------------------------------------------
@pytest.mark.parametrize("a0,a1", [(1.0, 2.0), (1.94, 4.88), (0.23, 0.47), (2.0, 1.0)])
def test_routh_the_mode_loses_stability_at_a0_over_a1(a0, a1):
    k_c = theory.mode_critical_gain(a0, a1)
    assert k_c == pytest.approx(a0 / a1)
    above = np.linalg.eigvals(theory.mode_matrix(a0, a1, k_c * 1.001)).real.max()
    below = np.linalg.eigvals(theory.mode_matrix(a0, a1, k_c * 0.999)).real.max()
    assert above < 0 < below
    # at the critical gain: (s + k_v)(s² + a0), an undamped oscillation at sqrt(a0) rad/s
    _same_roots(np.linalg.eigvals(theory.mode_matrix(a0, a1, k_c)), [-k_c, 1j * math.sqrt(a0), -1j * math.sqrt(a0)])


@pytest.mark.parametrize("tau", [0.05, 0.1, 1.0])
@pytest.mark.parametrize("a0,a1", [(1.0, 2.0), (1.94, 4.88), (0.23, 0.47)])
def test_routh_with_the_observer(a0, a1, tau):
    k_c = theory.mode_critical_gain(a0, a1, tau)
    if a1 > 1.0:  # the observer's integrator then needs a faster inner loop (it tends to a1 as tau -> 0)
        assert k_c > a0 / a1
    above = np.linalg.eigvals(theory.mode_matrix(a0, a1, k_c * 1.001, tau)).real.max()
    below = np.linalg.eigvals(theory.mode_matrix(a0, a1, k_c * 0.999, tau)).real.max()
    assert above < 0 < below
    assert theory.mode_critical_gain(a0, a1, 1e-7) == pytest.approx(a1, rel=1e-5)  # a fast observer: a1


def test_critical_inner_gain_table():
    """The docs' table (k_r = k_theta = 1) and a case where the angular modes set it."""
    for n in (3, 9, 10, 50):
        assert theory.critical_inner_gain(1.0, 1.0, 0.0, n=n) == pytest.approx(0.5)  # every mode k/2
        assert theory.critical_inner_gain(1.0, 1.0, 1.0, n=n) == pytest.approx(0.5)  # radial; angular < 0.4
    mu9 = 1 + math.cos(math.pi / 9)  # N = 9's largest eigenvalue
    assert max(theory.angular_coefficients(1.0, 1.0, mu9)[0] / theory.angular_coefficients(1.0, 1.0, mu9)[1],
               0.0) == pytest.approx(mu9 / (2 * mu9 + 1))
    assert theory.critical_inner_gain(1.0, 2.0, 1.0, n=10) == pytest.approx(4 * 2 / (2 * 2 * 2 + 1))  # angular
    assert theory.critical_inner_gain(1.0, 2.0, 0.0, gaps=SPIRAL_GAPS) == pytest.approx(1.0)  # k_theta / 2
    # the swarm's slowest rate changes sign at the critical gain
    k_c = theory.critical_inner_gain(1.0, 2.0, 1.0, n=10)
    assert theory.closed_loop_poles(1.0, 2.0, 1.0, 1.001 * k_c, n=10).slowest_rate() > 0
    assert theory.closed_loop_poles(1.0, 2.0, 1.0, 0.999 * k_c, n=10).slowest_rate() < 0


# --- the tick ------------------------------------------------------------------------------------
def _stepped(a0: float, a1: float, k_v: float, dt: float, inner: str, ticks: int, x0) -> np.ndarray:
    """The scheme `sampled_mode_matrix` stands for, by hand: (e, v, u) after each robot step."""
    e, v, u = x0
    out = [(e, v, u)]
    sub = 200
    for _ in range(ticks):
        if inner == "sampled":  # a = k_v (u - v) at the tick, held; the world's exact double integrator
            a = k_v * (u - v)
            e, v = e + dt * v + 0.5 * dt * dt * a, v + dt * a
        else:  # u held; v' = k_v (u - v) within the tick, by fine RK4
            h = dt / sub
            for _ in range(sub):
                def f(e_, v_, u=u):
                    return v_, k_v * (u - v_)
                k1 = f(e, v)
                k2 = f(e + h / 2 * k1[0], v + h / 2 * k1[1])
                k3 = f(e + h / 2 * k2[0], v + h / 2 * k2[1])
                k4 = f(e + h * k3[0], v + h * k3[1])
                e += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
                v += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        u = u + dt * (-a0 * e - a1 * v)  # semi-implicit Euler: the rate of the newest measurement
        out.append((e, v, u))
    return np.array(out)


@pytest.mark.parametrize("inner", ["sampled", "continuous"])
def test_the_one_tick_map_is_the_scheme(inner):
    m = theory.sampled_mode_matrix(1.0, 2.0, 0.8, 0.05, inner)
    x0 = np.array([1.0, -0.3, 0.2])
    by_hand = _stepped(1.0, 2.0, 0.8, 0.05, inner, 40, x0)
    by_map = np.array([np.linalg.matrix_power(m, k) @ x0 for k in range(41)])
    np.testing.assert_allclose(by_map, by_hand, atol=1e-11)


@pytest.mark.parametrize("dob", [None, 0.1])
def test_the_rings_one_tick_map_has_the_modes_eigenvalues(dob):
    k_theta, k_w, k_v, dt = 1.0, 0.5, 2.0, 0.01
    ring = np.linalg.eigvals(theory.sampled_ring_angular_matrix(k_theta, k_w, k_v, SPIRAL_GAPS, dt, dob_tau_s=dob))
    modes = np.concatenate([np.linalg.eigvals(theory.sampled_mode_matrix(
        *theory.angular_coefficients(k_theta, k_w, mu), k_v, dt, dob_tau_s=dob)) for mu in theory.ring_modes(SPIRAL_GAPS)])
    _same_roots(ring, modes, 1e-6)


def test_the_one_tick_map_with_the_observer_is_the_scheme():
    a0, a1, k_v, dt, tau = 1.0, 2.0, 3.0, 0.02, 0.1
    e, v, w, d = 1.0, -0.3, 0.2, 0.05
    rows = [(e, v, w, d)]
    for _ in range(60):
        a = k_v * (w + d - v)  # the robot's output for u = v* + d
        e, v = e + dt * v + 0.5 * dt * dt * a, v + dt * a
        d = d + dt * (w - v) / tau  # the command held since (less d) against the velocity it gave
        w = w + dt * (-a0 * e - a1 * v)
        rows.append((e, v, w, d))
    m = theory.sampled_mode_matrix(a0, a1, k_v, dt, dob_tau_s=tau)
    by_map = np.array([np.linalg.matrix_power(m, k) @ np.array(rows[0]) for k in range(61)])
    np.testing.assert_allclose(by_map, np.array(rows), atol=1e-11)


@pytest.mark.parametrize("a0,a1", [(1.0, 2.0), (1.94, 4.88), (0.23, 1.47)])
def test_the_tick_lowers_the_critical_gain_by_half_a_tick_of_lag(a0, a1):
    """Held at the tick, the inner loop behaves as if its time constant were dt/2 longer:
    1/k_v* = a1/a0 + dt/2 (found numerically to 1e-9; a hold is half a tick of delay). A velocity
    servo running continuously below the tick does not move it at all."""
    k_c = a0 / a1
    for dt in (0.001, 0.01, 0.1):
        sampled = theory.sampled_critical_inner_gain(a0, a1, dt)
        assert 1 / sampled == pytest.approx(1 / k_c + dt / 2, rel=1e-8)
        assert theory.sampled_critical_inner_gain(a0, a1, dt, "continuous") == pytest.approx(k_c, rel=1e-8)
        assert theory.sampled_radius(a0, a1, 1.01 * sampled, dt) < 1 < theory.sampled_radius(a0, a1, 0.99 * sampled, dt)
    for tau in (0.1, 0.5):  # with the observer: within a tick's worth of the continuous bound
        k_d = theory.mode_critical_gain(a0, a1, tau)
        assert theory.sampled_critical_inner_gain(a0, a1, 0.01, dob_tau_s=tau) == pytest.approx(k_d, rel=0.01)
    upper = theory.sampled_upper_inner_gain(a0, a1, 0.01)  # too fast an inner loop for its tick
    assert 1.9 / 0.01 < upper < 2 / 0.01
    assert theory.sampled_radius(a0, a1, 0.99 * upper, 0.01) < 1 < theory.sampled_radius(a0, a1, 1.01 * upper, 0.01)


# --- against the real law ------------------------------------------------------------------------
def _law_with_inner_loop(pos0: np.ndarray, gaps: np.ndarray, radius: float, k_v: float, t_end: float,
                         k_w: float = 0.0, dt: float = 2e-3) -> tuple[np.ndarray, np.ndarray]:
    """N robots about a static target at the origin: the continuous law `agents.law.rates` (known
    feed-forward: d = 0), each robot's velocity behind v' = k_v (u - v); RK4. Returns times and
    positions (T, N, 2)."""
    n = len(gaps)
    goals = [Goal(seq=0, t_ns=0, radius_m=radius, gap_next_rad=float(gaps[i]), gap_prev_rad=float(gaps[i - 1]),
                  k_r=1.0, k_theta=1.0, k_w=k_w) for i in range(n)]

    def f(x: np.ndarray) -> np.ndarray:
        r, v, w = x[:n], x[n:2 * n], x[2 * n:]
        du, dw = np.empty((n, 2)), np.empty((n, 2))
        for i in range(n):
            j, k = (i + 1) % n, (i - 1) % n
            u, wd = rates(tuple(r[i]), tuple(v[i]), tuple(r[j] - r[i]), tuple(v[j] - v[i]), tuple(r[k] - r[i]),
                          tuple(v[k] - v[i]), goals[i], tuple(w[i]), (0.0, 0.0))
            du[i], dw[i] = u, wd
        return np.concatenate([v, k_v * (du - v), dw])

    x = np.concatenate([pos0, np.zeros((n, 2)), np.zeros((n, 2))])  # at rest, v* = 0: u = v = 0
    steps = int(round(t_end / dt))
    out = [x[:n].copy()]
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x[:n].copy())
    return np.arange(steps + 1) * dt, np.array(out)


def _expm_t(a: np.ndarray, x0: np.ndarray, t: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eig(a)
    c = np.linalg.solve(v, x0.astype(complex))
    return np.real(np.einsum("ij,j,tj->ti", v, c, np.exp(np.outer(t, w))))


@pytest.mark.parametrize("k_v", [1.0, 0.3])
def test_a_uniform_radial_offset_follows_the_cubic_exactly(k_v):
    """Every robot 2 m beyond a uniform circle: by symmetry the angles never move, and the radial
    error of the real law behind the inner loop is exactly the linear (e, v, u) system's, its
    envelope shrinking above k_v* = 0.5 and growing below it (poles' real parts -0.215 and +0.075)."""
    n, radius = 5, 20.0
    gaps = np.full(n, 2 * math.pi / n)
    ang = np.cumsum(np.concatenate([[0.3], gaps[:-1]]))
    pos0 = (radius + 2.0) * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    t, pos = _law_with_inner_loop(pos0, gaps, radius, k_v, 20.0, dt=1e-2)
    err = np.hypot(pos[..., 0], pos[..., 1]) - radius
    want = _expm_t(theory.mode_matrix(1.0, 2.0, k_v), np.array([2.0, 0.0, 0.0]), t)[:, 0]
    np.testing.assert_allclose(err, np.repeat(want[:, None], n, axis=1), atol=1e-7)
    early, late = np.abs(err[(t > 4) & (t < 10)]).max(), np.abs(err[t > 14]).max()
    rate = theory.closed_loop_poles(1.0, 1.0, 0.0, k_v, n=n).radial.real.max()
    assert late / early == pytest.approx(math.exp(rate * 10), rel=0.35)  # the envelope, six seconds later
    assert (late < early) if k_v > 0.5 else (late > 1.5 * early)


@pytest.mark.parametrize("k_w", [0.0, 1.0])
def test_small_angle_errors_follow_the_rings_linear_loop(k_w):
    """Uniform ring of 9 at R = 50 m, angles nudged by up to 0.01 rad: the real law's angles behind
    the inner loop (k_v = 0.6) follow the linear ring model to O(nudge²)."""
    n, radius, k_v = 9, 50.0, 0.6
    gaps = np.full(n, 2 * math.pi / n)
    rng = np.random.default_rng(4)
    nudge = rng.uniform(-0.01, 0.01, n)
    theta0 = np.cumsum(np.concatenate([[0.0], gaps[:-1]])) + nudge
    pos0 = radius * np.stack([np.cos(theta0), np.sin(theta0)], axis=1)
    t, pos = _law_with_inner_loop(pos0, gaps, radius, k_v, 6.0, k_w=k_w, dt=1e-2)
    theta = theta0 + np.angle(np.exp(1j * (np.arctan2(pos[..., 1], pos[..., 0]) - theta0)))
    x0 = np.concatenate([nudge, np.zeros(n), np.zeros(n)])  # the deviation from the goal's angles
    want = theta0 - nudge + _expm_t(theory.ring_angular_matrix(1.0, k_w, k_v, gaps), x0, t)[:, :n]
    assert np.abs(want - theta0).max() > 5e-3  # the angles do move
    np.testing.assert_allclose(theta, want, atol=2e-5)


def _discrete_swarm(pos0: np.ndarray, radius: float, k_v: float, ticks: int, feedforward: str,
                    hz: float = 100.0) -> np.ndarray:
    """N double integrators about a static target, each robot's `agents.law.step` at `hz` and the
    inner loop a = k_v (u - v) held over the tick, integrated exactly (p + v dt + a dt²/2): the
    scheme of agents/models.py in the world of world/model/dynamics.py. Returns positions (ticks + 1, N, 2)."""
    n = len(pos0)
    gap = 2 * math.pi / n
    goal = Goal(seq=0, t_ns=0, radius_m=radius, gap_next_rad=gap, gap_prev_rad=gap, k_r=1.0, k_theta=1.0,
                feedforward=feedforward, dob_tau_s=0.1)
    dt = 1.0 / hz
    pos, vel = pos0.astype(float).copy(), np.zeros_like(pos0, dtype=float)
    states = [initial_state() for _ in range(n)]
    out = [pos.copy()]
    for k in range(ticks):
        acc = np.empty_like(pos)
        for i in range(n):
            j, m = (i + 1) % n, (i - 1) % n
            sense = Sense(k, int(round(k * 1e9 / hz)), (-pos[i, 0], -pos[i, 1], -vel[i, 0], -vel[i, 1]),
                          (*(pos[j] - pos[i]), *(vel[j] - vel[i])), (*(pos[m] - pos[i]), *(vel[m] - vel[i])),
                          (0.0, 0.0))
            u, states[i] = step(sense, goal, states[i])
            acc[i] = k_v * (np.asarray(u) - vel[i])
        pos, vel = pos + dt * vel + 0.5 * dt * dt * acc, vel + dt * acc
        out.append(pos.copy())
    return np.array(out)


@pytest.mark.parametrize("feedforward,tau", [("known", None), ("dob", 0.1)])
def test_the_discrete_law_follows_the_one_tick_map(feedforward, tau):
    """The robot's own discrete law (agents.law.step at 100 Hz, known feed-forward or the observer)
    behind a sampled inner loop: a uniform radial offset's error is the one-tick map's, tick by tick
    (the first step starts v* at the current velocity, and the observer at 0)."""
    n, radius, k_v, ticks = 4, 20.0, 4.0, 800
    ang = 0.2 + np.arange(n) * 2 * math.pi / n
    pos0 = (radius + 2.0) * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    pos = _discrete_swarm(pos0, radius, k_v, ticks, feedforward)
    err = np.hypot(pos[..., 0], pos[..., 1]) - radius
    m = theory.sampled_mode_matrix(1.0, 2.0, k_v, 0.01, dob_tau_s=tau)
    x = np.array([2.0, 0.0, 0.0] if tau is None else [2.0, 0.0, 0.0, 0.0])  # after step 0: u = v = 0
    want = [x[0]]
    for _ in range(ticks):
        x = m @ x
        want.append(x[0])
    np.testing.assert_allclose(err, np.repeat(np.array(want)[:, None], n, axis=1), atol=1e-9)
