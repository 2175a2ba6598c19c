"""The world's physics: disturbance fields, and one integration step per robot model.

- point: `r' = u + g(r, t)`, u = (vx, vy) m/s (`step`).
- unicycle: the body is (x, y, θ) with inputs (v, ω); the world keeps its reference point
  p = axle + l (cos θ, sin θ), which moves at `p' = M(θ)(v, ω) + g(p, t)`, θ' = ω, with
  M(θ)(v, ω) = (v cos θ - l ω sin θ, v sin θ + l ω cos θ); g is a velocity, added to the
  translational velocity and evaluated at p (`unicycle_step`).
- double integrator: (p, v) with input a: `p' = v`, `v' = a + g(p, t)`, g read as an
  acceleration in m/s² (`double_integrator_step`).

Each tick holds its input (zero-order hold) and is integrated with classical RK4. The
world saturates the inputs at the model's limits first (`saturate`). Everything here is
vectorised over robots (no Python loop per robot) and pure: randomness comes only from
the generator passed to `build_disturbance`. The target's motion, a function of the
scenario alone, is `world.scenario.target`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from world.scenario.specs import (
    DisturbanceSpec,
    DoubleIntegratorModel,
    ModelSpec,
    RandomDisturbance,
    SinusoidDisturbance,
    UnicycleModel,
    VortexDisturbance,
    WindDisturbance,
)

# A disturbance field: positions (N, 2) m and time s -> velocities (N, 2) m/s.
Field = Callable[[np.ndarray, float], np.ndarray]

RANDOM_COMPONENTS = 4  # sinusoids per robot and axis in a `random` disturbance


# --- disturbances -------------------------------------------------------------------------


class Disturbance:
    """The sum of a scenario's disturbances as one field g(pos, t) -> (N, 2) m/s.

    Per-robot phases and weights are drawn once, here, from the given generator, so
    the field itself is deterministic. Every time-only part is a sum of sinusoids
    whose frequencies are shared by all robots, so with sin(ωt + φ) = sin ωt cos φ +
    cos ωt sin φ it becomes M scalar sines of t times fixed basis fields: M scaled
    additions per evaluation instead of N·M trig calls. They are summed elementwise in
    one fixed order (see `__init__`), not as a matrix-vector product: BLAS kernels
    (which OpenBLAS picks by the CPU, or OPENBLAS_CORETYPE) round differently, IEEE
    elementwise arithmetic does not. `position_dependent` is False unless a vortex is present, which
    lets `step` skip an evaluation.
    """

    def __init__(self, specs: Sequence[DisturbanceSpec], count: int, rng: np.random.Generator) -> None:
        self.count = count
        self.specs = tuple(specs)
        wind = np.zeros(2)
        columns: list[np.ndarray] = []  # each (N, 2): a basis field
        omegas: list[float] = []  # column j is scaled by sin(omega_j t + shift_j)
        shifts: list[float] = []
        self._vortices: list[tuple[np.ndarray, float, float]] = []

        def add(column: np.ndarray, omega: float, shift: float) -> None:
            columns.append(column)
            omegas.append(omega)
            shifts.append(shift)

        for spec in self.specs:
            if isinstance(spec, WindDisturbance):
                wind += spec.velocity_mps
            elif isinstance(spec, SinusoidDisturbance):
                # g_i = A (cos(ωt + φ_i), sin(ωt + φ_i)) = A R(ωt) e_i
                phase = rng.uniform(0.0, 2.0 * math.pi, size=count)
                e = spec.amplitude_mps * np.stack([np.cos(phase), np.sin(phase)], axis=1)
                omega = 2.0 * math.pi * spec.frequency_hz
                add(e, omega, 0.5 * math.pi)  # × cos ωt
                add(np.stack([-e[:, 1], e[:, 0]], axis=1), omega, 0.0)  # × sin ωt
            elif isinstance(spec, RandomDisturbance):
                shape = (count, 2, RANDOM_COMPONENTS)
                freq = rng.uniform(0.05 * spec.max_frequency_hz, spec.max_frequency_hz,
                                   size=(2, RANDOM_COMPONENTS))
                phase = rng.uniform(0.0, 2.0 * math.pi, size=shape)
                w = rng.uniform(0.2, 1.0, size=shape)
                # Weights summing to 1 bound each axis by A/√2, hence |g_i| <= A exactly.
                w *= (spec.amplitude_mps / math.sqrt(2.0)) / w.sum(axis=2, keepdims=True)
                for axis in (0, 1):
                    for k in range(RANDOM_COMPONENTS):
                        omega = 2.0 * math.pi * freq[axis, k]
                        for shift, part in ((0.0, np.cos), (0.5 * math.pi, np.sin)):
                            column = np.zeros((count, 2))
                            column[:, axis] = w[:, axis, k] * part(phase[:, axis, k])
                            add(column, omega, shift)
            elif isinstance(spec, VortexDisturbance):
                self._vortices.append((np.array(spec.centre_m, dtype=float), spec.strength_mps,
                                       spec.core_radius_m))
            else:
                raise TypeError(f"not a disturbance spec: {spec!r}")
        # g(t) = Σ_j sin(ω_j t + shift_j) basis_j, in one fixed order: the fields with both axes
        # in the order added, then each axis of the one-axis fields (a random disturbance's) in
        # the order added, then the wind. Summed elementwise, not as a matrix-vector product.
        self._full: list[tuple[float, float, np.ndarray]] = []
        self._axis: list[tuple[float, float, int, np.ndarray]] = []
        for column, omega, shift in zip(columns, omegas, shifts, strict=True):
            used = [axis for axis in (0, 1) if column[:, axis].any()]
            if len(used) == 2:
                self._full.append((omega, shift, np.ascontiguousarray(column)))
            elif used:
                self._axis.append((omega, shift, used[0], np.ascontiguousarray(column[:, used[0]])))
        self._wind = np.tile(wind, (count, 1)) if wind.any() else None  # (N, 2): adding a (2,) row broadcast is slow
        self.position_dependent = bool(self._vortices)
        self.empty = not self._full and not self._axis and self._wind is None and not self._vortices

    def __call__(self, pos: np.ndarray, t_s: float) -> np.ndarray:
        """The field at each robot's position at time `t_s`: (N, 2) m/s added to its commanded velocity."""
        if pos.shape != (self.count, 2):
            raise ValueError(f"expected positions of shape ({self.count}, 2), got {pos.shape}")
        g = np.zeros((self.count, 2))
        # math.sin: the C library's sine (numpy's float64 np.sin gives the same bits)
        scratch = np.empty((self.count, 2)) if self._full else None
        for omega, shift, field in self._full:
            g += np.multiply(field, math.sin(omega * t_s + shift), out=scratch)
        if self._axis:
            axes = np.zeros((2, self.count))
            column_scratch = np.empty(self.count)
            for omega, shift, axis, column in self._axis:
                axes[axis] += np.multiply(column, math.sin(omega * t_s + shift), out=column_scratch)
            g += axes.T
        if self._wind is not None:
            g += self._wind
        for centre, strength, core in self._vortices:
            dx, dy = pos[:, 0] - centre[0], pos[:, 1] - centre[1]
            # strength * 2(d/c)/(1 + (d/c)²) along e_θ, written without dividing by d
            scale = 2.0 * strength * core / (core * core + dx * dx + dy * dy)
            g[:, 0] -= scale * dy
            g[:, 1] += scale * dx
        return g


