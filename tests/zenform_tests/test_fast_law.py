"""The `fast` executor's law is the robot's law: the same random senses through both, equal to 1e-12.

`_Group.law` (every robot of a point at once, over numpy: `agents.law.step_xp`) against
`agents.law.step` (the robot's own scalar step) on sequences of senses drawn at random: one,
two (one neighbour sensed twice, with noise: the N = 2 wrap), three and forty robots; angle
wraps, a robot on the target, missing neighbours, speed saturation, every feed-forward mode,
omega0 and k_w, repeated, out-of-order and late senses, values too large to send (the hold).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.law import LawState, initial_state, step
from protocol.messages import Sense
from tests.conftest import SCENARIOS
from world import load_scenario, parse_scenario
from zenform.study.fast import _Group

TWO_PI = 2.0 * math.pi
TOL = 1e-12
BASE = load_scenario(SCENARIOS / "uniform_circle.toml").to_dict()
# the time from one sense to the next: a tick, a repeat, out of order, late (restart), far back (restart)
DT_NS = (10_000_000, 10_000_000, 10_000_000, 0, -4_000_000, 1_500_000_000, -70_000_000_000)


def _scenario(n: int, mode: str, omega0: float, k_w: float, limit: float, spiral: bool, gains: tuple[float, float]):
    formation = {"kind": "spiral", "a_m": 50.0, "b_m_per_rad": 10.0} if spiral else {"kind": "uniform", "radius_m": 50.0}
    control = {"k_r": gains[0], "k_theta": gains[1], "k_w": k_w, "omega0": omega0, "feedforward": mode,
               "dob_tau_s": 0.2, "max_speed_mps": limit}
    return parse_scenario({**BASE, "robots": {**BASE["robots"], "count": n}, "formation": formation,
                           "control": control}, "test")


def _senses(rng: np.random.Generator, n: int, scale: float, on_target: bool, huge: bool):
    """Per robot (target, next, prev, target_vel) as fast holds them: (N, 4) x 3 and (N, 2); NaN = not sensed."""
    theta = rng.uniform(-math.pi, math.pi, n)
    rho = rng.uniform(0.5, 2.0, n) * scale
    if on_target:
        rho[rng.random(n) < 0.5] = rng.choice([0.0, 1e-8, 5e-7])
    me = np.stack([rho * np.cos(theta), rho * np.sin(theta)], axis=1)  # me minus target
    vel = rng.normal(0.0, 2.0, (n, 2))
    rel_t = np.concatenate([-me, rng.normal(0.0, 2.0, (n, 2)) - vel], axis=1)

    def neighbour(offset: np.ndarray) -> np.ndarray:
        r = rng.uniform(0.5, 2.0, n) * scale
        pos = np.stack([r * np.cos(theta + offset), r * np.sin(theta + offset)], axis=1)
        return np.concatenate([pos - me, rng.normal(0.0, 2.0, (n, 2)) - vel], axis=1)

    # CCW offsets beyond [0, 2π) on purpose: the angle wraps past my ray
    rel_n = neighbour(rng.uniform(-0.6, TWO_PI + 0.6, n))
    if n == 2:  # the other robot is both neighbours, each measured with its own noise
        rel_p = rel_n + np.concatenate([rng.normal(0.0, 0.05, (n, 2)), rng.normal(0.0, 0.02, (n, 2))], axis=1)
    else:
        rel_p = neighbour(-rng.uniform(-0.6, TWO_PI + 0.6, n))
    if n == 1:
        rel_n[:], rel_p[:] = math.nan, math.nan
    else:
        rel_n[rng.random(n) < 0.1] = math.nan
        rel_p[rng.random(n) < 0.1] = math.nan
    if huge:  # beyond what a message may carry once multiplied out: the robot holds its command
        rel_t[rng.random(n) < 0.3, :2] *= 1e7
    tv = rng.normal(0.0, 1.0, (n, 2))
    return rel_t, rel_n, rel_p, tv


def _opt(row: np.ndarray) -> tuple[float, float, float, float] | None:
    return None if math.isnan(row[0]) else (float(row[0]), float(row[1]), float(row[2]), float(row[3]))


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=TOL, abs_tol=TOL)


def _same(where: str, fast_vec, law_vec) -> None:
    assert _close(float(fast_vec[0]), law_vec[0]) and _close(float(fast_vec[1]), law_vec[1]), \
        (where, tuple(fast_vec), law_vec)


@settings(max_examples=120, deadline=None)
@given(n=st.sampled_from([1, 2, 2, 3, 40]), mode=st.sampled_from(["known", "dob", "none"]),
       omega0=st.sampled_from([0.0, 0.15, -0.3]), k_w=st.sampled_from([0.0, 0.4]),
       limit=st.sampled_from([0.0, 0.0, 0.5, 3.0]), spiral=st.booleans(),
       gains=st.tuples(st.floats(0.2, 3.0), st.floats(0.2, 3.0)),
       scale=st.sampled_from([1.0, 50.0, 300.0]), on_target=st.booleans(), huge=st.booleans(),
       ticks=st.integers(1, 8), seed=st.integers(0, 2**32 - 1))
def test_fast_law_is_the_robot_law(n, mode, omega0, k_w, limit, spiral, gains, scale, on_target, huge, ticks, seed):
    sc = _scenario(n, mode, omega0, k_w, limit, spiral, gains)
    goals = sc.goals()
    group = _Group([sc])
    states: list[LawState] = [initial_state() for _ in range(n)]
    rng = np.random.default_rng(seed)
    t_ns = rng.integers(0, 10**12, n)
    for k in range(ticks):
        t_ns = t_ns + rng.choice(DT_NS, n)
        rel_t, rel_n, rel_p, tv = _senses(rng, n, scale, on_target and k % 2 == 0, huge and k == ticks - 1)
        get = rng.random(n) < 0.9
        u_fast = group.law(get[None], rel_t[None], rel_n[None], rel_p[None], t_ns[None].astype(np.int64), tv[None])
        for i in np.flatnonzero(get):
            sense = Sense(tick=k, t_ns=int(t_ns[i]), target=tuple(float(x) for x in rel_t[i]),
                          next=_opt(rel_n[i]), prev=_opt(rel_p[i]), target_vel=(float(tv[i, 0]), float(tv[i, 1])))
            u, states[i] = step(sense, goals[i], states[i])
            where = f"tick {k} robot {i}"
            _same(f"{where} u", u_fast[0, i], u)
        for i, s in enumerate(states):
            where = f"tick {k} robot {i} state"
            _same(f"{where} vstar", group.vstar[0, i], s.vstar)
            _same(f"{where} d", group.d[0, i], s.d)
            _same(f"{where} w", group.w[0, i], s.w)
            _same(f"{where} u", group.lu[0, i], s.u)
            assert bool(group.has_t[0, i]) == (s.t_ns is not None), where
            if s.t_ns is not None:
                assert int(group.t_ns[0, i]) == s.t_ns, where
