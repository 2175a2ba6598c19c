"""The world with one, two and three robots (issue 17: swarms of every size).

Any formation kind, lost robots under either policy, sensing noise and faults, a moving
target: the world runs (with the law in-process, `reference_run`), and its metrics,
monitors and summary say what a swarm that small can mean. One robot has no pair
(None) and no neighbour; two are each other's next and previous; neither can break an
order. And the formations themselves: one robot ends on its radius, two diametrically
opposed.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from world.model.metrics import Metrics, spacing_errors
from world.model.monitors import Monitors
from world.model.sensing import geometry
from world.model.sim import WorldSim, reference_run
from world.model.transition import ring_goals
from world.node.run_summary import RunCounters, run_summary
from world.scenario.file import ScenarioError, load_scenario, parse_scenario
from world.scenario.specs import Scenario
from zenform.summary import format_summary

from ..conftest import SCENARIOS

TWO_PI = 2.0 * math.pi
SUMMARY_KEYS = {"radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m",
                "initial_min_pair_distance_m", "order_violations", "convergence_time_s"}
sizes = st.sampled_from([1, 2, 3])


@st.composite
def formations(draw, n: int) -> dict:
    kind = draw(st.sampled_from(["uniform", "spacings", "spiral", "points"]))
    if kind == "uniform":
        return {"kind": "uniform", "radius_m": draw(st.floats(20.0, 150.0))}
    if kind == "spiral":
        return {"kind": "spiral", "a_m": draw(st.floats(20.0, 80.0)), "b_m_per_rad": draw(st.floats(0.0, 15.0))}
    weights = draw(st.lists(st.floats(0.2, 1.0), min_size=n, max_size=n))
    gaps = [TWO_PI * w / math.fsum(weights) for w in weights]
    radii = draw(st.lists(st.floats(20.0, 150.0), min_size=n, max_size=n))
    if kind == "spacings":
        return {"kind": "spacings", "angles_rad": gaps, "radii_m": radii}
    theta = np.concatenate([[0.0], np.cumsum(gaps[:-1])]) + draw(st.floats(-math.pi, math.pi))
    return {"kind": "points", "xy": [[r * math.cos(t), r * math.sin(t)] for r, t in zip(radii, theta, strict=True)]}


@st.composite
def faults(draw, n: int) -> list[dict]:
    out = []
    for kind in draw(st.lists(st.sampled_from(["partition", "noise", "occlude", "delay", "drop", "bias"]),
                              max_size=2)):
        f: dict = {"kind": kind, "start_s": draw(st.sampled_from([0.0, 0.3])),
                   "robots": draw(st.sampled_from(["all", [n - 1], [0]]))}
        if kind != "partition" or draw(st.booleans()):
            f["end_s"] = 0.7
        f.update({"noise": {"std_m": 0.5}, "occlude": {"side": draw(st.sampled_from(["next", "prev", "both"]))},
                  "delay": {"delay_ms": 100.0}, "drop": {"probability": 0.5},
                  "bias": {"bias_m": [0.3, -0.2]}, "partition": {}}[kind])
        out.append(f)
    return out


@st.composite
def small_scenarios(draw) -> Scenario:
    n = draw(sizes)
    data = {
        "name": "small", "seed": draw(st.integers(0, 2**16)), "duration_s": 1.0, "tick_hz": 20.0,
        "robots": {"count": n, "lost_policy": draw(st.sampled_from(["hold", "remove"]))},
        "formation": draw(formations(n)),
        "control": {"k_w": draw(st.sampled_from([0.0, 0.5])),
                    "feedforward": draw(st.sampled_from(["known", "dob", "none"]))},
        "target": draw(st.sampled_from([{"kind": "static"},
                                        {"kind": "constant_velocity", "velocity_mps": [2.0, 1.0]}])),
        "sensing": {"noise_std_m": draw(st.sampled_from([0.0, 0.3]))},
        "monitors": {"safety_distance_m": draw(st.sampled_from([1.0, 500.0]))},  # 500: every pair unsafe
        "faults": draw(faults(n)),
    }
    return parse_scenario(data)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(small_scenarios())
def test_any_small_world_runs_and_sums_up(scenario: Scenario) -> None:
    n = scenario.count
    metrics, sim = reference_run(scenario)
    assert np.isfinite(sim.pos[sim.present]).all()
    assert set(metrics) == SUMMARY_KEYS
    assert metrics["order_violations"] == 0 or n >= 3  # a cyclic order of one or two cannot break
    if n == 1:  # no pair, ever
        assert metrics["min_pair_distance_m"] is None and metrics["initial_min_pair_distance_m"] is None
        assert sim.monitors.safety_violations == 0
    else:
        assert metrics["initial_min_pair_distance_m"] is not None and metrics["initial_min_pair_distance_m"] > 0.0
    spacing = metrics["spacing_error_max_rad"]
    assert spacing is None or (0.0 <= spacing <= math.pi and (n > 1 or spacing == 0.0))
    summary = run_summary(scenario.name, n, scenario.ticks, scenario.tick_hz, 0.1, sim.metrics, sim.monitors,
                          RunCounters(), 0, len(scenario.faults))
    text = format_summary(json.loads(json.dumps(summary)))  # JSON-able, and printable
    assert text.startswith(f"small: {n} robot{'s' if n > 1 else ''}, ")
    assert ("min distance    none (initially none)" in text) == (n == 1)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(n=sizes, present=st.lists(st.booleans(), min_size=3, max_size=3), offset=st.floats(-math.pi, math.pi),
       jitter=st.floats(0.0, 0.5), seed=st.integers(0, 2**16))
def test_rings_goals_and_spacing_errors_of_small_swarms(n: int, present: list[bool], offset: float, jitter: float,
                                                      seed: int) -> None:
    scenario = parse_scenario({"robots": {"count": n}})
    live = np.array(present[:n])
    rng = np.random.default_rng(seed)
    theta = offset + np.arange(n) * TWO_PI / n + rng.uniform(-jitter, jitter, n)
    pos = 100.0 * np.column_stack([np.cos(theta), np.sin(theta)])
    g = geometry(pos, np.zeros(2), live)
    ids = np.flatnonzero(live)
    for i in range(n):
        if not live[i] or ids.size == 1:  # out of the ring, or alone in it: no neighbour
            assert g.next_idx[i] == g.prev_idx[i] == -1
        elif ids.size == 2:  # the other one, on both sides
            other = int(ids[ids != i][0])
            assert g.next_idx[i] == g.prev_idx[i] == other
    goals = ring_goals(scenario.goals(), live, 1)
    if ids.size:  # the live robots' gaps go round once, and each one's prev gap is its predecessor's next
        assert math.isclose(math.fsum(goals[i].gap_next_rad for i in ids), TWO_PI)
        for k, i in enumerate(ids):
            assert goals[i].gap_prev_rad == goals[ids[k - 1]].gap_next_rad
    err = spacing_errors(pos, np.zeros(2), scenario.gaps_rad, live)
    assert np.isnan(err[~live]).all()
    if ids.size == 1:
        assert err[ids[0]] == 0.0  # a full turn from a lone robot to itself: its goal
    if ids.size == 2:  # one gap seen from each end: equal and opposite
        assert abs(float(err[ids[0]] + err[ids[1]])) < 1e-9


def test_metrics_and_monitors_of_one_and_two_robots() -> None:
    m = Metrics(np.array([50.0]), np.array([TWO_PI]))
    mon = Monitors(safety_distance_m=1.0, window_s=0.1)
    for k in range(5):
        assert not m.record(0.1 * k, np.array([[60.0, 0.0]]), np.zeros(2))
        assert mon.update(0.1 * k, m.radial_error_max_m, m.spacing_error_max_rad, m.last_min_pair_distance_m) == []
    s = m.summary()
    assert s["min_pair_distance_m"] is None and s["initial_min_pair_distance_m"] is None
    assert s["radial_error_max_m"] == 10.0 and s["spacing_error_max_rad"] == 0.0 and s["order_violations"] == 0
    m.record(0.6, np.array([[60.0, 0.0]]), np.zeros(2), np.array([False]))  # the lone robot lost
    assert m.radial_error_max_m is None and m.spacing_error_max_rad is None
    json.dumps(m.summary())
    two = Metrics(np.array([50.0, 50.0]), np.array([math.pi, math.pi]))
    for k, swap in enumerate([False, True, False]):  # any order of two is a rotation of 0, 1
        pos = np.array([[50.0, 0.0], [-50.0, 0.0]])
        assert not two.record(0.1 * k, pos[::-1] if swap else pos, np.zeros(2))
    assert two.order_violations == 0 and two.min_pair_distance_m == 100.0
    assert two.spacing_error_max_rad == 0.0


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
@pytest.mark.parametrize("n", [1, 2, 3])
def test_shipped_scenarios_load_at_every_small_size_or_say_why_not(path, n: int) -> None:
    try:
        scenario = load_scenario(path, robots=n)
    except ScenarioError as err:  # a field that needs more robots: named, in one line
        text = str(err)
        assert "\n" not in text and ("robots.initial.xy" in text or "faults[" in text or "angles_rad" in text)
        return
    assert scenario.count == n and len(scenario.goals()) == n
    assert math.isclose(float(np.sum(scenario.gaps_rad)), TWO_PI)
    WorldSim(scenario).observe(0)


# ---------------------------------------------------------------- the formations themselves


def run_for(n: int, seed: int, formation: dict, duration_s: float = 20.0) -> WorldSim:
    sc = parse_scenario({"robots": {"count": n}, "seed": seed, "duration_s": duration_s, "tick_hz": 50.0,
                         "formation": formation, "control": {"k_w": 0.5}})
    return reference_run(sc)[1]


@settings(max_examples=3, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**16), radius=st.floats(30.0, 150.0))
def test_one_robot_ends_on_its_radius(seed: int, radius: float) -> None:
    sim = run_for(1, seed, {"kind": "uniform", "radius_m": radius})
    assert abs(float(np.hypot(*sim.pos[0])) - radius) <= 1e-3 * radius
    assert sim.metrics.converged_since_s is not None


@settings(max_examples=3, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**16), radius=st.floats(30.0, 150.0))
def test_two_robots_end_diametrically_opposed(seed: int, radius: float) -> None:
    sim = run_for(2, seed, {"kind": "uniform", "radius_m": radius})
    a, b = sim.pos
    assert float(np.hypot(*(a + b))) <= 2e-3 * radius  # b = -a: opposite ends of a diameter
    assert abs(float(np.hypot(*(a - b))) - 2.0 * radius) <= 2e-3 * radius
    assert sim.metrics.converged_since_s is not None and sim.metrics.order_violations == 0