def build_disturbance(specs: Sequence[DisturbanceSpec], count: int, rng: np.random.Generator) -> Disturbance:
    """The scenario's summed disturbance field; pass `scenario.rng("disturbance")`."""
    return Disturbance(specs, count, rng)


# --- integration --------------------------------------------------------------------------


def velocity(pos: np.ndarray, u: np.ndarray, t_s: float, g: Field | None = None) -> np.ndarray:
    """The body velocity u + g(pos, t) (N, 2) m/s: what the sensors see. A new array."""
    if g is None or getattr(g, "empty", False):
        return np.array(u, dtype=float)
    return u + g(pos, t_s)


def step(pos: np.ndarray, u: np.ndarray, t_s: float, dt_s: float, g: Field | None = None) -> np.ndarray:
    """Positions after one tick of r' = u + g(r, t), u held over the tick (zero-order hold).

    Classical RK4. Without a disturbance this is exact (pos + u dt); for a field that
    ignores position, RK4's two midpoint evaluations coincide, so one is skipped.
    """
    if g is None or getattr(g, "empty", False):
        return pos + u * dt_s
    half = 0.5 * dt_s
    if not getattr(g, "position_dependent", True):
        g_mid = g(pos, t_s + half)
        return pos + dt_s * (u + (g(pos, t_s) + 4.0 * g_mid + g(pos, t_s + dt_s)) / 6.0)
    k1 = u + g(pos, t_s)
    k2 = u + g(pos + half * k1, t_s + half)
    k3 = u + g(pos + half * k2, t_s + half)
    k4 = u + g(pos + dt_s * k3, t_s + dt_s)
    return pos + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


# --- robot models other than points -------------------------------------------------------


def _field(g: Field | None, pos: np.ndarray, t_s: float) -> np.ndarray | float:
    """g(pos, t), or 0.0 without a disturbance."""
    if g is None or getattr(g, "empty", False):
        return 0.0
    return g(pos, t_s)


