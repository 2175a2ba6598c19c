"""A resumed world: the state rebuilt from a log's last world state, the slots' holders kept,
and new seeded segments of the random streams."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.law import initial_state, step
from protocol.control import SlotGrant
from world.model.resume_point import ResumePoint
from world.model.sim import WorldSim
from world.node.slots import Slots
from world.scenario.file import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def _drive(sim: WorldSim, first: int, last: int, laws: list) -> None:
    """Ticks first..last-1 with each robot's control law answering its sensing."""
    for k in range(first, last):
        def exchange(tick, _changed):
            out = {}
            for i, delivered in enumerate(sim.senses(tick)):
                for s in delivered:
                    out[i], laws[i] = step(s, sim.goals[i], laws[i])
            return out
        sim.step(k, sim.alive, exchange)


def _point(sim: WorldSim, k: int) -> ResumePoint:
    tick = sim.model.observe(sim.state)
    return ResumePoint(k, sim.pos.copy(), tick.vel.copy(), sim.alive.copy(), sim.present.copy(), tuple(sim.goals))


def test_resumed_state_is_the_logged_one_and_u_is_recovered_from_the_velocity():
    sc = load_scenario(SCENARIOS / "disturbed.toml", duration_s=3.0)
    sim = WorldSim(sc)
    _drive(sim, 0, 120, [initial_state() for _ in range(sc.count)])
    point = _point(sim, 120)
    resumed = WorldSim(sc, point)
    assert resumed.first_tick == 120 and resumed.state.k == 120
    assert np.array_equal(resumed.pos, sim.pos)
    # u = v - g(r, t): the held command, up to rounding (the disturbance is not zero here)
    np.testing.assert_allclose(resumed.u, sim.u, rtol=0, atol=1e-12)
    assert not np.array_equal(point.vel, sim.u)
    # The resumed tick looks the same to every robot's sensors, up to that rounding.
    np.testing.assert_allclose(resumed.model.observe(resumed.state).vel, point.vel, atol=1e-12)


def test_a_resumed_world_carries_on_to_the_formation_with_fresh_laws():
    sc = load_scenario(SCENARIOS / "uniform_circle.toml")
    sim = WorldSim(sc)
    _drive(sim, 0, 300, [initial_state() for _ in range(sc.count)])
    resumed = WorldSim(sc, _point(sim, 300))
    _drive(resumed, 300, sc.ticks, [initial_state() for _ in range(sc.count)])  # the law re-initialises
    r = np.linalg.norm(resumed.pos, axis=1)
    assert np.max(np.abs(r - 100.0)) < 0.07


def test_random_streams_start_a_new_seeded_segment():
    sc = load_scenario(SCENARIOS / "uniform_circle.toml")
    fresh = sc.rng("sensing").normal(size=4)
    seg = sc.rng("sensing", 250).normal(size=4)
    assert not np.array_equal(fresh, seg)
    assert np.array_equal(seg, sc.rng("sensing", 250).normal(size=4))  # as reproducible
    assert np.array_equal(sc.rng("disturbance").normal(size=4), sc.rng("disturbance").normal(size=4))


def test_point_of_another_size_is_refused():
    sc = load_scenario(SCENARIOS / "uniform_circle.toml")
    point = ResumePoint(5, np.zeros((4, 2)), np.zeros((4, 2)), np.ones(4, bool), np.ones(4, bool),
                        tuple(sc.goals()[:4]))
    with pytest.raises(ValueError, match="shape"):
        WorldSim(sc, point)


def test_restored_slots_keep_their_holders_and_grant_the_next_incarnation():
    slots = Slots(4)
    slots.restore({1: "1.0", 3: "3.2", 9: "9.0"})  # a slot the scenario does not have is ignored
    assert slots.incarnation == {1: "1.0", 3: "3.2"}
    assert slots.take_ready() == [(1, "1.0"), (3, "3.2")]  # the new log says who holds what
    assert not slots.ready_mask().any()  # ready once their liveliness reaches this world
    slots.set_alive(3, True)
    assert slots.ready_mask().tolist() == [False, False, False, True]
    assert slots.grant(3, "anewprocess") == "3.3"  # a restart after the resume: the next one
    assert slots.claim("nonce12345", 0.0) == SlotGrant(0, 4)
