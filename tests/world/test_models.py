"""Robot models in the world: the scenario keys and their refusals, the dynamics of a unicycle and
a double integrator, the world's saturation, the senses' own state, resume, and the runs."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from agents.law import initial_state
from agents.models import controller
from protocol import Sense, WorldState
from world.model import dynamics
from world.model.resume_point import ResumePoint
from world.model.sensing import geometry
from world.model.sim import WorldSim, reference_run
from world.model.transition import Sensors, State, Tick
from world.scenario.file import ScenarioError, load_scenario, parse_scenario
from world.scenario.specs import DoubleIntegratorModel, PointModel, UnicycleModel

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
UNI = {"model": "unicycle", "offset_m": 1.0, "max_speed_mps": 50.0, "max_turn_rate_rad_s": 2.0}
DI = {"model": "double_integrator", "max_accel_mps2": 20.0, "inner_gain_per_s": 10.0}


def base(**robots) -> dict:
    return {"name": "t", "seed": 3, "duration_s": 1.0, "tick_hz": 100,
            "robots": {"count": 4, "initial": {"kind": "random", "half_width_m": 50.0,
                                               "min_target_distance_m": 5.0, "min_separation_m": 2.0}, **robots},
            "formation": {"kind": "uniform", "radius_m": 20.0},
            "control": {"k_r": 1.0, "k_theta": 1.0}, "target": {"kind": "static"}}


def refused(data: dict) -> str:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "s.toml")
    line = str(info.value)
    assert "\n" not in line
    return line


# --- the scenario ------------------------------------------------------------------------------


def test_models_parse_and_round_trip_through_to_dict():
    for robots, cls in (({}, PointModel), (UNI, UnicycleModel), (DI, DoubleIntegratorModel)):
        sc = parse_scenario(base(**robots))
        assert isinstance(sc.robots.model, cls)
        assert parse_scenario(sc.to_dict()) == sc
    assert "model" not in parse_scenario(base()).to_dict()["robots"]  # a point scenario's dict is unchanged
    goal = parse_scenario(base(**UNI)).goals()[0]
    assert (goal.model, goal.offset_m, goal.model_max_speed_mps, goal.max_turn_rate_rad_s) == ("unicycle", 1.0, 50.0, 2.0)
    goal = parse_scenario(base(**DI)).goals()[0]
    assert (goal.model, goal.max_accel_mps2, goal.inner_gain_per_s) == ("double_integrator", 20.0, 10.0)


@pytest.mark.parametrize("robots, needle", [
    ({"model": "tank"}, "robots.model: unknown model 'tank'"),
    ({**UNI, "offset_m": 0.0}, "robots.offset_m: must be > 0"),
    ({**UNI, "max_speed_mps": -1.0}, "robots.max_speed_mps: must be > 0"),
    ({**DI, "inner_gain_per_s": 0}, "robots.inner_gain_per_s: must be > 0"),
    ({"model": "unicycle", "offset_m": 1.0, "max_speed_mps": 5.0}, "robots.max_turn_rate_rad_s: missing"),
    ({**DI, "offset_m": 1.0}, "robots.offset_m: not a key of model 'double_integrator'"),
    ({"max_accel_mps2": 1.0}, "robots.max_accel_mps2: not a key of model 'point'"),
    ({**UNI, "offset_m": 30.0}, "robots.offset_m: 30 m is larger than the robots' minimum separation "
                                "(neighbouring slots 28.28 m apart)"),
])
def test_bad_model_keys_are_one_line_naming_the_field(robots, needle):
    assert needle in refused(base(**robots))


def test_limits_too_small_for_the_formation_are_refused_with_the_numbers():
    moving = base(**UNI)
    moving["target"] = {"kind": "circle", "radius_m": 10.0, "rate_rad_s": 0.5}  # 5 m/s, 2.5 m/s², turning 0.5 rad/s
    moving["control"]["omega0"] = 0.4  # |omega0|·R = 8 m/s, omega0²·R = 3.2 m/s²
    moving["disturbances"] = [{"kind": "wind", "velocity_mps": [0.6, 0.8]}]  # |g| = 1
    slow = copy.deepcopy(moving)
    slow["robots"]["max_speed_mps"] = 13.9
    assert ("robots.max_speed_mps: 13.9 m/s cannot keep up: the formation needs 14 m/s (target 5 + |omega0|·R_max 8 "
            "+ disturbance 1)") in refused(slow)
    slow["robots"]["max_speed_mps"] = 14.0
    slow["robots"]["max_turn_rate_rad_s"] = 0.85
    assert "robots.max_turn_rate_rad_s: 0.85 rad/s cannot keep up: the formation turns at 0.9 rad/s" in refused(slow)
    slow["robots"]["max_turn_rate_rad_s"] = 0.9
    parse_scenario(slow)
    weak = copy.deepcopy(moving)
    weak["robots"] = {**moving["robots"], **DI, "max_accel_mps2": 6.6}
    for key in ("offset_m", "max_speed_mps", "max_turn_rate_rad_s"):
        del weak["robots"][key]
    assert ("robots.max_accel_mps2: 6.6 m/s² cannot hold the formation: it needs 6.7 m/s² (omega0²·R_max 3.2 "
            "+ target 2.5 + disturbance 1)") in refused(weak)
    weak["robots"]["max_accel_mps2"] = 6.8
    parse_scenario(weak)


# --- dynamics ----------------------------------------------------------------------------------


def test_unicycle_step_integrates_the_offset_point_and_heading():
    """With (v, ω) held the axle runs on a circle of radius v/ω and θ = θ0 + ωt: compare RK4 with
    the closed form of the reference point, p = axle + l (cos θ, sin θ)."""
    off, v, w, th0, dt = 0.5, 2.0, 0.8, 0.3, 0.05
    axle0 = np.array([1.0, -2.0])
    p0 = axle0 + off * np.array([math.cos(th0), math.sin(th0)])
    pos, heading = p0[None, :].copy(), np.array([th0])
    for k in range(1, 41):
        pos, heading = dynamics.unicycle_step(pos, heading, np.array([[v, w]]), off, 0.0, dt)
        th = th0 + w * k * dt
        axle = axle0 + (v / w) * np.array([math.sin(th) - math.sin(th0), math.cos(th0) - math.cos(th)])
        want = axle + off * np.array([math.cos(th), math.sin(th)])
        assert heading[0] == pytest.approx(dynamics.wrap_angle(np.array([th]))[0], abs=1e-12)
        np.testing.assert_allclose(pos[0], want, atol=1e-8)


def test_a_velocity_disturbance_moves_the_unicycles_reference_point():
    from world.scenario.specs import WindDisturbance

    g = dynamics.build_disturbance([WindDisturbance(velocity_mps=(0.3, -0.1))], 1, np.random.default_rng(0))
    pos, heading = dynamics.unicycle_step(np.zeros((1, 2)), np.array([1.0]), np.zeros((1, 2)), 0.5, 0.0, 0.1, g)
    np.testing.assert_allclose(pos[0], [0.03, -0.01], atol=1e-15)
    assert heading[0] == 1.0


def test_double_integrator_step_is_exact_without_disturbance_and_rk4_with_one():
    from world.scenario.specs import VortexDisturbance

    pos, vel, a, dt = np.array([[1.0, 2.0]]), np.array([[0.5, -0.5]]), np.array([[0.2, 0.1]]), 0.1
    p, v = dynamics.double_integrator_step(pos, vel, a, 0.0, dt)
    np.testing.assert_allclose(p, pos + vel * dt + 0.5 * a * dt * dt, atol=1e-15)
    np.testing.assert_allclose(v, vel + a * dt, atol=1e-15)
    # A position-dependent acceleration field: one RK4 step against many tiny Euler steps.
    g = dynamics.build_disturbance([VortexDisturbance(strength_mps=0.5, core_radius_m=2.0)], 1,
                                   np.random.default_rng(0))
    p, v = dynamics.double_integrator_step(pos, vel, a, 0.0, dt, g)
    fp, fv, h = pos.copy(), vel.copy(), dt / 20000
    for i in range(20000):
        fv = fv + h * (a + g(fp, i * h))
        fp = fp + h * fv
    np.testing.assert_allclose(p, fp, atol=1e-6)
    np.testing.assert_allclose(v, fv, atol=1e-6)


def test_the_world_saturates_any_command_at_the_models_limits():
    for robots in (UNI, DI):
        sim = WorldSim(parse_scenario(base(**robots)))
        tick = sim.observe(0)
        sim.apply_commands(tick, {0: (1e9, -1e9), 1: (0.1, 0.01)})  # a babbler, and a modest robot
        sim.advance(tick)
        u = sim.u
        if robots is UNI:
            assert u[0].tolist() == [50.0, -2.0]
        else:
            assert math.hypot(*u[0]) == pytest.approx(20.0) and u[0, 0] == pytest.approx(-u[0, 1])
        assert u[1].tolist() == [0.1, 0.01]


def test_a_held_double_integrator_stops_and_stays():
    sim = WorldSim(parse_scenario(base(**DI)))
    tick = sim.observe(0)
    sim.apply_commands(tick, {i: (5.0, 0.0) for i in range(4)})
    sim.advance(tick)
    before = sim.pos.copy()
    sim.set_alive(np.array([True, False, True, True]))
    tick = sim.observe(1)
    assert tick.vel[1].tolist() == [0.0, 0.0]
    sim.apply_commands(tick, {})
    sim.advance(tick)
    assert sim.pos[1].tolist() == before[1].tolist() and sim.state.body_vel[1].tolist() == [0.0, 0.0]


# --- sensing and resume -------------------------------------------------------------------------


def test_senses_carry_the_robots_own_state_only_for_models_that_need_it():
    for robots, field in (({}, None), (UNI, "heading"), (DI, "vel")):
        sim = WorldSim(parse_scenario(base(**robots)))
        tick = sim.observe(0)
        senses = [d[0] for d in sim.senses(tick)]
        if field is None:
            assert all(s.heading is None and s.vel is None for s in senses)
        elif field == "heading":
            assert [s.heading for s in senses] == sim.heading.tolist()
        else:
            assert [s.vel for s in senses] == [tuple(v) for v in tick.vel.tolist()]
        assert sim.sense_payloads(tick) == [(s.encode(),) for s in senses]
        assert [Sense.decode(s.encode()) for s in senses] == senses


@pytest.mark.parametrize("robots", [UNI, DI], ids=["unicycle", "double_integrator"])
def test_a_relay_computes_the_same_senses_from_the_world_state(robots):
    sc = parse_scenario(base(**robots))
    sim = WorldSim(sc)
    tick = sim.observe(0)
    st = WorldState.decode(WorldState(0, tick.t_ns, sim.pos, tick.vel, sim.alive,
                                      (*tick.target_pos.tolist(), *tick.target_vel.tolist()), sim.present,
                                      sim.heading).encode())
    # as world/node/relay.py builds them
    state = State(st.tick, np.array(st.pos), np.zeros_like(st.pos), np.array(st.alive), np.array(st.present), (),
                  heading=None if st.heading is None else np.array(st.heading))
    relay_tick = Tick(st.tick, 0.0, st.t_ns, tick.target_pos, tick.target_vel, np.array(st.vel),
                      geometry=geometry(state.pos, tick.target_pos, state.present))
    assert Sensors(sc).payloads(state, relay_tick) == sim.sense_payloads(tick)


@pytest.mark.parametrize("robots", [UNI, DI], ids=["unicycle", "double_integrator"])
def test_resume_restores_the_models_state(robots):
    data = base(**robots)
    data["disturbances"] = [{"kind": "sinusoid", "amplitude_mps": 0.5}]
    sc = parse_scenario(data)
    sim = WorldSim(sc)
    states = [initial_state() for _ in range(sim.n)]
    step = controller(sim.goals[0])
    for k in range(20):
        def answer(tick, _changed):
            out = {}
            for i, d in enumerate(sim.senses(tick)):
                out[i], states[i] = step(d[0], sim.goals[i], states[i])
            return out
        sim.step(k, np.ones(4, bool), answer)
    tick = sim.observe(20)
    logged = WorldState(20, tick.t_ns, sim.pos, tick.vel, sim.alive, (0.0, 0.0, 0.0, 0.0), sim.present, sim.heading)
    resumed = ResumePoint.of_state(WorldState.decode(logged.encode()), tuple(sc.goals())).state(sim.model)
    assert resumed.pos.tolist() == sim.pos.tolist()
    if robots is UNI:
        assert resumed.heading.tolist() == sim.heading.tolist()
        np.testing.assert_allclose(resumed.u, sim.u, atol=1e-9)  # (v, ω) from the velocity, up to rounding
        assert sim.model.observe(resumed).vel.tolist() == tick.vel.tolist()  # the logged velocities, exactly
    else:
        assert resumed.body_vel.tolist() == sim.state.body_vel.tolist()
        assert resumed.u.tolist() == [[0.0, 0.0]] * 4  # the held acceleration is not in the log


# --- runs ---------------------------------------------------------------------------------------


def _trajectory(sc) -> tuple[np.ndarray, float]:
    """Every tick's reference points of a reference run, and max over robots of Σ |u||ω| dt²/2:
    how far the ZOH'd unicycle's point can drift from a single integrator's in open loop (over a
    tick its velocity M(θ)(v, ω) turns by ω dt)."""
    sim = WorldSim(sc)
    step = controller(sim.goals[0])
    states = [initial_state() for _ in range(sim.n)]
    out, drift = [], np.zeros(sim.n)

    def answer(tick, _changed):
        out.append(sim.pos.copy())
        if tick.k == sc.ticks:
            return None
        got = {}
        for i, d in enumerate(sim.senses(tick)):
            got[i], states[i] = step(d[0], sim.goals[i], states[i])
        return got

    for k in range(sc.ticks + 1):
        sim.step(k, np.ones(sim.n, bool), answer)
        if sim.heading is not None and k < sc.ticks:
            v, w = sim.u[:, 0], sim.u[:, 1]
            drift += np.hypot(v, sc.robots.model.offset_m * w) * np.abs(w) * sc.dt_s ** 2 / 2
    return np.array(out), float(drift.max())


def test_unsaturated_unicycles_offset_points_follow_the_point_models_run():
    """The offset point of an unsaturated unicycle is a single integrator, up to the zero-order
    hold: over a tick its velocity turns by ω dt, so the two runs part by O(ω dt) per tick. Measured
    on the uniform circle's first 2 s (the fastest turning): 0.14 m at 100 Hz (0.14 % of R),
    within twice the open-loop bound (neighbours pass their errors on), and 4 times less at 400 Hz."""
    point = load_scenario(SCENARIOS / "uniform_circle.toml").to_dict()
    diffs = []
    for hz in (100, 400):
        d = dict(point, tick_hz=hz, duration_s=2.0)
        p, _ = _trajectory(parse_scenario(d))
        uni = dict(d, robots={**d["robots"], "model": "unicycle", "offset_m": 1.0, "max_speed_mps": 1e6,
                              "max_turn_rate_rad_s": 1e6})
        q, bound = _trajectory(parse_scenario(uni))
        diff = float(np.hypot(*(p - q).transpose(2, 0, 1)).max())
        assert 0.0 < diff <= 2.0 * bound, (hz, diff, bound)
        diffs.append(diff)
    assert diffs[0] < 0.2 and diffs[1] < diffs[0] / 3.0  # first order in dt


@pytest.mark.parametrize("name", ["unicycle_circle.toml", "double_integrator_disturbed.toml"])
def test_shipped_model_scenarios_converge(name):
    sc = load_scenario(SCENARIOS / name)
    summary, sim = reference_run(sc)
    assert summary["convergence_time_s"] is not None and summary["convergence_time_s"] < 28.0, summary
    assert summary["radial_error_max_m"] < 0.01 and summary["spacing_error_max_rad"] < 1e-3, summary
    assert summary["order_violations"] == 0
    assert summary["min_pair_distance_m"] >= 0.5 * summary["initial_min_pair_distance_m"]
    if sim.heading is not None:
        # the heading has turned to the direction of motion, to within the offset's lateral term
        vel = sim.model.observe(sim.state).vel
        motion = np.arctan2(vel[:, 1], vel[:, 0])
        off = np.abs(dynamics.wrap_angle(sim.heading - motion))
        assert off.max() < 0.05, off


def test_point_scenarios_are_unchanged():
    """A point scenario's goals and senses carry nothing new, and its model step is the law's."""
    sc = load_scenario(SCENARIOS / "uniform_circle.toml")
    import agents.law

    assert controller(sc.goals()[0]) is agents.law.step
    assert b"model" not in sc.goals()[0].encode()
    sim = WorldSim(sc)
    tick = sim.observe(0)
    assert sim.heading is None and sim.state.body_vel is None
    assert all(b"heading" not in p[0] and b"\xa3vel" not in p[0] for p in sim.sense_payloads(tick))
    # the models' state is optional, after the point's, and None for a point
    extra = dataclasses.fields(State)[-3:]
    assert [f.name for f in extra] == ["heading", "body_vel", "resumed_vel"] and all(f.default is None for f in extra)
