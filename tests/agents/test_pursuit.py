"""The shipped cyclic-pursuit law against its closed-form theory (agents/pursuit.py,
docs/your-controller.md): the spacing errors decay at the rate of the circulant's slowest
eigenvalue pair, the radius at k_r, in the world's own in-process run (`world.model.sim`)."""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

from agents.in_process import InProcessRobots
from agents.pursuit import predicted_rates
from tests.conftest import SCENARIOS
from world.model.sim import WorldSim
from world.scenario.file import load_scenario, parse_scenario


def run(n: int, k: float, k_r: float, duration_s: float = 30.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(t, RMS spacing error, |mean radius - R|) of the pursuit law on the uniform circle's random start."""
    doc = load_scenario(SCENARIOS / "uniform_circle.toml", robots=n).to_dict()
    doc["control"].update(law="agents.pursuit:make", params={"k": k, "k_r": k_r})
    doc["duration_s"] = duration_s
    sc = parse_scenario(doc)
    sim = WorldSim(sc)
    laws = InProcessRobots(sim.model.base_goals[0], n)
    spacing, radius = [], []

    def exchange(tick, _changed):
        if tick.k == sc.ticks:
            return None
        out = {}
        for i, delivered in enumerate(sim.senses(tick)):
            for sense in delivered:
                out.setdefault(i, laws.answer(i, sense, sim.goals[i]))
        return out

    for k_tick in range(sc.ticks + 1):
        sim.step(k_tick, np.ones(n, dtype=bool), exchange)
        theta = np.arctan2(sim.pos[:, 1], sim.pos[:, 0])
        err = np.mod(np.roll(theta, -1) - theta + math.pi, 2 * math.pi) - math.pi - 2 * math.pi / n
        spacing.append(math.sqrt(float(np.mean(err**2))))
        radius.append(abs(float(np.mean(np.hypot(sim.pos[:, 0], sim.pos[:, 1]))) - 100.0))
    assert laws.failures() == {}
    return np.arange(sc.ticks + 1) / sc.tick_hz, np.array(spacing), np.array(radius), sc.dt_s


def rate(t: np.ndarray, y: np.ndarray, lo: float, hi: float) -> float:
    m = (t >= lo) & (t <= hi)
    return float(-np.polyfit(t[m], np.log(y[m]), 1)[0])


def discrete(lam: complex, dt: float) -> float:
    """The decay rate of x' = λx held over each tick (the world applies a tick's command for dt)."""
    return -math.log(abs(1.0 + lam * dt)) / dt


@pytest.mark.parametrize(("n", "k", "k_r"), [(9, 1.0, 0.3), (6, 2.0, 1.0)])
def test_spacing_decays_at_the_slowest_circulant_eigenvalue(n, k, k_r):
    t, spacing, radius, dt = run(n, k, k_r)
    theory = predicted_rates(n, k, k_r)["spacing_decay_per_s"]
    lam = k * (cmath.exp(2j * math.pi / n) - 1.0)
    assert -lam.real == pytest.approx(theory)
    measured = rate(t, spacing, 12.0, 25.0)
    assert measured == pytest.approx(discrete(lam, dt), rel=2e-3)  # the held-command form of the rate
    assert measured == pytest.approx(theory, rel=2e-2)  # the continuous law's
    assert spacing[-1] < 1e-3 and radius[-1] < 1e-3


def test_radius_converges_at_k_r_below_the_spacings_second_order():
    """The mean radius error decays at k_r while k_r < 2σ; beyond, the spacing modes' second-order
    pull (e^{-2σt}) is slower than k_r and sets it (measured in the docs)."""
    t, _spacing, radius, dt = run(6, 2.0, 1.0, duration_s=12.0)
    assert rate(t, radius, 4.0, 10.0) == pytest.approx(discrete(-1.0, dt), rel=2e-2)
