"""The linearised closed loop of the formation law on robots that are not points: pure functions.

The law (agents/law.py, docs/theory.md) makes a kinematic point's radial error obey
`e'' = -k_r² e - 2 k_r e'` and its ring of gap errors `e'' = -k_th² K e - (2 k_th K + k_w) e'`,
with `K = (I - S) P` and eigenvalues `mu` in [0, 2]. Every mode is thus one loop

    e'' = -a0 e - a1 e'         radial:  a0 = k_r²,        a1 = 2 k_r
                                angular: a0 = k_th² mu,    a1 = 2 k_th mu + k_w

closed through the law's integrator `v*` (the commanded velocity is `u = v*`, `v*' = -a0 e -
a1 e'`, with `e'` the robot's measured velocity). A double integrator tracks `u` with the
inner loop `v' = k_v (u - v)`: a lag `k_v / (s + k_v)` in that loop. Its state (e, v, u) gives

    s³ + k_v s² + k_v a1 s + k_v a0 = 0,

stable (Routh: all coefficients positive and k_v · k_v a1 > k_v a0) if and only if

    k_v > a0 / a1:    radial k_r / 2,    angular k_th² mu / (2 k_th mu + k_w).

At the critical gain the cubic is (s + k_v)(s² + a0): the mode oscillates at sqrt(a0) rad/s
without decay.

With the disturbance observer (`feedforward = "dob"`, `d' = (w - q)/tau` with w = v* the command
less d), the robot commands u = v* + d and the state is (e, v, v*, d):

    tau s⁴ + tau k_v s³ + k_v (1 + tau a1) s² + k_v (a1 + tau a0) s + k_v a0 = 0,

and Routh's last condition, the binding one, gives k_v > (a1 + tau a0)² / (a1 (1 + tau a1 + tau² a0)):
the observer integrates the velocity error the lag leaves, which is what makes it unstable for a
slow inner loop (it tends to a1, not a0/a1, as tau -> 0). The angular bound grows with mu (its derivative is k_th² k_w / (2 k_th mu + k_w)²),
so the ring's largest eigenvalue sets it, and it is k_th / 2 for every mode when k_w = 0.

The tick matters little: `sampled_mode_matrix` is the exact one-tick map of a robot that
samples e and e' at the tick and integrates v* by semi-implicit Euler as agents/law.py does,
with an inner loop that is itself sampled, its acceleration a_k = k_v (u_k - v_k) held over
the tick (`inner="sampled"`: zenform's robot, agents/models.py, in a world that integrates
a held acceleration exactly), or that runs continuously in the body with u_k held
(`inner="continuous"`: a velocity servo below the robot's tick). `sampled_critical_inner_gain`
finds where that map's spectral radius crosses 1 from below the continuous bound, and
`sampled_upper_inner_gain` where a sampled inner loop fails again for too high a gain
(about 2/dt: the inner loop's own Euler step).

No I/O and no zenform state here: numpy only, so docs, tests and `zenform info` can all use it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "LoopPoles", "angular_coefficients", "closed_loop_poles", "critical_inner_gain", "mode_critical_gain",
    "mode_matrix", "mode_polynomial", "p_matrix", "radial_coefficients", "ring_angular_matrix", "ring_matrix",
    "ring_modes", "sampled_critical_inner_gain", "sampled_mode_matrix", "sampled_radius",
    "sampled_ring_angular_matrix", "sampled_upper_inner_gain", "uniform_ring_modes",
]


# --- the ring -------------------------------------------------------------------------------------
def ring_matrix(gaps: Sequence[float]) -> np.ndarray:
    """K = (I - S) P of docs/theory.md ("The law as implemented") for goal gaps a*_i (gap i from slot i to slot i+1, CCW):
    `(S x)_i = x_{i+1}`, `P_ii = a*_{i-}/(a*_{i-} + a*_i)`, `P_{i,i-1} = -a*_i/(a*_{i-} + a*_i)`."""
    p = p_matrix(gaps)
    n = p.shape[0]
    return (np.eye(n) - np.roll(np.eye(n), 1, axis=1)) @ p  # S: row i has its 1 at i+1


def p_matrix(gaps: Sequence[float]) -> np.ndarray:
    """P of docs/theory.md: the law's dA_i = (P e)_i in the gap errors e_i = alpha_i+ - a*_i."""
    a = np.asarray(gaps, dtype=float)
    n = a.size
    if n < 2:
        raise ValueError(f"a ring needs at least 2 gaps, got {n}")
    prev = np.roll(a, 1)  # a*_{i-}
    p = np.zeros((n, n))
    idx = np.arange(n)
    p[idx, idx] = prev / (prev + a)
    p[idx, (idx - 1) % n] += -a / (prev + a)  # += : for N = 2, i-1 and i+1 are one robot
    return p


