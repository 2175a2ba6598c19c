"""zenform.testing (the pytest plugin) without processes: the fault helpers' entries, as the
scenario validator takes them; one-line refusals; the run's assertions and their messages; and
the plugin's import, which must stay light (pytest loads it in every suite)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import zenform.testing as zt
from tests.conftest import ROOT, SCENARIOS
from world.scenario.faultplan import KINDS
from zenform.testing.swarm import SwarmError, SwarmRun, build, find_scenario


def built(tmp_path: Path, faults, robots: int = 12, **kw):
    return build(SCENARIOS / "uniform_circle.toml", tmp_path / "s.toml", law=kw.pop("law", None), params=None,
                 faults=faults, robots=robots, duration_s=None, seed=None, realtime=False, overrides=kw or None)


def test_every_fault_kind_has_a_helper_whose_entry_the_scenario_takes(tmp_path):
    specs = [zt.delay(80, jitter_ms=5), zt.drop(0.2, link="cmd"), zt.burst(0.1, burst_ticks=3), zt.duplicate(0.1),
             zt.reorder(0.1), zt.noise(0.5, 0.1), zt.bias((1.0, 0.0)), zt.occlude("both", robots=[2]),
             zt.partition("0-2", start_s=1.0, end_s=2.0), zt.kill(3, at_s=2.0), zt.restart([3], at_s=4.0),
             zt.freeze([4], start_s=1.0, end_s=3.0), zt.babble([5], start_s=1.0, end_s=2.0)]
    assert {s.kind for s in specs} == set(KINDS)
    scenario = built(tmp_path, specs)
    assert [f.kind for f in scenario.faults] == [s.kind for s in specs]
    assert scenario.faults[0].delay_ms == 80 and scenario.faults[0].jitter_ms == 5
    assert scenario.faults[1].link == "cmd" and scenario.faults[7].robots == (2,)
    assert scenario.faults[8].robots == (0, 1, 2) and scenario.faults[9].robots == (3,)
    assert (tmp_path / "s.toml").read_text().count("[[faults]]") == len(specs)


def test_a_share_of_links_is_drawn_from_the_seed(tmp_path):
    a = built(tmp_path, [zt.delay(80, links=0.3)]).faults[0].robots
    b = built(tmp_path, [zt.delay(80, links=0.3)]).faults[0].robots
    assert a == b and len(a) == 4  # round(0.3 * 12), the same robots every time
    assert len(built(tmp_path, [zt.drop(0.1, links=0.01)]).faults[0].robots) == 1  # at least one
    assert built(tmp_path, [zt.drop(0.1, links=1.0)]).faults[0].robots == tuple(range(12))


@pytest.mark.parametrize(("faults", "message"), [
    ([zt.drop(1.5)], r"faults\[0\]\.probability: must be <= 1"),
    ([zt.delay(80, links=1.3)], r"delay\(links=1\.3\): links is the share of the robots' links it hits, in \(0, 1\]"),
    ([zt.kill([12], at_s=1.0)], r"faults\[0\]\.robots: robot 12 does not exist"),
    ([zt.kill([1], at_s=99.0)], r"faults\[0\]\.start_s: must be before the end of the run"),
])
def test_a_bad_fault_is_the_scenarios_one_line_error(tmp_path, faults, message):
    with pytest.raises(SwarmError, match=message) as err:
        built(tmp_path, faults)
    assert "\n" not in str(err.value)


def test_robots_and_links_together_are_refused():
    with pytest.raises(ValueError, match=r"delay\(\): give robots or links, not both"):
        zt.delay(80, robots=[1], links=0.5)


def test_a_bad_law_an_unknown_field_or_a_missing_file_is_one_line(tmp_path):
    with pytest.raises(SwarmError, match=r"control\.law: law 'nosuchlaw:make': no module named 'nosuchlaw'"):
        built(tmp_path, [], law="nosuchlaw:make")
    with pytest.raises(SwarmError, match=r"set: the scenario has no field 'control\.k_x'"):
        built(tmp_path, [], **{"control.k_x": 1.0})
    with pytest.raises(SwarmError, match=r"nope\.toml: no such scenario file \(tried nope\.toml, "):
        find_scenario("nope.toml", [tmp_path])
    assert find_scenario("scenarios/uniform_circle.toml", [ROOT]) == SCENARIOS / "uniform_circle.toml"


def test_the_assertions_name_the_figure_and_where_the_files_are(tmp_path):
    summary = {"radial_error_max_m": 0.25, "spacing_error_max_rad": 0.03, "min_pair_distance_m": 4.0,
               "order_violations": 2, "convergence_time_s": None, "deadline_misses": 3, "sim_time_s": 10.0}
    run = SwarmRun("processes", "ring-1", tmp_path, tmp_path / "s.toml", summary, tmp_path / "r.mcap",
                   {"raised": 5})
    cases = [(lambda: run.converged_within(40.0), "did not converge within 40 s: converged never (radial error "
              "0.25 m, spacing error 0.03 rad at 10 s)"),
             (run.kept_order, "order violations 2 (expected 0)"),
             (lambda: run.errors_below(radial_m=0.1), "radial error 0.25 m at 10 s, not below 0.1 m"),
             (lambda: run.errors_below(spacing_rad=0.01), "spacing error 0.03 rad at 10 s, not below 0.01 rad"),
             (lambda: run.kept_distance(5.0), "min pair distance 4 m (expected >= 5 m)"),
             (run.no_deadline_misses, "deadline misses 3 (expected 0)"),
             (run.no_law_failures, "law failures raised 5 (expected none)")]
    for call, what in cases:
        with pytest.raises(AssertionError) as err:
            call()
        assert str(err.value) == f"ring-1 (processes): {what}; log {tmp_path / 'r.mcap'} (run files in {tmp_path})"
    good = SwarmRun("exact", "ring-2", tmp_path, tmp_path / "s.toml", {**summary, "convergence_time_s": 12.5,
                                                                      "order_violations": 0}, None)
    assert good.converged_within(12.5) and good.kept_order() and good.errors_below(radial_m=1.0)
    with pytest.raises(AssertionError, match=r"converged 12\.5 s .*; ran in process, no log \(scenario "):
        good.converged_within(12.0)


def test_an_unknown_mode_is_refused(zenform_swarm):
    with pytest.raises(SwarmError, match=r"mode='lockstep': expected one of 'exact', 'processes'"):
        zenform_swarm("scenarios/uniform_circle.toml", mode="lockstep")


def test_the_plugin_imports_nothing_heavy():
    code = ("import sys, zenform.testing; heavy = [m for m in ('numpy', 'zenoh', 'world', 'agents', 'protocol', "
            "'zenform.study', 'mcap') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
