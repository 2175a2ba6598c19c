"""The world as an explicit transition: pure functions of a frozen state, one tick order."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from world.model.monitors import Monitors
from world.model.sensing import geometry
from world.model.sim import WorldSim, reference_run
from world.model.transition import Model, Sensors, State, ring_goals
from world.scenario.file import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


@pytest.fixture(scope="module")
def circle():
    return load_scenario(SCENARIOS / "uniform_circle.toml")


def test_state_is_frozen_and_transition_is_pure(circle):
    model = Model(circle)
    s0 = model.initial()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s0.k = 3  # type: ignore[misc]
    tick = model.observe(s0)
    pos0 = s0.pos.copy()
    u = np.full_like(s0.u, 0.5)
    s1 = model.transition(s0, tick, u)
    assert s1.k == 1 and np.array_equal(s0.pos, pos0)  # the old state is untouched
    assert np.array_equal(model.transition(s0, tick, u).pos, s1.pos)  # same in, same out
    assert np.array_equal(s1.u, u)


def test_lost_bodies_are_held(circle):
    model = Model(circle)
    s0 = model.initial()
    alive = np.ones(s0.n, dtype=bool)
    alive[3] = False
    s0, changed = model.with_alive(s0, alive)
    assert changed == []  # lost_policy "hold": no goal changes
    tick = model.observe(s0)
    assert tick.vel[3].tolist() == [0.0, 0.0]
    s1 = model.transition(s0, tick, np.ones_like(s0.u))
    assert s1.pos[3].tolist() == s0.pos[3].tolist() and s1.pos[2].tolist() != s0.pos[2].tolist()


def test_remove_policy_closes_the_gap(circle):
    sc = dataclasses.replace(circle, robots=dataclasses.replace(circle.robots, lost_policy="remove"))
    model = Model(sc)
    s0 = model.initial()
    alive = np.ones(s0.n, dtype=bool)
    alive[4] = False
    s1, changed = model.with_alive(s0, alive)
    assert changed == [3, 5] and not s1.present[4] and s1.goal_seq == 1
    assert math.isclose(s1.goals[3].gap_next_rad, s0.goals[3].gap_next_rad + s0.goals[4].gap_next_rad)
    assert s1.goals[5].gap_prev_rad == s1.goals[3].gap_next_rad
    back, changed = model.with_alive(s1, np.ones(s0.n, dtype=bool))
    assert changed == [3, 5] and back.present.all()


def test_ring_goals_sum_to_a_turn(circle):
    base = circle.goals()
    present = np.array([True, False, True, True, False, False, True, True, True])
    goals = ring_goals(base, present, 7)
    ids = np.flatnonzero(present)
    assert math.isclose(sum(goals[i].gap_next_rad for i in ids), 2 * math.pi)
    assert all(g.seq == 7 for g in goals)


def test_geometry_is_the_sensing_ring(circle):
    s0 = Model(circle).initial()
    present = np.ones(s0.n, dtype=bool)
    present[2] = False
    g = geometry(s0.pos, np.zeros(2), present)
    ring, nxt, prv = g.ring, g.next_idx, g.prev_idx
    assert 2 not in ring.tolist() and nxt[2] == -1 and prv[2] == -1
    for a, b in zip(ring.tolist(), np.roll(ring, -1).tolist(), strict=True):
        assert nxt[a] == b and prv[b] == a


def test_sensors_of_a_state_are_what_the_world_senses(circle):
    """A relay builds the state from the world's message: its bytes are the world's."""
    sim = WorldSim(circle)
    tick = sim.observe(0)
    relayed = State(0, sim.pos.copy(), np.zeros_like(sim.pos), sim.alive.copy(), sim.present.copy(), ())
    assert Sensors(circle).payloads(relayed, tick) == sim.sense_payloads(tick)


def test_step_is_the_tick_order(circle):
    """WorldSim.step equals the same calls made by hand, and reference_run drives it."""
    a, b = WorldSim(circle), WorldSim(circle)
    alive = np.ones(circle.count, dtype=bool)
    commands = {i: (0.1 * i, -0.2) for i in range(circle.count)}
    seen: list[int] = []

    def exchange(tick, changed):
        seen.append(tick.k)
        return commands

    for k in range(5):
        seen.clear()
        a.step(k, alive, exchange)
        b.set_alive(alive)
        tick = b.observe(k)
        b.apply_commands(tick, commands)
        b.advance(tick)
        assert seen == [k] and np.array_equal(a.pos, b.pos)
    last = a.step(5, alive, lambda tick, changed: None)  # the last tick only observes
    assert last.k == 5 and a.state.k == 5
    summary, sim = reference_run(dataclasses.replace(circle, duration_s=0.2))
    assert sim.metrics.ticks == 21 and summary["radial_error_max_m"] is not None


def test_monitors_flag_safety_and_growth():
    mon = Monitors(safety_distance_m=1.0, window_s=1.0)
    assert mon.update(0.0, 0.1, 0.01, 5.0) == []
    events = mon.update(0.1, 0.1, 0.01, 0.5)
    assert [e[0] for e in events] == ["safety_violation"] and mon.safety_violations == 1
    assert mon.update(0.2, 0.1, 0.01, 0.4) == []  # still unsafe: one onset
    kinds = []
    for i in range(1, 8):  # peaks growing by 1.5 a window, above the floor
        kinds += [e[0] for e in mon.update(float(i), 1.5**i, 0.01, 5.0)]
    assert kinds == ["divergence"] and mon.divergence_events == 1
