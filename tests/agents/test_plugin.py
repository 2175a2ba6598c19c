"""The plug-in law's contract: loading by import path, the scenario's checks, the goal on the
wire, and the guard that keeps a failing law from taking a robot down."""

from __future__ import annotations

import math
import sys
import time

import pytest

from agents.in_process import InProcessRobots
from agents.plugin import FunctionLaw, Guard, load
from protocol import Goal, Sense
from tests.conftest import SCENARIOS
from world.scenario.file import ScenarioError, load_scenario, parse_scenario

LAW_SOURCE = '''
import math, time
from agents.plugin import FunctionLaw

def make(params):
    gain = params.get("gain", 1.0)
    if not isinstance(gain, (int, float)) or gain <= 0:
        raise ValueError(f"gain must be > 0, got {gain!r}")
    fail, after = params.get("fail", ""), params.get("after", 0)
    def step(sense, goal, n):
        n += 1
        if n > after:
            if fail == "raise":
                raise RuntimeError("boom")
            if fail == "nan":
                return (math.nan, 0.0), n
            if fail == "pair":
                return "not a pair", n
            if fail == "sleep":
                time.sleep(0.3)
        x, y = -sense.target[0], -sense.target[1]
        rho = math.hypot(x, y) or 1.0
        e = gain * (goal.radius_m - rho) / rho
        return (e * x, e * y), n
    return FunctionLaw(lambda: 0, step)

def not_a_factory():
    return None

def two_args(a, b):
    return None

class NoStep:
    initial_state = staticmethod(lambda: 0)

def no_step(params):
    return NoStep()

def bad_step(params):
    return FunctionLaw(lambda: 0, lambda sense: ((0.0, 0.0), 0))
'''


@pytest.fixture()
def userlaw(tmp_path, monkeypatch):
    """A user's package `userlaw_pkg`, outside the repository, importable in this process."""
    pkg = tmp_path / "userlaw_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(LAW_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "userlaw_pkg"
    sys.modules.pop("userlaw_pkg", None)


def scenario_doc(law: str, params: dict | None = None, **top) -> dict:
    doc = load_scenario(SCENARIOS / "uniform_circle.toml").to_dict()
    doc["control"]["law"] = law
    if params is not None:
        doc["control"]["params"] = params
    doc.update(top)
    return doc


def refusal(doc: dict) -> str:
    with pytest.raises(ScenarioError) as err:
        parse_scenario(doc, "s.toml")
    text = str(err.value)
    assert "\n" not in text
    return text


def test_every_shipped_scenario_keeps_its_dict_and_goals(userlaw):
    for path in sorted(SCENARIOS.glob("*.toml")):
        sc = load_scenario(path)
        assert "law" not in sc.to_dict()["control"] and "params" not in sc.to_dict()["control"]
        assert all(not g.law and b"law" not in g.encode() for g in sc.goals())


def test_a_plug_in_law_is_in_the_dict_the_goals_and_reads_back(userlaw):
    sc = parse_scenario(scenario_doc(f"{userlaw}:make", {"gain": 0.5}, mode="realtime", tick_hz=50.0))
    assert sc.to_dict()["control"]["law"] == f"{userlaw}:make"
    assert sc.to_dict()["control"]["params"] == {"gain": 0.5}
    assert parse_scenario(sc.to_dict()) == sc
    goal = sc.goals()[0]
    assert (goal.law, goal.law_params, goal.law_deadline_s) == (f"{userlaw}:make", '{"gain": 0.5}', 2.0 / 50.0)
    assert Goal.decode(goal.encode()) == goal


@pytest.mark.parametrize(("law", "params", "words"), [
    ("no_such_pkg_xyz:make", None, "control.law: law 'no_such_pkg_xyz:make': no module named 'no_such_pkg_xyz'"),
    ("{pkg}:missing", None, "has no attribute 'missing'"),
    ("{pkg}:not_a_factory", None, "the factory must take one argument"),
    ("{pkg}:two_args", None, "the factory must take one argument"),
    ("{pkg}:no_step", None, "has no step()"),
    ("{pkg}:bad_step", None, "step must take 3 argument(s)"),
    ("{pkg}", None, "is not an import path"),
    ("{pkg}:make", {"gain": -1}, "control.params: law '{pkg}:make' refused its params: gain must be > 0, got -1"),
])
def test_a_law_that_cannot_be_used_is_refused_in_one_line(userlaw, law, params, words):
    assert words.format(pkg=userlaw) in refusal(scenario_doc(law.format(pkg=userlaw), params))


def test_params_without_a_law_are_refused():
    doc = scenario_doc("", {"k": 1})
    assert "control.params: given without control.law" in refusal(doc)


def test_the_shipped_pursuit_law_checks_its_params():
    assert "k must be a number > 0" in refusal(scenario_doc("agents.pursuit:make", {"k": 0}))
    assert "unknown parameter 'gain'" in refusal(scenario_doc("agents.pursuit:make", {"gain": 1}))


def _sense(t: int) -> Sense:
    return Sense(tick=t, t_ns=t * 10_000_000, target=(-30.0, -40.0, 0.0, 0.0))


GOAL = Goal(seq=0, t_ns=0, radius_m=100.0, gap_next_rad=1.0, gap_prev_rad=1.0)


@pytest.mark.parametrize(("fail", "kind"), [("raise", "raised"), ("nan", "not_finite"), ("pair", "bad_output")])
def test_a_failing_law_holds_its_last_command_and_is_announced_once(userlaw, fail, kind):
    made = load(f"{userlaw}:make", {"fail": fail, "after": 2})
    announced = []
    guard = Guard(made.step, made.initial_state(), None, lambda k, d: announced.append((k, d)))
    good = [guard.answer(_sense(t), GOAL) for t in range(2)]
    assert good == [(30.0, 40.0)] * 2  # me at (30, 40), 50 m out: (R - rho)/rho = 1
    held = [guard.answer(_sense(t), GOAL) for t in range(2, 7)]
    assert held == [good[1]] * 5 and all(math.isfinite(v) for v in good[1])
    assert guard.counts == {kind: 5} and [k for k, _ in announced] == [kind]


def test_a_law_slower_than_its_deadline_is_cut_short_and_held(userlaw):
    made = load(f"{userlaw}:make", {"fail": "sleep", "after": 1})
    guard = Guard(made.step, made.initial_state(), 0.05)
    first = guard.answer(_sense(0), GOAL)
    assert guard.answer(_sense(1), GOAL) == first  # the step sleeps 0.3 s: held at the deadline
    assert guard.answer(_sense(2), GOAL) == first  # still busy with the last one: held at once
    assert guard.counts == {"too_slow": 2}
    time.sleep(0.4)
    assert guard.answer(_sense(3), GOAL) == first and guard.counts == {"too_slow": 3}


def test_in_process_robots_count_failures_across_restarts(userlaw):
    sc = parse_scenario(scenario_doc(f"{userlaw}:make", {"fail": "raise", "after": 3}))
    goal = sc.goals()[0]
    robots = InProcessRobots(goal, 2)
    for t in range(5):
        robots.answer(0, _sense(t), goal)
    robots.restart(0)
    for t in range(5):
        robots.answer(0, _sense(t), goal)
    assert robots.failures() == {"raised": 4}


def test_function_law_is_a_law():
    from agents.plugin import PAPER, Law

    assert isinstance(PAPER, Law) and isinstance(FunctionLaw(lambda: 0, lambda s, g, x: ((0.0, 0.0), x)), Law)
