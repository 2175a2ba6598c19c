"""The robot side of the robot models: the near-identity map of a unicycle, the inner loop of a
double integrator, their saturation and the law's anti-windup through `law.applied`."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents import law
from agents.models import (
    controller,
    double_integrator_input,
    double_integrator_step,
    unicycle_input,
    unicycle_step,
)
from protocol import Goal, Sense
from world.model import dynamics

finite = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)

UNI = Goal(seq=0, t_ns=0, radius_m=10.0, gap_next_rad=math.pi / 2, gap_prev_rad=math.pi / 2, model="unicycle",
           offset_m=0.5, model_max_speed_mps=2.0, max_turn_rate_rad_s=1.0)
DI = Goal(seq=0, t_ns=0, radius_m=10.0, gap_next_rad=math.pi / 2, gap_prev_rad=math.pi / 2,
          model="double_integrator", max_accel_mps2=1.0, inner_gain_per_s=4.0)


def _reference_velocity(cmd, heading, offset):
    return tuple(dynamics.unicycle_reference_velocity(np.array([heading]), np.array([cmd]), offset)[0].tolist())


@given(finite, finite, angle, st.floats(0.05, 5.0))
def test_unicycle_map_unsaturated_moves_the_offset_point_at_u(ux, uy, heading, offset):
    cmd, applied = unicycle_input((ux, uy), heading, offset, 1e6, 1e6)
    assert applied == (ux, uy)  # nothing clipped: the law's command is what the point does
    assert _reference_velocity(cmd, heading, offset) == pytest.approx((ux, uy), abs=1e-9)


@given(finite, finite, angle, st.floats(0.05, 5.0), st.floats(0.1, 5.0), st.floats(0.1, 5.0))
def test_unicycle_map_saturates_and_reports_what_it_applied(ux, uy, heading, offset, vmax, wmax):
    (v, w), applied = unicycle_input((ux, uy), heading, offset, vmax, wmax)
    assert abs(v) <= vmax and abs(w) <= wmax
    assert applied == pytest.approx(_reference_velocity((v, w), heading, offset), abs=1e-9)
    # the world's own saturation leaves the robot's saturated input as it is, bit for bit
    assert dynamics.saturate(dynamics_model_unicycle(offset, vmax, wmax), np.array([[v, w]])).tolist() == [[v, w]]


def dynamics_model_unicycle(offset, vmax, wmax):
    from world.scenario.specs import UnicycleModel
    return UnicycleModel(offset_m=offset, max_speed_mps=vmax, max_turn_rate_rad_s=wmax)


@given(finite, finite, finite, finite, st.floats(0.1, 20.0), st.floats(0.1, 10.0))
def test_double_integrator_loop_saturates_keeping_the_direction(ux, uy, vx, vy, k, amax):
    from world.scenario.specs import DoubleIntegratorModel

    (ax, ay), reached = double_integrator_input((ux, uy), (vx, vy), k, amax)
    want = (k * (ux - vx), k * (uy - vy))
    assert math.hypot(ax, ay) <= amax
    if math.hypot(*want) <= amax:
        assert (ax, ay) == want and reached == (ux, uy)
    else:
        assert ax * want[1] - ay * want[0] == pytest.approx(0.0, abs=1e-9 * max(1.0, math.hypot(*want)) ** 2)
        assert ax * want[0] + ay * want[1] > 0
        assert reached == pytest.approx((vx + ax / k, vy + ay / k))
    model = DoubleIntegratorModel(max_accel_mps2=amax, inner_gain_per_s=k)
    assert dynamics.saturate(model, np.array([[ax, ay]])).tolist() == [[ax, ay]]


def _sense(heading=None, vel=None, t_ns=0):
    return Sense(0, t_ns, (-30.0, 5.0, 0.0, 0.0), (3.0, 20.0, 0.0, 0.0), (4.0, -20.0, 0.0, 0.0), (0.0, 0.0),
                 heading=heading, vel=vel)


def _started(goal, sense):
    """The law's state after a first sense, so that the next one commands a velocity."""
    return law.step(sense, goal, law.initial_state())[1]


