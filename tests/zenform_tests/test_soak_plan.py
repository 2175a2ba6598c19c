"""zenform.host.soak without processes: the seeded chaos plan, the realtime copy of a scenario,
the verb's refusals, and the world's fixed-size sample series it relies on."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from world.node.run_summary import Samples
from world.scenario.faultplan import parse_chaos_plan
from zenform.host.soak import (
    KINDS,
    PROCESS_STEPS,
    ROUTER_CLEAR_S,
    SETTLE_S,
    WARMUP_S,
    chaos_plan,
    realtime_scenario,
    tail_s,
    toml_value,
)

SCENARIO = "scenarios/uniform_circle.toml"


def _plan(seed: int, robots: int = 9, duration: float = 60.0, every: float = 5.0):
    return chaos_plan(np.random.default_rng(seed), robots, duration, every)


@pytest.mark.parametrize("seed", range(20))
def test_the_plan_keeps_its_rules(seed):
    duration = 600.0
    steps = _plan(seed, robots=30, duration=duration)
    assert steps == _plan(seed, robots=30, duration=duration)  # seeded: the same plan every time
    assert {s.kind for s in steps} == set(KINDS)
    ats = [s.at_s for s in steps]
    assert ats == sorted(ats) and ats[0] >= WARMUP_S
    end = duration - tail_s(duration)
    busy: dict[int, float] = {}
    for i, s in enumerate(steps):
        assert s.at_s + s.duration_s <= end + 1e-6  # every window closes before the quiet tail
        if s.kind == "router":
            # every earlier window (and its robots' settling) is over, the next step waits for the clients
            assert all(p.at_s + p.duration_s <= s.at_s + 1e-6 for p in steps[:i])
            assert i + 1 == len(steps) or steps[i + 1].at_s >= s.at_s + s.duration_s + ROUTER_CLEAR_S - 1e-6
            assert s.plan == ()
            continue
        # what goes to the world is a plan the world takes (times from its now)
        faults = parse_chaos_plan(list(s.plan), 30, duration, s.at_s)
        assert {f.kind for f in faults} <= {s.kind, "restart"}
        if s.kind in PROCESS_STEPS:
            (rid,) = s.robots
            assert busy.get(rid, 0.0) <= s.at_s  # one process fault on a robot at a time
            busy[rid] = s.at_s + s.duration_s + SETTLE_S
        if s.kind == "kill":
            assert [f.kind for f in faults] == ["kill", "restart"]
        if s.kind == "delay":
            f = faults[0]
            assert (f.delay_ms + 2 * f.jitter_ms) * 1e-3 < 0.36  # inside the delay margin at k = 1


def test_a_minute_at_nine_robots_has_every_kind_for_most_seeds():
    every_kind = [s for s in range(30) if {x.kind for x in _plan(s)} == set(KINDS)]
    assert len(every_kind) >= 10
    assert all(len(_plan(s)) >= 6 for s in range(30))


def test_the_realtime_copy_reads_back_as_the_scenario():
    sc, text = realtime_scenario(SCENARIO, 5, 42.0, 7)
    assert (sc.mode, sc.count, sc.duration_s, sc.seed) == ("realtime", 5, 42.0, 7)
    assert 'mode = "realtime"' in text


def test_toml_values():
    assert toml_value({"a b": [1, 2.5, True, "x\"\x7f"], "n": None}) == '{"a b" = [1, 2.5, true, "x\\"\\u007f"]}'
    assert toml_value(float("inf")) == "inf" and toml_value(1e-05) == "1e-05"


@pytest.mark.parametrize(("argv", "says"), [
    (["--duration", "ten minutes"], "argument --duration: expected a duration such as"),
    (["--duration=-5s"], "argument --duration: expected a duration > 0 s"),
    (["--chaos-every", "0"], "argument --chaos-every: expected a duration > 0 s"),
    (["--duration", "15s"], "a soak needs at least"),
    (["--duration", "60s", "--chaos-every", "2m"], "--chaos-every 120 s: longer than"),
    (["--robots", "0"], "argument --robots: expected a whole number >= 1"),
])
def test_bad_arguments_are_refused_in_one_line(argv, says, tmp_path):
    p = subprocess.run([sys.executable, "-m", "zenform", "soak", SCENARIO, "--out", str(tmp_path), *argv],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert says in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "Traceback" not in p.stderr and list(tmp_path.iterdir()) == []


def test_samples_keep_the_first_and_the_newest():
    s = Samples(3)
    assert len(s) == 0 and not s and list(s) == []
    for x in (1.0, 2.0, 3.0, 4.0, 5.0):
        s.append(x)
    assert len(s) == 5 and s[0] == 1.0 and s[-1] == 5.0 and s[-3] == 3.0
    assert list(s) == [3.0, 4.0, 5.0] and np.asarray(s).tolist() == [3.0, 4.0, 5.0]
    with pytest.raises(IndexError):
        s[1]  # neither the first nor among the newest three
    s2 = Samples(10)
    for x in (0.5, 0.25):
        s2.append(x)
    assert s2.values().tolist() == [0.5, 0.25] and s2[1] == 0.25
