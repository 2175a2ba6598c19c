"""The run summary names a robot model that is not a point, with its limits; a point's is unchanged."""

from __future__ import annotations

from zenform.summary import format_summary, robot_model_of

POINT = {"scenario": "uniform-circle", "robots": 9, "ticks": 1000, "sim_time_s": 10.0, "wall_time_s": 3.75,
         "radial_error_max_m": 0.0494, "spacing_error_max_rad": 0.0262, "min_pair_distance_m": 19.1,
         "initial_min_pair_distance_m": 19.1, "order_violations": 0, "convergence_time_s": None,
         "deadline_misses": 0, "rejected_messages": 0, "log_path": "runs/uniform-circle.mcap"}

README_SUMMARY = """\
uniform-circle: 9 robots, 1000 ticks (10.00 s simulated) in 3.75 s
  radial error    0.0494 m     spacing error  0.0262 rad
  min distance    19.10 m (initially 19.10 m)     order violations 0
  converged       never     deadline misses 0     rejected messages 0
  log             runs/uniform-circle.mcap"""


def _robots(**keys) -> dict:
    return {"robots": {"count": 9, "initial": {"kind": "random"}, "lost_policy": "hold", **keys}}


def test_a_point_models_summary_is_what_it_always_was():
    assert robot_model_of(_robots()) is None  # a point scenario has no model key at all
    assert robot_model_of(_robots(model="point")) is None
    assert robot_model_of({}) is None and robot_model_of(None) is None
    assert format_summary(POINT) == README_SUMMARY


def test_a_unicycle_is_named_with_its_limits():
    model = robot_model_of(_robots(model="unicycle", offset_m=0.5, max_speed_mps=20.0, max_turn_rate_rad_s=2.0))
    assert model == {"model": "unicycle", "offset_m": 0.5, "max_speed_mps": 20.0, "max_turn_rate_rad_s": 2.0}
    lines = format_summary({**POINT, "robot_model": model}).splitlines()
    assert lines[0] == README_SUMMARY.splitlines()[0] and lines[2:] == README_SUMMARY.splitlines()[1:]
    assert lines[1] == "  robot model     unicycle (offset 0.5 m, max speed 20 m/s, max turn rate 2 rad/s)"


def test_a_double_integrator_is_named_with_its_limits_and_critical_gain():
    model = robot_model_of(_robots(model="double_integrator", max_accel_mps2=30.0, inner_gain_per_s=2.0,
                                   offset_m=0.5))  # a key of another model is not its limit
    assert model == {"model": "double_integrator", "max_accel_mps2": 30.0, "inner_gain_per_s": 2.0}
    text = format_summary({**POINT, "robot_model": {**model, "critical_inner_gain_per_s": 0.498753}})
    assert ("  robot model     double_integrator (max accel 30 m/s², inner gain 2 1/s, stable above 0.499 1/s)"
            in text.splitlines())


def test_a_model_this_build_does_not_know_is_named_with_what_it_gives():
    model = robot_model_of(_robots(model="hovercraft", max_speed_mps=3.0, colour="red"))
    assert model == {"model": "hovercraft", "max_speed_mps": 3.0}
    assert "robot model     hovercraft (max speed 3 m/s)" in format_summary({**POINT, "robot_model": model})
