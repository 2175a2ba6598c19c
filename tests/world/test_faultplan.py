"""The fault plan: chaos plans, robot sets, describe/plain, the delay-margin warning."""

from __future__ import annotations

import copy

import pytest

from world.scenario.faultplan import (
    Fault,
    delay_margin_warnings,
    parse_chaos_plan,
    parse_fault,
    parse_robot_set,
)
from world.scenario.toml_reader import ScenarioError, Table

ROBOTS, DURATION_S = 9, 10.0


def chaos(plan: object, now_s: float = 2.0) -> list[Fault]:
    return parse_chaos_plan(plan, ROBOTS, DURATION_S, now_s)


def refusal(plan: object, now_s: float = 2.0) -> str:
    with pytest.raises((ScenarioError, ValueError)) as info:
        chaos(plan, now_s)
    return str(info.value)


def test_chaos_times_count_from_now():
    faults = chaos([{"kind": "drop", "probability": 0.5, "start_s": 1.0, "end_s": 3.0},
                    {"kind": "kill", "robots": [4]}, {"kind": "partition", "robots": "0-2"}], now_s=2.5)
    assert faults == [Fault("drop", 3.5, 5.5, robots=tuple(range(ROBOTS)), probability=0.5),
                      Fault("kill", 2.5, robots=(4,)), Fault("partition", 2.5, robots=(0, 1, 2))]


def test_chaos_empty_plan_and_the_input_left_alone():
    assert chaos([]) == []
    plan = [{"kind": "delay", "delay_ms": 20, "start_s": 1}]
    before = copy.deepcopy(plan)
    chaos(plan)
    assert plan == before


@pytest.mark.parametrize(("plan", "message"), [
    (None, "expected a list of faults"),
    ({"kind": "drop"}, "expected a list of faults"),
    ([{"kind": "partition"}, 3], "fault 1 is not a table"),
    ([{"kind": "gremlin"}], "chaos: chaos[0].kind: unknown kind 'gremlin' (expected one of delay, drop, burst, "
                            "duplicate, reorder, noise, bias, occlude, partition, kill, freeze, restart, babble)"),
    ([{"kind": "partition"}, {"kind": "drop", "probability": 2}], "chaos: chaos[1].probability: must be <= 1, got 2"),
    ([{"kind": "drop"}], "chaos: chaos[0].probability: missing (required)"),
    ([{"kind": "kill", "robots": [9]}], "chaos: chaos[0].robots: robot 9 does not exist (robots.count = 9: ids 0-8)"),
    ([{"kind": "freeze", "start_s": 1, "end_s": 0.5}], "chaos: chaos[0].end_s: must be after start_s (3), got 2.5"),
    ([{"kind": "freeze", "end_s": None}], "chaos: chaos[0].end_s: expected a number, got NoneType"),
    ([{"kind": "kill", "end_s": 3}], "chaos: chaos[0].end_s: unknown key (expected one of kind, robots, start_s)"),
    ([{"kind": "partition", "start_s": 8}], "chaos: chaos[0].start_s: must be before the end of the run (10 s), got 10"),
    ([{"kind": "partition", "start_s": -3}], "chaos: chaos[0].start_s: must be >= 0, got -1"),
    ([{"kind": "partition", "start_s": [1]}], "float() argument must be a string or a real number, not 'list'"),
    ([{"kind": "partition", "end_s": {}}], "float() argument must be a string or a real number, not 'dict'"),
    ([{"kind": "partition", "start_s": 10**400}], "int too large to convert to float"),
])
def test_chaos_refusals(plan, message):
    assert refusal(plan) == message


def test_chaos_refusals_are_scenario_or_value_errors_only():
    for plan in ([{"kind": "partition", "start_s": [1]}], [{"kind": "partition", "start_s": 10**400}], 7):
        with pytest.raises(ValueError):
            chaos(plan)
    with pytest.raises(ScenarioError):
        chaos([{"kind": "drop"}])