def test_unicycle_step_corrects_vstar_by_what_was_applied():
    goal = dataclasses.replace(UNI, model_max_speed_mps=0.05, max_turn_rate_rad_s=0.05)
    start = _started(goal, _sense(heading=2.0))
    sense = _sense(heading=2.0, t_ns=10**7)
    u, bare = law.step(sense, goal, start)
    cmd, state = unicycle_step(sense, goal, start)
    (v, w), applied = unicycle_input(u, 2.0, goal.offset_m, goal.model_max_speed_mps, goal.max_turn_rate_rad_s)
    assert cmd == (v, w) and applied != u  # this sense saturates
    assert state.u == applied
    assert state.vstar == pytest.approx((bare.vstar[0] + applied[0] - u[0], bare.vstar[1] + applied[1] - u[1]))
    assert state.w == pytest.approx((applied[0] - state.d[0], applied[1] - state.d[1]))


def test_unsaturated_model_steps_leave_the_law_state_untouched():
    goal = dataclasses.replace(UNI, model_max_speed_mps=1e6, max_turn_rate_rad_s=1e6)
    sense = _sense(heading=0.3)
    u, bare = law.step(sense, goal, law.initial_state())
    _, state = unicycle_step(sense, goal, law.initial_state())
    assert state == bare
    di = dataclasses.replace(DI, max_accel_mps2=1e6)
    _, state = double_integrator_step(_sense(vel=(0.5, 0.5)), di, law.initial_state())
    assert state == law.step(_sense(vel=(0.5, 0.5)), di, law.initial_state())[1]


def test_double_integrator_step_corrects_vstar_by_what_it_can_reach():
    start = _started(DI, _sense(vel=(0.0, 0.0)))
    sense = _sense(vel=(1.0, -1.0), t_ns=10**7)
    u, bare = law.step(sense, DI, start)
    a, state = double_integrator_step(sense, DI, start)
    assert math.hypot(*a) <= DI.max_accel_mps2
    reached = (1.0 + a[0] / DI.inner_gain_per_s, -1.0 + a[1] / DI.inner_gain_per_s)
    assert state.u == pytest.approx(reached)
    assert state.vstar == pytest.approx((bare.vstar[0] + reached[0] - u[0], bare.vstar[1] + reached[1] - u[1]))


def test_no_own_state_sensed_means_no_motion():
    assert unicycle_step(_sense(), UNI, law.initial_state())[0] == (0.0, 0.0)
    assert double_integrator_step(_sense(), DI, law.initial_state())[0] == (0.0, 0.0)


def test_a_point_goal_gets_the_law_itself():
    point = dataclasses.replace(UNI, model="point")
    assert controller(point) is law.step
    assert controller(UNI) is unicycle_step and controller(DI) is double_integrator_step


def test_heading_turns_to_the_direction_of_motion():
    """Under a constant command u the map gives θ' = ω = |u|/l · sin(φ - θ), whose solution is
    tan((φ - θ)/2) = tan((φ - θ0)/2) e^{-|u| t / l}: the heading converges to u's direction φ."""
    u, offset, dt = (1.2, 0.9), 0.5, 1e-3
    speed, phi = math.hypot(*u), math.atan2(u[1], u[0])
    theta0 = phi - 2.5
    pos, heading = np.zeros((1, 2)), np.array([theta0])
    for k in range(1, 3001):
        cmd, applied = unicycle_input(u, float(heading[0]), offset, 1e6, 1e6)
        assert applied == u
        pos, heading = dynamics.unicycle_step(pos, heading, np.array([cmd]), offset, 0.0, dt)
        if k % 500 == 0:
            t = k * dt
            want = phi - 2.0 * math.atan(math.tan(1.25) * math.exp(-speed * t / offset))
            assert float(heading[0]) == pytest.approx(want, abs=5e-3), t
    assert abs(float(heading[0]) - phi) < 1e-3