def ring_modes(gaps: Sequence[float]) -> np.ndarray:
    """The eigenvalues mu of K for these goal gaps, ascending (real, in [0, 2]; mu = 0 is the sum of
    the gaps, which never changes)."""
    mu = np.linalg.eigvals(ring_matrix(gaps))
    return np.sort(mu.real)


def uniform_ring_modes(n: int) -> np.ndarray:
    """The eigenvalues of K for a uniform ring of n robots: 1 - cos(2 pi m / n), m = 0..n-1, ascending."""
    if n < 2:
        raise ValueError(f"a ring needs at least 2 robots, got {n}")
    return np.sort(1.0 - np.cos(2.0 * np.pi * np.arange(n) / n))


# --- one mode -------------------------------------------------------------------------------------
def radial_coefficients(k_r: float) -> tuple[float, float]:
    """(a0, a1) of the radial loop: e'' = -k_r² e - 2 k_r e'."""
    return k_r * k_r, 2.0 * k_r


def angular_coefficients(k_theta: float, k_w: float, mu: float) -> tuple[float, float]:
    """(a0, a1) of the angular mode with eigenvalue mu of K: e'' = -k_th² mu e - (2 k_th mu + k_w) e'."""
    return k_theta * k_theta * mu, 2.0 * k_theta * mu + k_w


def mode_matrix(a0: float, a1: float, k_v: float | None, dob_tau_s: float | None = None) -> np.ndarray:
    """The mode's state matrix.

    Without an observer: (e, v) for a point (`k_v` None), (e, v, u) behind the inner loop
    `v' = k_v (u - v)`, with the law's `u' = -a0 e - a1 v`. With one (`dob_tau_s`), the law's u is
    v* + d with `v*' = -a0 e - a1 v` and `d' = (v* - v)/tau`: state (e, v*, d) for a point (whose
    v is u), (e, v, v*, d) behind the inner loop."""
    if dob_tau_s is None:
        if k_v is None:
            return np.array([[0.0, 1.0], [-a0, -a1]])
        return np.array([[0.0, 1.0, 0.0], [0.0, -k_v, k_v], [-a0, -a1, 0.0]])
    r = 1.0 / dob_tau_s
    if k_v is None:
        return np.array([[0.0, 1.0, 1.0], [-a0, -a1, -a1], [0.0, 0.0, -r]])
    return np.array([[0.0, 1.0, 0.0, 0.0], [0.0, -k_v, k_v, k_v], [-a0, -a1, 0.0, 0.0], [0.0, -r, r, 0.0]])


def mode_polynomial(a0: float, a1: float, k_v: float | None, dob_tau_s: float | None = None) -> np.ndarray:
    """The characteristic polynomial's coefficients, monic, highest power first: s² + a1 s + a0 for a
    point, s³ + k_v s² + k_v a1 s + k_v a0 behind the inner loop; with an observer, the point's times
    (s + 1/tau), and behind the inner loop s⁴ + k_v s³ + k_v (1/tau + a1) s² + k_v (a1/tau + a0) s +
    k_v a0/tau."""
    if dob_tau_s is None:
        if k_v is None:
            return np.array([1.0, a1, a0])
        return np.array([1.0, k_v, k_v * a1, k_v * a0])
    r = 1.0 / dob_tau_s
    if k_v is None:
        return np.polymul([1.0, a1, a0], [1.0, r])
    return np.array([1.0, k_v, k_v * (r + a1), k_v * (a1 * r + a0), k_v * a0 * r])