def saturate(model: ModelSpec, u: np.ndarray) -> np.ndarray:
    """The inputs (N, 2) an actuator can apply: a unicycle's |v| and |ω| clipped at its limits, a
    double integrator's acceleration scaled down to |a| <= its limit (direction kept); a point's
    `u` as it is. Inputs within the limits come back unchanged, bit for bit."""
    if isinstance(model, UnicycleModel):
        out = np.empty_like(u)
        np.clip(u[:, 0], -model.max_speed_mps, model.max_speed_mps, out=out[:, 0])
        np.clip(u[:, 1], -model.max_turn_rate_rad_s, model.max_turn_rate_rad_s, out=out[:, 1])
        return out
    if isinstance(model, DoubleIntegratorModel):
        norm = np.hypot(u[:, 0], u[:, 1])
        over = norm > model.max_accel_mps2
        if not over.any():
            return u.copy()
        out = u.copy()
        out[over] *= (model.max_accel_mps2 / norm[over])[:, None]
        return out
    return u


def unicycle_reference_velocity(heading: np.ndarray, u: np.ndarray, offset_m: float) -> np.ndarray:
    """M(θ)(v, ω): the velocity (N, 2) of the point `offset_m` ahead of the axle, m/s."""
    c, s = np.cos(heading), np.sin(heading)
    v, w = u[:, 0], offset_m * u[:, 1]
    return np.stack([v * c - w * s, v * s + w * c], axis=1)


def unicycle_inputs(heading: np.ndarray, vel: np.ndarray, offset_m: float) -> np.ndarray:
    """M(θ)⁻¹: the inputs (v, ω) (N, 2) that move the reference point at `vel` (N, 2)."""
    c, s = np.cos(heading), np.sin(heading)
    vx, vy = vel[:, 0], vel[:, 1]
    return np.stack([c * vx + s * vy, (c * vy - s * vx) / offset_m], axis=1)


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Angles into [-π, π]; those already there are returned unchanged, bit for bit."""
    out = np.array(theta, dtype=float)
    far = np.abs(out) > math.pi
    if far.any():
        out[far] = np.mod(out[far] + math.pi, 2.0 * math.pi) - math.pi
    return out


def unicycle_step(pos: np.ndarray, heading: np.ndarray, u: np.ndarray, offset_m: float, t_s: float, dt_s: float,
                  g: Field | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Reference points and headings after one tick of p' = M(θ)(v, ω) + g(p, t), θ' = ω, with
    (v, ω) = `u` held (RK4; θ is linear in t, so its stages are exact)."""
    half = 0.5 * dt_s
    w = u[:, 1]
    th_mid, th_end = heading + half * w, heading + dt_s * w
    m0 = unicycle_reference_velocity(heading, u, offset_m)
    m_mid = unicycle_reference_velocity(th_mid, u, offset_m)
    m_end = unicycle_reference_velocity(th_end, u, offset_m)
    if g is not None and not getattr(g, "empty", False) and getattr(g, "position_dependent", True):
        k1 = m0 + g(pos, t_s)
        k2 = m_mid + g(pos + half * k1, t_s + half)
        k3 = m_mid + g(pos + half * k2, t_s + half)
        k4 = m_end + g(pos + dt_s * k3, t_s + dt_s)
        new = pos + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    else:  # g of time alone (or none): its two midpoint stages coincide
        g0, g_mid, g1 = _field(g, pos, t_s), _field(g, pos, t_s + half), _field(g, pos, t_s + dt_s)
        new = pos + (dt_s / 6.0) * (m0 + 4.0 * m_mid + m_end + (g0 + 4.0 * g_mid + g1))
    return new, wrap_angle(th_end)


def double_integrator_step(pos: np.ndarray, vel: np.ndarray, a: np.ndarray, t_s: float, dt_s: float,
                           g: Field | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities after one tick of p' = v, v' = a + g(p, t), with `a` held (RK4;
    exact without a disturbance: p + v dt + a dt²/2, v + a dt)."""
    if g is None or getattr(g, "empty", False):
        return pos + dt_s * vel + (0.5 * dt_s * dt_s) * a, vel + dt_s * a
    half = 0.5 * dt_s
    k1p, k1v = vel, a + g(pos, t_s)
    k2p = vel + half * k1v
    k2v = a + g(pos + half * k1p, t_s + half)
    k3p = vel + half * k2v
    k3v = a + g(pos + half * k2p, t_s + half)
    k4p = vel + dt_s * k3v
    k4v = a + g(pos + dt_s * k3p, t_s + dt_s)
    return (pos + (dt_s / 6.0) * (k1p + 2.0 * k2p + 2.0 * k3p + k4p),
            vel + (dt_s / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v))
