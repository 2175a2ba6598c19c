"""zenform sweep: the study file, the executors against each other, resuming, the table and figures."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import pytest

from tests.conftest import ROOT, SCENARIOS
from world import load_scenario, parse_scenario, reference_run
from world.scenario.toml_reader import tomllib
from zenform.cli import main
from zenform.study.exact import SUMMARY_KEYS, run_exact
from zenform.study.fast import run_fast
from zenform.study.figures import draw_figures, format_table, power_fit
from zenform.study.limits import fast_unsupported
from zenform.study.runner import RESULTS, load_results, run_points
from zenform.study.spec import METRICS, StopRule, load_study
from zenform.study.toml_out import dumps

STUDIES = ROOT / "studies"

# fast against exact: every float metric within this relative difference (or 1e-12 absolute),
# every count equal, every time (convergence, first order violation) within one tick.
FAST_REL_TOL = 1e-9
TIMES = ("convergence_time_s", "first_order_violation_s", "sim_time_s")


def write_study(tmp: Path, body: str, scenario: str = "uniform_circle.toml") -> Path:
    path = tmp / "study.toml"
    path.write_text(f'scenario = "{SCENARIOS / scenario}"\n' + body)
    return path


def sweep(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["sweep", *args])
    out, err = capsys.readouterr()
    return code, out, err


# --- bad input: one line, exit code 2, before any point runs -----------------------------


@pytest.mark.parametrize(("body", "expected"), [
    ('[axes]\n"control.k_gain" = [1, 2]\n', "study.toml: axes.control.k_gain: the scenario has no field 'control.k_gain'"),
    ('[axes]\n"faults[0].delay_ms" = [1, 2]\n', "the scenario has no field 'faults[0].delay_ms'"),
    ('[axes]\nk = { fields = ["control.k_r", "control.kr"], values = [1] }\n', "axes.k: the scenario has no field 'control.kr'"),
    ('[set]\ncontrol.gain = 2\n', "set.control.gain: the scenario has no field 'control.gain'"),
    ("[axes]\nseed = []\n", "axes.seed: the axis is empty"),
    ('[axes]\nseed = "5..2"\n', "is empty (it runs backwards)"),
    ("[axes]\nrobots = [5, 0, 9]\n", "point 1 (robots.count=0): robots.count: must be >= 1, got 0"),
    ('[axes]\n"control.feedforward" = ["known", "psychic"]\n', "point 1 (control.feedforward=psychic)"),
    ('[set]\n"control.k_r" = -1\n', "point 0 (the base scenario): control.k_r: must be > 0"),
    ('[stop]\nuntil = "bored"\n', "stop.until: 'bored' is not one of end, converged"),
    ('[axes]\nseed = [1]\n[[figures]]\nx = "k"\ny = "convergence_time_s"\nfile = "a.png"\n',
     "figures[0].x: 'k' is not an axis of the study"),
    ('[axes]\nseed = [1]\n[[figures]]\nx = "seed"\ny = "speed"\nfile = "a.png"\n', "'speed' is not a metric"),
    ("colour = 3\n", "colour: unknown key"),
    ('executor = "quantum"\n', "executor: 'quantum' is not one of exact, fast, processes"),
])
def test_bad_study_is_one_line_exit_2_before_anything_runs(tmp_path, capsys, body, expected):
    study = write_study(tmp_path, body)
    code, out, err = sweep(capsys, str(study), "--out", str(tmp_path / "out"), "-j", "1")
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert expected in err, err
    assert not (tmp_path / "out").exists()


def test_executor_that_cannot_run_a_point_is_refused(tmp_path, capsys):
    study = write_study(tmp_path, '[axes]\nseed = [1, 2]\n[set]\n"faults[0].jitter_ms" = 5.0\n',
                        scenario="lossy_links.toml")
    code, _, err = sweep(capsys, str(study), "--executor", "fast", "--out", str(tmp_path / "o"))
    assert code == 2 and "point 0 (seed=1): the fast executor does not emulate delay jitter" in err


def test_missing_study_and_bad_dask_address(tmp_path, capsys):
    code, _, err = sweep(capsys, str(tmp_path / "nope.toml"))
    assert code == 2 and "no such file" in err
    study = write_study(tmp_path, "[axes]\nseed = [1]\n")
    code, _, err = sweep(capsys, str(study), "--dask", "scheduler:8786")
    assert code == 2 and "expected a scheduler address like tcp://HOST:8786" in err


def test_axes_expand_in_order_with_ranges_aliases_and_linked_fields(tmp_path):
    study = load_study(write_study(tmp_path, (
        "[axes]\nrobots = [5, 7]\nk = { fields = [\"control.k_r\", \"control.k_theta\"], values = [0.5, 2.0] }\n"
        "control.k_w = { from = 0.0, to = 1.0, num = 3 }\nseeds = \"3..4\"\n[stop]\nmax_s = 0.5\n")))
    assert study.axis_names == ["robots.count", "k", "control.k_w", "seed"]
    assert len(study.points) == 2 * 2 * 3 * 2
    p = study.points[-1]
    assert p.values == {"robots.count": 7, "k": 2.0, "control.k_w": 1.0, "seed": 4}
    sc = p.scenario
    assert (sc.count, sc.control.k_r, sc.control.k_theta, sc.control.k_w, sc.seed, sc.duration_s) == \
        (7, 2.0, 2.0, 1.0, 4, 0.5)


def test_every_shipped_study_loads():
    for path in sorted(STUDIES.glob("*.toml")):
        study = load_study(path)
        assert study.points and study.figures, path


def test_scenario_toml_reads_back_the_same():
    for path in sorted(SCENARIOS.glob("*.toml")):
        sc = load_scenario(path)
        again = parse_scenario(tomllib.loads(dumps(sc.to_dict())), str(path))
        assert again == dataclasses.replace(sc, source=again.source), path


# --- the executors --------------------------------------------------------------------


def test_exact_is_reference_run():
    sc = load_scenario(SCENARIOS / "uniform_circle.toml", duration_s=1.5, seed=4)
    ref, _ = reference_run(sc)
    result = run_exact(sc, StopRule())
    assert {k: result[k] for k in SUMMARY_KEYS} == {k: ref[k] for k in SUMMARY_KEYS}
    assert result["sim_time_s"] == 1.5 and result["stopped"] == "end"


def test_exact_stops_when_converged_and_the_cut_run_agrees():
    sc = load_scenario(SCENARIOS / "uniform_circle.toml", robots=4, duration_s=60.0, seed=2)
    result = run_exact(sc, StopRule(until="converged", max_s=60.0))
    assert result["stopped"] == "converged"
    assert result["sim_time_s"] == result["convergence_time_s"] < 60.0
    cut, _ = reference_run(dataclasses.replace(sc, duration_s=result["sim_time_s"]))
    assert {k: result[k] for k in SUMMARY_KEYS} == {k: cut[k] for k in SUMMARY_KEYS}


def assert_fast_agrees(exact: dict, fast: dict, tick_s: float, where: str) -> None:
    for key in METRICS:
        a, b = exact[key], fast[key]
        if a is None or b is None or isinstance(a, str):
            assert a == b, (where, key, a, b)
        elif key in TIMES:
            assert abs(a - b) <= tick_s + 1e-12, (where, key, a, b)
        elif isinstance(a, int) and key != "tail_ratio":
            assert a == b, (where, key, a, b)
        else:
            assert math.isclose(a, b, rel_tol=FAST_REL_TOL, abs_tol=1e-12), (where, key, a, b)


def _short(path: Path) -> object:
    sc = load_scenario(path)
    return dataclasses.replace(sc, duration_s=min(sc.duration_s, 8.0))


@pytest.mark.parametrize("name", sorted(p.stem for p in SCENARIOS.glob("*.toml")))
def test_fast_agrees_with_exact_on_every_shipped_scenario(name):
    sc = _short(SCENARIOS / f"{name}.toml")
    if sc.robots.model.kind != "point":  # fast emulates points only, and says so
        assert 'use executor = "exact"' in (fast_unsupported(sc) or "")
        return
    stop = StopRule(tail_s=1.0)
    assert_fast_agrees(run_exact(sc, stop), run_fast([(sc, stop)])[0], sc.dt_s, name)


@pytest.mark.parametrize("name", sorted(p.stem for p in STUDIES.glob("*.toml")))
def test_fast_agrees_with_exact_on_every_shipped_study(name):
    """The first and the last point of each shipped study of the first point's robot count,
    cut to 3 s (the delay study's last point has a 1 s delay), together in one vectorised run.
    A point fast cannot run (a plug-in law, link faults with a kill) it refuses, and run_fast too."""
    study = load_study(STUDIES / f"{name}.toml")
    same = [p for p in study.points if p.scenario.count == study.points[0].scenario.count]
    picked = [p for p in (same[0], same[-1]) if fast_unsupported(p.scenario) is None]
    for p in {same[0].index: same[0], same[-1].index: same[-1]}.values():
        if p not in picked:
            with pytest.raises(ValueError, match=r"^run_fast: .*: fast .*use executor = \"exact\"$"):
                run_fast([(p.scenario, study.stop)])
    if not picked:
        return
    scens = [dataclasses.replace(p.scenario, duration_s=3.0) for p in picked]
    stop = dataclasses.replace(study.stop, max_s=3.0, hold_s=0.0, tail_s=min(study.stop.tail_s, 1.0))
    fast = run_fast([(sc, stop) for sc in scens])
    for p, sc, r in zip(picked, scens, fast, strict=True):
        assert_fast_agrees(run_exact(sc, stop), r, sc.dt_s, f"{name} {p.describe()}")


def test_fast_vectorised_points_each_agree_with_exact():
    """Points of one robot count with different gains, modes, limits, noise and targets, run at once."""
    base = load_scenario(SCENARIOS / "uniform_circle.toml").to_dict()
    variants = [
        {"control": {**base["control"], "feedforward": "none", "k_w": 0.5, "omega0": 0.1}},
        {"control": {**base["control"], "max_speed_mps": 10.0}, "seed": 3},
        {"sensing": {"noise_std_m": 0.05, "noise_std_mps": 0.01}, "seed": 5},
        {"target": {"kind": "circle", "radius_m": 20.0, "rate_rad_s": 0.2, "position_m": [0.0, 0.0]},
         "control": {**base["control"], "feedforward": "dob"}},
        {"disturbances": [{"kind": "vortex", "strength_mps": 2.0, "core_radius_m": 50.0}]},
        {"robots": {**base["robots"], "lost_policy": "hold"},
         "faults": [{"kind": "kill", "robots": [2], "start_s": 0.5}, {"kind": "restart", "robots": [2], "start_s": 1.2}]},
    ]
    scens = [parse_scenario({**base, "duration_s": 2.5, **v}, f"variant {i}") for i, v in enumerate(variants)]
    stop = StopRule(tail_s=0.5)
    together = run_fast([(sc, stop) for sc in scens])
    for i, sc in enumerate(scens):
        assert_fast_agrees(run_exact(sc, stop), together[i], sc.dt_s, f"variant {i}")


@pytest.mark.parametrize("n", [2, 3])
def test_fast_agrees_with_exact_for_two_and_three_noisy_robots(n):
    """A ring of two or three with sensing noise, seeds 5 to 8 together. With two, each robot
    senses the other as both neighbours, each with its own noise: fast's copy of the law once
    missed the law's fix for that (2.7e-7 rad spacing with exact, 1.57 rad with fast)."""
    base = load_scenario(SCENARIOS / "uniform_circle.toml").to_dict()
    scens = [parse_scenario({**base, "duration_s": 12.0, "seed": seed, "robots": {**base["robots"], "count": n},
                             "formation": {"kind": "uniform", "radius_m": 50.0},
                             "sensing": {"noise_std_m": 0.05, "noise_std_mps": 0.02}}, f"seed {seed}")
             for seed in (5, 6, 7, 8)]
    stop = StopRule(tail_s=2.0)
    fast = run_fast([(sc, stop) for sc in scens])
    for sc, r in zip(scens, fast, strict=True):
        exact = run_exact(sc, stop)
        assert exact["spacing_error_tail_max_rad"] < 0.05, sc.source  # near converged: a case worth comparing
        assert_fast_agrees(exact, r, sc.dt_s, f"n={n} {sc.source}")


def test_fast_stops_points_separately():
    scens = [load_scenario(SCENARIOS / "uniform_circle.toml", robots=4, duration_s=60.0, seed=s) for s in (1, 2)]
    stop = StopRule(until="converged", max_s=60.0)
    fast = run_fast([(sc, stop) for sc in scens])
    for sc, r in zip(scens, fast, strict=True):
        assert r["stopped"] == "converged"
        assert_fast_agrees(run_exact(sc, stop), r, sc.dt_s, f"seed {sc.seed}")
    assert fast[0]["sim_time_s"] != fast[1]["sim_time_s"]


# --- running, resuming, the table and the figures ----------------------------------------


def test_sweep_resumes_and_draws(tmp_path, capsys):
    study = write_study(tmp_path, (
        'executor = "exact"\n[axes]\nrobots = [3, 4]\nseed = "1..2"\n[stop]\nmax_s = 0.3\n'
        '[[figures]]\nx = "robots"\ny = "radial_error_max_m"\nfile = "line.png"\nfit = "power"\n'
        '[[figures]]\nkind = "heatmap"\nx = "robots"\ny = "seed"\nvalue = "spacing_error_max_rad"\nfile = "map.png"\n'))
    out = tmp_path / "out"
    code, text, _ = sweep(capsys, str(study), "--out", str(out), "-j", "1")
    assert code == 0
    assert (out / "line.png").stat().st_size > 1000 and (out / "map.png").stat().st_size > 1000
    assert "fitted exponent" in text
    rows = list(csv.DictReader((out / RESULTS).open()))
    assert len(rows) == 4 and [r["robots.count"] for r in rows] == ["3", "3", "4", "4"]
    # Run again: nothing to do. Cut the file to its first row and a half: three points run again.
    code, text, _ = sweep(capsys, str(study), "--out", str(out), "-j", "1", "--no-figures")
    assert code == 0 and "4 points were already done (resumed), 0 run now" in text
    lines = (out / RESULTS).read_text().splitlines(keepends=True)
    (out / RESULTS).write_text("".join(lines[:2]) + lines[2][:20])
    code, text, _ = sweep(capsys, str(study), "--out", str(out), "-j", "2", "--no-figures")
    assert code == 0 and "1 points were already done (resumed), 3 run now" in text
    again = {r["point"]: r for r in csv.DictReader((out / RESULTS).open()) if r["wall_s"]}
    first = {r["point"]: r for r in rows}
    assert set(again) == set(first)
    for key, r in again.items():
        assert {m: r[m] for m in METRICS} == {m: first[key][m] for m in METRICS}
    # A changed study does not resume into the same file.
    study.write_text(study.read_text().replace("max_s = 0.3", "max_s = 0.4"))
    code, _, err = sweep(capsys, str(study), "--out", str(out))
    assert code == 2 and "another version of the study" in err


def test_table_and_fit():
    study = load_study(STUDIES / "n_squared.toml")
    rows = [{"robots.count": n, "seed": s, "convergence_time_s": 0.3 * n**2 * (1 + 0.01 * s),
             "order_violations": 0, "radial_error_max_m": 1e-3} for n in (5, 9, 17, 33) for s in range(3)]
    table = format_table(study, rows)
    assert table.splitlines()[0].split()[:2] == ["robots.count", "convergence_time_s"]
    assert len(table.splitlines()) == 5
    import numpy as np

    a, b = power_fit(np.array([5.0, 9, 17, 33]), 0.3 * np.array([5.0, 9, 17, 33]) ** 2)
    assert math.isclose(b, 2.0) and math.isclose(a, 0.3)


def test_the_two_laws_study_names_the_paper_law_in_its_table_and_legend(tmp_path):
    study = load_study(STUDIES / "two_laws.toml")
    assert len(study.points) == 72 and study.executor == "exact"
    rows = [{**p.values, "index": p.index, "convergence_time_s": 20.0 + p.index % 7, "order_violations": 0,
             "radial_error_max_m": 1e-6, "min_pair_distance_m": 19.0} for p in study.points]
    lines = format_table(study, rows).splitlines()
    assert len(lines) == 1 + 24
    assert sum(line.startswith("paper (agents.law) ") for line in lines) == 12
    assert sum(line.startswith("agents.pursuit:make ") for line in lines) == 12
    drawn = draw_figures(study, rows, tmp_path)
    assert [p.name for p, _ in drawn] == ["two_laws.png", "two_laws_min_distance.png"]
    assert all(p.exists() and [line["series"] for line in f["lines"]] == ["", "agents.pursuit:make"] for p, f in drawn)


def test_figures_of_a_heatmap_with_facets_and_the_delay_overlay(tmp_path):
    study = load_study(STUDIES / "delay_margin.toml")
    rows = []
    for p in study.points:
        k, d = p.values["k"], p.values["faults[0].delay_ms"]
        rows.append({**p.values, "index": p.index, "tail_ratio": math.exp(5 * (k * d * 1e-3 - 0.36)),
                     "diverged": int(k * d * 1e-3 > 0.36)})
    (path, facts), = draw_figures(study, rows, tmp_path)
    assert path.exists()
    assert all(abs(b["k_delay"] - 0.36) <= 0.05 * b["k"] + 1e-9 for b in facts["boundary"])


def test_progress_bar_draws_on_a_terminal(capsys):
    from zenform.study.runner import _Progress

    bar = _Progress(10, 2, enabled=True)
    bar.advance(3)
    bar.close()
    out = capsys.readouterr().out
    assert "5/10 points" in out and out.endswith("\n")
    quiet = _Progress(10, 0, enabled=False)
    quiet.advance(1)
    assert capsys.readouterr().out == ""


def test_results_of_another_study_are_refused(tmp_path):
    study = load_study(write_study(tmp_path, "[axes]\nseed = [1]\n[stop]\nmax_s = 0.2\n"))
    out = tmp_path / "o"
    out.mkdir()
    (out / RESULTS).write_text("index,point,robots.count\n")
    with pytest.raises(Exception, match="written for another study"):
        load_results(out, study)
    run_points(study, tmp_path / "p", executor="exact", jobs=1)
    assert len(load_results(tmp_path / "p", study)) == 1