def mode_critical_gain(a0: float, a1: float, dob_tau_s: float | None = None) -> float:
    """The inner gain below which the mode is unstable: a0 / a1 without an observer,
    (a1 + tau a0)² / (a1 (1 + tau a1 + tau² a0)) with one. 0 for a mode with a0 = 0 (neutral, not
    unstable, for every k_v > 0)."""
    if a0 <= 0.0:
        return 0.0
    if a1 <= 0.0:
        return math.inf
    if dob_tau_s is None:
        return a0 / a1
    tau = dob_tau_s
    return (a1 + tau * a0) ** 2 / (a1 * (1.0 + tau * a1 + tau * tau * a0))


# --- the whole swarm ------------------------------------------------------------------------------
def _mus(gaps: Sequence[float] | None, n: int | None) -> np.ndarray:
    if gaps is not None:
        return ring_modes(gaps)
    if n is None:
        raise ValueError("give the goal gaps or the robot count")
    return uniform_ring_modes(n) if n >= 2 else np.zeros(0)


def _modes(k_r: float, k_theta: float, k_w: float, gaps: Sequence[float] | None,
           n: int | None) -> list[tuple[float, float]]:
    """(a0, a1) of the radial loop and of each distinct ring mode with mu > 0."""
    mus = np.unique(np.round(_mus(gaps, n), 12))
    return [radial_coefficients(k_r)] + [angular_coefficients(k_theta, k_w, float(mu)) for mu in mus if mu > 1e-12]


def critical_inner_gain(k_r: float, k_theta: float, k_w: float, *, gaps: Sequence[float] | None = None,
                        n: int | None = None, dt: float | None = None, dob_tau_s: float | None = None) -> float:
    """The double integrator's critical inner gain k_v*: the swarm's linearised loop is stable for
    k_v > k_v* and has a growing mode below it. Without an observer, the largest of the radial
    k_r / 2 and, over the ring's modes mu (of `gaps`, or of a uniform ring of n),
    k_th² mu / (2 k_th mu + k_w); with one (`dob_tau_s`), the largest `mode_critical_gain`.

    With `dt`, that of zenform's robot at that tick (`inner="sampled"`), mode by mode."""
    modes = _modes(k_r, k_theta, k_w, gaps, n)
    if dt is None:
        return max(mode_critical_gain(a0, a1, dob_tau_s) for a0, a1 in modes)
    return max(sampled_critical_inner_gain(a0, a1, dt, dob_tau_s=dob_tau_s) for a0, a1 in modes)


@dataclass(frozen=True)
class LoopPoles:
    """The linearised closed loop's poles (1/s): the radial loop's, and each ring mode's."""

    radial: np.ndarray  # (2,) for a point, (3,) behind the inner loop
    mus: np.ndarray  # (M,) the ring's eigenvalues mu, ascending
    angular: np.ndarray  # (M, 2) or (M, 3): mode m's poles

    def slowest_rate(self) -> float:
        """The smallest decay rate -Re(s) over the radial poles and the angular poles of modes with
        mu > 0 (the mu = 0 mode is the sum of the gaps: fixed). Negative: a mode grows."""
        rates = [-self.radial.real.max()]
        rates += [-row.real.max() for mu, row in zip(self.mus, self.angular, strict=True) if mu > 1e-12]
        return float(min(rates))


def closed_loop_poles(k_r: float, k_theta: float, k_w: float, k_v: float | None, *,
                      gaps: Sequence[float] | None = None, n: int | None = None,
                      dob_tau_s: float | None = None) -> LoopPoles:
    """The poles of every mode: a point (`k_v` None) or a double integrator with inner gain k_v,
    with the disturbance observer of time constant `dob_tau_s` or without."""
    mus = _mus(gaps, n)
    radial = np.roots(mode_polynomial(*radial_coefficients(k_r), k_v, dob_tau_s))
    order = len(mode_polynomial(1.0, 1.0, k_v, dob_tau_s)) - 1
    angular = np.array([np.sort_complex(np.roots(mode_polynomial(*angular_coefficients(k_theta, k_w, mu), k_v,
                                                                 dob_tau_s)))
                        for mu in mus]).reshape(len(mus), order)
    return LoopPoles(np.sort_complex(radial), mus, angular)


