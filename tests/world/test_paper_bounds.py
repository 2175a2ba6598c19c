"""The paper's bounds per scenario and seed, on `world.sim.reference_run` (the world's physics and
each robot's law in one process: bit for bit a lockstep `zenform run` with no missed deadline, which
tests/integration/test_run.py checks on real processes, once per topology). Moved from
test_run.py, where each was a whole `zenform run` of 10 s; the message path of each scenario (its
goals and senses encoded, decoded and answered by the real WorldNode and RobotNodes) is checked
against reference_run over the in-memory bus, in a short run."""

from __future__ import annotations

import pytest

from tests.conftest import SCENARIOS
from tests.memswarm import MemorySwarm
from world import load_scenario, reference_run

pytestmark = pytest.mark.slow  # whole runs of 10-40 s of sim time: `make test`, not `make check`


def assert_paper_bounds(s: dict, sim, radial_m: float = 0.07, spacing_rad: float = 0.10) -> None:
    """The bounds test_run.py checked on a run's summary; its deadline misses (none possible in one
    process) stay checked on real processes there."""
    assert s["radial_error_max_m"] <= radial_m, s
    assert s["spacing_error_max_rad"] <= spacing_rad, s
    assert s["order_violations"] == 0, s
    assert s["min_pair_distance_m"] >= 0.5 * s["initial_min_pair_distance_m"], s
    assert sim.state.k == 1000 and sim.state.k / sim.sc.tick_hz == pytest.approx(10.0)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_uniform_circle_meets_paper_bounds(seed):
    summary, sim = reference_run(load_scenario(SCENARIOS / "uniform_circle.toml", seed=seed))
    assert_paper_bounds(summary, sim)
    assert sim.n == 9


@pytest.mark.parametrize("seed", [1, 4])
def test_spiral_meets_paper_bounds(seed):
    summary, sim = reference_run(load_scenario(SCENARIOS / "spiral.toml", seed=seed))
    assert_paper_bounds(summary, sim)


def test_moving_target_meets_paper_bounds():
    summary, sim = reference_run(load_scenario(SCENARIOS / "moving_target.toml"))
    assert_paper_bounds(summary, sim)
    last = sim.model.observe(sim.state)  # the last world state's target: what its message carries
    assert tuple(last.target_vel.tolist()) == (2.0, 1.0) and last.target_pos[0] == pytest.approx(20.0)


def test_disturbed_with_dob():
    summary, _ = reference_run(load_scenario(SCENARIOS / "disturbed.toml"))
    assert summary["radial_error_max_m"] <= 0.10, summary
    assert summary["order_violations"] == 0


@pytest.mark.parametrize(("scenario", "seed"), [("spiral.toml", 4), ("moving_target.toml", None),
                                                ("disturbed.toml", None)])
def test_each_scenarios_messages_give_what_reference_run_gives(scenario, seed):
    """The real world and robots, their messages over the in-memory bus, equal reference_run."""
    sc = load_scenario(SCENARIOS / scenario, seed=seed, duration_s=1.5)
    swarm = MemorySwarm(sc)
    for i in range(sc.count):
        swarm.robot(i)
    summary = swarm.run()
    reference, sim = reference_run(sc)
    for key, value in reference.items():
        assert summary[key] == value, key
    from protocol import WorldState

    last = WorldState.decode([p for k, p in swarm.bus.log if k == swarm.keys.world_state][-1])
    tick = sim.model.observe(sim.state)
    assert last.tick == sc.ticks and last.target == (*tick.target_pos.tolist(), *tick.target_vel.tolist())
