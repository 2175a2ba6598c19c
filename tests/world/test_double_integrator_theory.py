"""The double-integrator swarm of the real world (world.model.sim.reference_run: the world's physics and
each robot's own law and inner loop, in one process) against world.model.theory's linearised loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from world.model import theory
from world.model.sim import reference_run
from world.scenario.file import parse_scenario

N = 4
R = 20.0
HZ = 100.0
OFFSET = 2.0  # every robot this far beyond its goal radius, evenly spaced: a pure radial mode


def _scenario(k_v: float, duration_s: float, feedforward: str = "known", offset: float = OFFSET):
    ang = 0.3 + np.arange(N) * 2 * math.pi / N
    xy = [[(R + offset) * math.cos(a), (R + offset) * math.sin(a)] for a in ang]
    return parse_scenario({
        "name": "di-theory", "seed": 1, "duration_s": duration_s, "tick_hz": HZ, "mode": "lockstep",
        "robots": {"count": N, "initial": {"kind": "points", "xy": xy}, "model": "double_integrator",
                   "max_accel_mps2": 1000.0, "inner_gain_per_s": k_v},
        "formation": {"kind": "uniform", "radius_m": R},
        "control": {"k_r": 1.0, "k_theta": 1.0, "feedforward": feedforward, "dob_tau_s": 0.1},
        "target": {"kind": "static", "position_m": [0.0, 0.0]},
    })


def _radial_error(sim) -> np.ndarray:
    return np.hypot(sim.pos[:, 0], sim.pos[:, 1]) - R


def _predicted(k_v: float, ticks: int, tau: float | None = None) -> float:
    m = theory.sampled_mode_matrix(1.0, 2.0, k_v, 1.0 / HZ, dob_tau_s=tau)
    x0 = np.zeros(m.shape[0])
    x0[0] = OFFSET  # at rest: the first step starts v* at the current velocity, 0
    return float((np.linalg.matrix_power(m, ticks) @ x0)[0])


@pytest.mark.parametrize("k_v,feedforward,tau", [(4.0, "known", None), (0.8, "known", None), (4.0, "dob", 0.1),
                                                 (1.5, "dob", 0.1)])
def test_the_radial_error_is_the_one_tick_maps(k_v, feedforward, tau):
    """Every robot 2 m out on a uniform ring: the real world's radial error is the linear one-tick
    map's, at 0.5 s and 3 s, to 1e-9 m (by symmetry the mode is exactly linear). With the observer,
    k_v = 1.5 /s is below its bound (1.82 /s) and the error grows, as the map says."""
    for seconds in (0.5, 3.0):
        _, sim = reference_run(_scenario(k_v, seconds, feedforward))
        ticks = int(round(seconds * HZ))
        np.testing.assert_allclose(_radial_error(sim), _predicted(k_v, ticks, tau), atol=1e-9)


def _nudged(k_v: float, duration_s: float, k_w: float, hz: float, seed: int = 5):
    """N robots on their uniform ring, each nudged by up to 0.05 m radially and 0.005 rad in angle."""
    rng = np.random.default_rng(seed)
    dr, dth = rng.uniform(-0.05, 0.05, N), rng.uniform(-0.005, 0.005, N)
    ang = 0.3 + np.arange(N) * 2 * math.pi / N
    xy = [[(R + r) * math.cos(a + t), (R + r) * math.sin(a + t)] for r, a, t in zip(dr, ang, dth, strict=True)]
    sc = parse_scenario({
        "name": "di-theory", "seed": 1, "duration_s": duration_s, "tick_hz": hz, "mode": "lockstep",
        "robots": {"count": N, "initial": {"kind": "points", "xy": xy}, "model": "double_integrator",
                   "max_accel_mps2": 1000.0, "inner_gain_per_s": k_v},
        "formation": {"kind": "uniform", "radius_m": R},
        "control": {"k_r": 1.0, "k_theta": 1.0, "k_w": k_w, "feedforward": "known"},
        "target": {"kind": "static", "position_m": [0.0, 0.0]},
    })
    return sc, dr, dth, ang


@pytest.mark.parametrize("k_w", [0.0, 0.5])  # angular bounds (N = 4, mu up to 2): 0.5 and 0.444 /s
@pytest.mark.parametrize("margin", [1.2, 0.8])
def test_twenty_percent_either_side_of_the_critical_gain(margin, k_w):
    """Small errors of every mode, k_v 20 % above and below the swarm's critical inner gain, at 20 Hz
    (1/k_v* = 2 s + dt/2: 0.4938 /s for k_r = k_theta = 1): the real world's radial errors and angles
    after 60 s follow the linear one-tick maps (to 2 % of the largest error), which shrink above the
    bound and grow below it."""
    hz, seconds = 20.0, 60.0
    k_star = theory.critical_inner_gain(1.0, 1.0, k_w, n=N, dt=1.0 / hz)
    assert k_star == pytest.approx(1 / (2 + 0.5 / hz))
    k_v = margin * k_star
    ticks = int(seconds * hz)
    sc, dr, dth, ang = _nudged(k_v, seconds, k_w, hz)
    _, sim = reference_run(sc)
    radial = np.linalg.matrix_power(theory.sampled_mode_matrix(1.0, 2.0, k_v, 1 / hz), ticks)
    want_r = np.array([(radial @ np.array([r, 0.0, 0.0]))[0] for r in dr])
    ring = np.linalg.matrix_power(theory.sampled_ring_angular_matrix(1.0, k_w, k_v, sc.gaps_rad, 1 / hz), ticks)
    want_th = (ring @ np.concatenate([dth, np.zeros(2 * N)]))[:N]
    got_r = _radial_error(sim)
    got_th = np.angle(np.exp(1j * (np.arctan2(sim.pos[:, 1], sim.pos[:, 0]) - ang)))
    scale_r, scale_th = np.abs(want_r).max(), np.abs(want_th - want_th.mean()).max()
    print(f"\nk_v = {k_v:.4f} ({margin:.0%} of k_v*), k_w = {k_w}: radial {np.abs(dr).max():.3g} -> "
          f"{np.abs(got_r).max():.3g} m (linear {scale_r:.3g}), angle spread {np.ptp(dth):.3g} -> "
          f"{np.ptp(got_th):.3g} rad")
    np.testing.assert_allclose(got_r, want_r, atol=0.02 * scale_r)
    # the angles up to the ring's common rotation (free: the formation's orientation is not prescribed)
    np.testing.assert_allclose(got_th - got_th.mean(), want_th - want_th.mean(), atol=0.02 * scale_th)
    grows = margin < 1
    assert (np.abs(got_r).max() > 3 * np.abs(dr).max()) if grows else (np.abs(got_r).max() < np.abs(dr).max() / 10)
    if not grows:
        assert np.ptp(got_th) < np.ptp(dth) / 10
    elif k_w == 0.0:  # every angular mode's bound is then k_theta/2 = the radial one; with k_w > 0 they are
        assert np.ptp(got_th) > 3 * np.ptp(dth)  # lower (0.4 and 0.444 /s here) and barely crossed at 0.8 k_v*