def ring_angular_matrix(k_theta: float, k_w: float, k_v: float | None, gaps: Sequence[float],
                        dob_tau_s: float | None = None) -> np.ndarray:
    """The whole ring's linearised angular loop about the goal, in each robot's angle about the
    target (not in the gaps), theta the angles' deviation from a goal configuration, and the gap
    errors e = (S - I) theta. Each robot's law integrates its commanded angular rate w (u_th / R)
    as w' = k_th² (P e)_i + 2 k_th (P e')_i - k_w omega_i. State (theta, omega) for points,
    (theta, omega, w) behind the inner loop omega' = k_v (w - omega); with the observer,
    (theta, w, d) for points and (theta, omega, w, d) behind the inner loop, the robot's rate being
    w + d and d' = (w - omega)/tau. Its eigenvalues are those of every mode of P (I - S), which has
    K's spectrum; mu = 0 is the rigid rotation of the whole formation."""
    p = p_matrix(gaps)
    n = p.shape[0]
    s_minus_i = np.roll(np.eye(n), 1, axis=1) - np.eye(n)  # (S - I): row i has -1 at i, +1 at i+1
    pos = k_theta * k_theta * p @ s_minus_i  # w' = pos @ theta + vel @ omega
    vel = 2.0 * k_theta * p @ s_minus_i - k_w * np.eye(n)
    z, one = np.zeros((n, n)), np.eye(n)
    if dob_tau_s is None:
        if k_v is None:
            return np.block([[z, one], [pos, vel]])
        return np.block([[z, one, z], [z, -k_v * one, k_v * one], [pos, vel, z]])
    r = one / dob_tau_s
    if k_v is None:  # omega = w + d
        return np.block([[z, one, one], [pos, vel, vel], [z, z, -r]])
    return np.block([[z, one, z, z], [z, -k_v * one, k_v * one, k_v * one], [pos, vel, z, z], [z, -r, r, z]])


# --- the tick -------------------------------------------------------------------------------------
def _expm(m: np.ndarray) -> np.ndarray:
    """exp(m) by scaling and squaring of a Taylor series (small matrices; no scipy)."""
    norm = float(np.abs(m).sum(axis=1).max()) if m.size else 0.0
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    a = m / (2.0 ** squarings)
    out, term = np.eye(m.shape[0]), np.eye(m.shape[0])
    for j in range(1, 20):
        term = term @ a / j
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def sampled_mode_matrix(a0: float, a1: float, k_v: float, dt: float, inner: str = "sampled",
                        dob_tau_s: float | None = None) -> np.ndarray:
    """The exact one-tick map of one mode, state (e_k, v_k, u_k) just after the robot's step k, or
    (e_k, v_k, v*_k, d_k) with the observer (u_k = v*_k + d_k).

    At tick k the robot measures e_k and v_k, integrates v* by semi-implicit Euler
    (v*_k = v*_{k-1} + dt (-a0 e_k - a1 v_k), as agents/law.py), and with the observer first
    d_k = d_{k-1} + dt (v*_{k-1} - v_k)/tau (the command held since, less d, against the velocity
    it gave). The world holds the robot's output over the tick. `inner="sampled"`: the robot sends
    a_k = k_v (u_k - v_k) and the world integrates it exactly (agents/models.py, world/model/dynamics.py);
    `inner="continuous"`: the body's velocity loop v' = k_v (u_k - v) runs within the tick."""
    return _sampled_map(np.array([[a0]]), np.array([[a1]]), k_v, dt, inner, dob_tau_s)


def sampled_ring_angular_matrix(k_theta: float, k_w: float, k_v: float, gaps: Sequence[float], dt: float,
                                inner: str = "sampled", dob_tau_s: float | None = None) -> np.ndarray:
    """`ring_angular_matrix`'s one-tick map: state (theta, omega, w) of every robot (and d with the
    observer) just after the robots' step, as `sampled_mode_matrix` for each mode."""
    p = p_matrix(gaps)
    n = p.shape[0]
    s_minus_i = np.roll(np.eye(n), 1, axis=1) - np.eye(n)
    pos = k_theta * k_theta * p @ s_minus_i
    vel = 2.0 * k_theta * p @ s_minus_i - k_w * np.eye(n)
    return _sampled_map(-pos, -vel, k_v, dt, inner, dob_tau_s)