@pytest.mark.parametrize(("value", "ids"), [
    ("all", tuple(range(ROBOTS))), (" all ", tuple(range(ROBOTS))), ("0-2", (0, 1, 2)), ("1,3,5-7", (1, 3, 5, 6, 7)),
    ("4", (4,)), ([3, 0, 3], (0, 3)),
])
def test_robot_sets(value, ids):
    assert parse_robot_set(value, ROBOTS) == ids


@pytest.mark.parametrize(("value", "problem"), [
    ("5-2", "range '5-2' runs backwards"),
    ("0-99999999999", "robot 99999999999 does not exist (robots.count = 9: ids 0-8)"),
    ("x", "expected ids like [0, 3], \"0-4\" or \"all\", got 'x'"),
    ("\u00b9", "expected ids like [0, 3], \"0-4\" or \"all\", got '\u00b9'"),  # a digit to isdigit(), not to int()
    ("0-\u0663", "expected ids like [0, 3], \"0-4\" or \"all\", got '0-\u0663'"),
    ([], "expected a non-empty list of robot ids, a range string like \"0-4\", or \"all\""),
    ([True], "expected integer robot ids, got True"),
    ([-1], "robot -1 does not exist (robots.count = 9: ids 0-8)"),
])
def test_robot_set_refusals_are_returned_as_text(value, problem):
    assert parse_robot_set(value, ROBOTS) == problem


FAULTS = [
    Fault("delay", 1.0, 4.0, robots=(0, 1, 2, 5), link="cmd", delay_ms=40.0, jitter_ms=5.0),
    Fault("burst", 0.0, robots=(3,), probability=0.1, burst_ticks=4.0),
    Fault("bias", 2.0, 3.0, robots=tuple(range(ROBOTS)), bias_m=(1.0, -1.0), bias_mps=(0.0, 0.5)),
    Fault("occlude", 0.5, robots=(8,), side="both"),
    Fault("restart", 6.0, robots=(2,)),
]


@pytest.mark.parametrize("fault", FAULTS, ids=[f.kind for f in FAULTS])
def test_plain_parses_back_to_the_same_fault(fault):
    plain = fault.plain()
    assert set(plain) <= {"kind", "start_s", "end_s", "robots", "link", "delay_ms", "jitter_ms", "probability",
                          "burst_ticks", "bias_m", "bias_mps", "side"}
    assert parse_fault(Table(plain, "faults[0]", "t"), ROBOTS, DURATION_S) == fault


def test_describe():
    assert [f.describe() for f in FAULTS] == [
        "delay(link=cmd, delay_ms=40.0, jitter_ms=5.0) on robots 0-2,5 from 1 s until 4 s",
        "burst(link=sense, probability=0.1, burst_ticks=4.0) on robots 3 from 0 s",
        "bias(bias_m=[1.0, -1.0], bias_mps=[0.0, 0.5]) on robots 0-8 from 2 s until 3 s",
        "occlude(side=both) on robots 8 from 0.5 s",
        "restart() on robots 2 from 6 s",
    ]


def test_active_window_is_half_open():
    f = Fault("drop", 1.0, 2.0, probability=1.0)
    assert [f.active(t) for t in (0.99, 1.0, 1.99, 2.0)] == [False, True, True, False]
    assert Fault("drop", 1.0, probability=1.0).active(1e9)


def test_delay_margin_warnings():
    faults = (Fault("delay", 0.0, delay_ms=100.0, jitter_ms=10.0), Fault("delay", 0.0, link="cmd", delay_ms=10.0),
              Fault("drop", 0.0, probability=1.0))
    assert delay_margin_warnings(faults, k_r=1.0, k_theta=1.0) == []
    (warning,) = delay_margin_warnings(faults, k_r=1.0, k_theta=4.0)  # 4 · 0.12 s (delay + 2 jitters) >= 0.36
    assert warning.startswith("sense delay 100 ms (+10 ms jitter) with k_theta = 4, k_r = 1: k·delay = 0.48")
    assert len(delay_margin_warnings(faults, k_r=70.0, k_theta=1.0)) == 2  # 70 · 0.01 s = 0.7 >= 0.65