def _sampled_map(a0: np.ndarray, a1: np.ndarray, k_v: float, dt: float, inner: str,
                 dob_tau_s: float | None) -> np.ndarray:
    """The one-tick map of n coupled modes whose law is u' = -a0 e - a1 v ((n, n) each): state
    (e, v, u) or (e, v, v*, d), n-vectors each."""
    if inner == "continuous":
        aug = np.zeros((3, 3))
        aug[:2, :2] = [[0.0, 1.0], [0.0, -k_v]]
        aug[:2, 2] = [0.0, k_v]
        ex = _expm(aug * dt)
        phi, gamma = ex[:2, :2], ex[:2, 2]
    elif inner == "sampled":
        phi = np.array([[1.0, dt - 0.5 * dt * dt * k_v], [0.0, 1.0 - dt * k_v]])
        gamma = np.array([0.5 * dt * dt * k_v, dt * k_v])
    else:
        raise ValueError(f"inner must be 'continuous' or 'sampled', got {inner!r}")
    n = a0.shape[0]
    one = np.eye(n)
    blocks = 3 if dob_tau_s is None else 4
    command = np.zeros((1, blocks))  # u_k = v*_k (+ d_k) as a row of blocks
    command[0, 2:] = 1.0
    plant = np.zeros((2, blocks))  # (e, v)_{k+1} over the state at k, per block
    plant[:, :2] = phi
    plant += np.outer(gamma, command[0])
    big = np.kron(plant, one)  # (2n, blocks n)
    out = np.zeros((blocks * n, blocks * n))
    out[:2 * n] = big
    out[2 * n:3 * n] = -dt * (a0 @ big[:n] + a1 @ big[n:2 * n])
    out[2 * n:3 * n, 2 * n:3 * n] += one
    if dob_tau_s is not None:
        r = dt / dob_tau_s
        out[3 * n:] = -r * big[n:2 * n]
        out[3 * n:, 2 * n:3 * n] += r * one
        out[3 * n:, 3 * n:] += one
    return out


def sampled_radius(a0: float, a1: float, k_v: float, dt: float, inner: str = "sampled",
                   dob_tau_s: float | None = None) -> float:
    """The spectral radius of the mode's one-tick map: below 1, its errors decay."""
    return float(np.abs(np.linalg.eigvals(sampled_mode_matrix(a0, a1, k_v, dt, inner, dob_tau_s))).max())


def _bisect(stable_above: bool, lo: float, hi: float, radius, tol: float) -> float:
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if (radius(mid) > 1.0) == stable_above:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def sampled_upper_inner_gain(a0: float, a1: float, dt: float, dob_tau_s: float | None = None,
                             rel_tol: float = 1e-9) -> float:
    """The inner gain above which a sampled inner loop (`inner="sampled"`) makes the mode unstable
    again: just under 2/dt, where the inner loop's own step v_{k+1} = (1 - k_v dt) v_k + ... fails."""
    def radius(k_v: float) -> float:
        return sampled_radius(a0, a1, k_v, dt, "sampled", dob_tau_s)

    lo, hi = 1.0 / dt, 2.5 / dt
    if not (radius(lo) < 1.0 < radius(hi)):
        raise ValueError(f"no crossing between {lo:g} and {hi:g} 1/s at dt = {dt:g} s")
    return _bisect(False, lo, hi, radius, rel_tol * hi)


def sampled_critical_inner_gain(a0: float, a1: float, dt: float, inner: str = "sampled",
                                dob_tau_s: float | None = None, rel_tol: float = 1e-9) -> float:
    """The inner gain below which the sampled mode's one-tick map has spectral radius > 1 (by
    bisection about the continuous `mode_critical_gain`, which it approaches as dt -> 0)."""
    def radius(k_v: float) -> float:
        return sampled_radius(a0, a1, k_v, dt, inner, dob_tau_s)

    k_c = mode_critical_gain(a0, a1, dob_tau_s)
    if k_c <= 0.0:
        return 0.0
    lo, hi = 0.25 * k_c, 4.0 * k_c
    if not (radius(lo) > 1.0 > radius(hi)):
        raise ValueError(f"no crossing between {lo:g} and {hi:g} 1/s at dt = {dt:g} s")
    return _bisect(True, lo, hi, radius, rel_tol * k_c)
