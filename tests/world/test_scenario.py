"""Scenario loading: every refusal names its field; formations and seeds behave."""

from __future__ import annotations

import copy
import json
import math
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import ZenformError
from world.scenario.file import ScenarioError, load_scenario, parse_scenario
from world.scenario.placement import initial_positions
from world.scenario.specs import PointsFormation, SpiralFormation, spiral_arc_length_m

TWO_PI = 2.0 * math.pi
SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def base() -> dict:
    """A small valid scenario, as tomllib would return it."""
    return {
        "name": "t", "seed": 3, "duration_s": 1.0, "tick_hz": 100, "mode": "lockstep",
        "robots": {"count": 4, "initial": {"kind": "random", "half_width_m": 50.0,
                                           "min_target_distance_m": 5.0, "min_separation_m": 2.0}},
        "formation": {"kind": "uniform", "radius_m": 20.0},
        "control": {"k_r": 1.0, "k_theta": 1.0},
        "target": {"kind": "static", "position_m": [0.0, 0.0]},
    }


def refused(data: dict, **overrides) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "x.toml", **overrides)
    err = info.value
    assert "\n" not in str(err)
    assert str(err).startswith("x.toml: ")
    return err


def with_(path: str, value, data: dict | None = None) -> dict:
    """A copy of `data` (default: base()) with the dotted `path` set to `value`."""
    data = copy.deepcopy(base() if data is None else data)
    *parents, leaf = path.split(".")
    table = data
    for key in parents:
        table = table.setdefault(key, {})
    table[leaf] = value
    return data


# --- the reference scenarios ---------------------------------------------------------------


@pytest.mark.parametrize("name", ["uniform_circle", "spiral", "moving_target", "disturbed"])
def test_reference_scenarios_load_and_round_trip(name: str) -> None:
    s = load_scenario(SCENARIOS / f"{name}.toml")
    assert s.count == 9 and s.ticks == 1000 and s.dt_s == pytest.approx(0.01)
    assert s.mode == "lockstep" and s.seed == 1
    assert parse_scenario(s.to_dict()) == s
    assert parse_scenario(json.loads(json.dumps(s.to_dict()))) == s
    assert s.gaps_rad.sum() == pytest.approx(TWO_PI, abs=1e-12)


def test_reference_scenario_contents() -> None:
    uc = load_scenario(SCENARIOS / "uniform_circle.toml")
    assert uc.name == "uniform-circle"
    assert np.allclose(uc.radii_m, 100.0) and np.allclose(uc.gaps_rad, TWO_PI / 9)
    assert uc.robots.initial.half_width_m == 150.0
    assert uc.control.feedforward == "known" and uc.control.k_r == uc.control.k_theta == 1.0
    mt = load_scenario(SCENARIOS / "moving_target.toml")
    assert mt.target.velocity_mps == (2.0, 1.0)
    d = load_scenario(SCENARIOS / "disturbed.toml")
    assert d.control.feedforward == "dob"
    assert [x.kind for x in d.disturbances] == ["sinusoid", "wind"]
    assert d.disturbances[0].amplitude_mps == 0.5


def test_defaults_fill_an_empty_scenario() -> None:
    s = parse_scenario({}, "scenarios/empty.toml")
    assert s.name == "empty" and s.seed == 0 and s.duration_s == 10.0 and s.tick_hz == 100.0
    assert s.mode == "lockstep" and s.deadline_ms == 1000.0 and s.count == 9
    assert s.robots.initial.kind == "random" and s.robots.lost_policy == "hold"
    assert s.formation.kind == "uniform" and s.formation.radius_m == 100.0
    c = s.control
    assert (c.k_r, c.k_theta, c.k_w, c.omega0, c.feedforward, c.dob_tau_s, c.max_speed_mps) == (
        1.0, 1.0, 0.0, 0.0, "known", 0.1, 0.0)
    assert s.target.kind == "static" and s.target.position_m == (0.0, 0.0)
    assert s.disturbances == () and s.faults == ()
    assert s.sensing.noise_std_m == 0.0 and s.sensing.noise_std_mps == 0.0


# --- refusals: each names its field --------------------------------------------------------


def spacings(count: int = 4, angles=None, radii=None) -> dict:
    angles = [TWO_PI / count] * count if angles is None else angles
    radii = [10.0] * count if radii is None else radii
    return with_("formation", {"kind": "spacings", "angles_rad": angles, "radii_m": radii},
                 with_("robots.count", count))


def test_angles_must_sum_to_two_pi() -> None:
    err = refused(spacings(angles=[1.0, 2.0, 3.0, 0.1]))
    assert str(err) == "x.toml: formation.angles_rad: must sum to 2π (6.2832), got 6.1000"
    assert err.field == "formation.angles_rad"


def test_angle_sum_tolerance_is_one_microradian() -> None:
    ok = [TWO_PI / 4] * 3 + [TWO_PI / 4 + 0.9e-6]
    assert parse_scenario(spacings(angles=ok)).gaps_rad[3] == ok[3]
    refused(spacings(angles=[TWO_PI / 4] * 3 + [TWO_PI / 4 + 2e-6]))


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (with_("formation.radius_m", -1.0), "formation.radius_m"),
        (with_("formation.radius_m", 0), "formation.radius_m"),
        (spacings(radii=[1.0, 2.0, 3.0, -4.0]), "formation.radii_m[3]"),
        (spacings(angles=[TWO_PI, 0.0, 0.0, 0.0]), "formation.angles_rad[1]"),
        (with_("formation", {"kind": "hexagon"}), "formation.kind"),
        (with_("target", {"kind": "teleport"}), "target.kind"),
        (with_("robots.initial", {"kind": "grid"}), "robots.initial.kind"),
        (with_("disturbances", [{"kind": "gust"}]), "disturbances[0].kind"),
        (with_("disturbances", [{"amplitude_mps": 1.0}]), "disturbances[0].kind"),
        (spacings(radii=[1.0, 2.0, 3.0]), "formation.radii_m"),
        (spacings(angles=[TWO_PI / 5] * 5), "formation.angles_rad"),
        (with_("formation", {"kind": "points", "xy": [[1, 0], [0, 1], [-1, 0]]}), "formation.xy"),
        (with_("robots.initial", {"kind": "points", "xy": [[10, 0], [0, 10]]}), "robots.initial.xy"),
        (with_("colour", "red"), "colour"),
        (with_("control.k_rho", 1.0), "control.k_rho"),
        (with_("robots.initial.spread", 1.0), "robots.initial.spread"),
        (with_("formation.angles_rad", [1.0]), "formation.angles_rad"),  # not a uniform key
        (with_("target.velocity_mps", [1.0, 0.0]), "target.velocity_mps"),  # not a static key
        (with_("sensing.noise", 1.0), "sensing.noise"),
        (with_("disturbances", [{"kind": "wind", "velocity_mps": [1, 0]},
                                {"kind": "wind", "velocity_mps": [1, 0], "gust": 1}]), "disturbances[1].gust"),
        (with_("control.k_r", "one"), "control.k_r"),
        (with_("control.k_r", True), "control.k_r"),
        (with_("tick_hz", True), "tick_hz"),
        (with_("robots.count", 9.0), "robots.count"),
        (with_("robots.count", True), "robots.count"),
        (with_("name", 7), "name"),
        (with_("name", " "), "name"),
        (with_("seed", -1), "seed"),
        (with_("seed", 1.5), "seed"),
        (with_("target.position_m", [1.0]), "target.position_m"),
        (with_("target.position_m", [1.0, "y"]), "target.position_m[1]"),
        (with_("control.feedforward", 1), "control.feedforward"),
        (with_("robots", 5), "robots"),
        (with_("control", [1.0]), "control"),
        (with_("tick_hz", 0), "tick_hz"),
        (with_("tick_hz", 10001), "tick_hz"),
        (with_("duration_s", 0.0), "duration_s"),
        (with_("duration_s", 0.001), "duration_s"),  # under one tick
        (with_("robots.count", 0), "robots.count"),
        (with_("robots.count", 100001), "robots.count"),
        (with_("control.k_r", 0.0), "control.k_r"),
        (with_("control.k_theta", -1.0), "control.k_theta"),
        (with_("control.k_w", -0.1), "control.k_w"),
        (with_("control.dob_tau_s", 0.0), "control.dob_tau_s"),
        (with_("control.max_speed_mps", -1.0), "control.max_speed_mps"),
        (with_("control.k_r", math.inf), "control.k_r"),
        (with_("control.omega0", math.nan), "control.omega0"),
        (with_("control.feedforward", "magic"), "control.feedforward"),
        (with_("mode", "fast"), "mode"),
        (with_("deadline_ms", 0), "deadline_ms"),
        (with_("robots.lost_policy", "forget"), "robots.lost_policy"),
        (with_("sensing.noise_std_m", -0.1), "sensing.noise_std_m"),
        (with_("sensing.noise_std_mps", "a"), "sensing.noise_std_mps"),
        (with_("robots.initial.half_width_m", 0.0), "robots.initial.half_width_m"),
        (with_("robots.initial.min_separation_m", -1.0), "robots.initial.min_separation_m"),
        (with_("robots.initial.min_target_distance_m", 71.0), "robots.initial.min_target_distance_m"),
        (with_("formation", {"kind": "spiral", "b_m_per_rad": 1.0}), "formation.a_m"),
        (with_("formation", {"kind": "spiral", "a_m": 1.0, "b_m_per_rad": -1.0}), "formation.b_m_per_rad"),
        (with_("target", {"kind": "constant_velocity"}), "target.velocity_mps"),
        (with_("target", {"kind": "circle", "radius_m": -1.0, "rate_rad_s": 1.0}), "target.radius_m"),
        (with_("target", {"kind": "waypoints", "xy": [], "speed_mps": 1.0}), "target.xy"),
        (with_("target", {"kind": "waypoints", "xy": [[0, 0]], "speed_mps": 0.0}), "target.speed_mps"),
        (with_("target", {"kind": "waypoints", "xy": [[0, 0]], "speed_mps": 1.0, "loop": 1}), "target.loop"),
        (with_("disturbances", [{"kind": "sinusoid", "amplitude_mps": -0.5}]), "disturbances[0].amplitude_mps"),
        (with_("disturbances", [{"kind": "random", "amplitude_mps": 1.0, "max_frequency_hz": 0.0}]),
         "disturbances[0].max_frequency_hz"),
        (with_("disturbances", [{"kind": "vortex", "strength_mps": 1.0, "core_radius_m": 0.0}]),
         "disturbances[0].core_radius_m"),
        (with_("disturbances", {"kind": "wind", "velocity_mps": [1, 0]}), "disturbances"),
        (with_("disturbances", [3]), "disturbances[0]"),
        (with_("faults", {"kind": "kill"}), "faults"),
        (with_("faults", [{"kind": "kill"}, "later"]), "faults[1]"),
    ],
)
def test_refusal_names_the_field(data: dict, field: str) -> None:
    err = refused(data)
    assert err.field == field
    assert f": {field}: " in str(err)


def test_unknown_key_lists_what_was_expected() -> None:
    err = refused(with_("control.k_rho", 1.0))
    assert "unknown key" in err.problem and "k_r" in err.problem and "k_theta" in err.problem


def test_unknown_kind_lists_the_known_ones() -> None:
    err = refused(with_("formation", {"kind": "hexagon"}))
    assert "'hexagon'" in err.problem and "uniform, spacings, spiral, points" in err.problem


def test_count_mismatch_message() -> None:
    err = refused(spacings(radii=[1.0, 2.0, 3.0]))
    assert "expected 4" in err.problem and "got 3" in err.problem


def test_points_initial_must_be_ccw_about_the_target() -> None:
    square = [[10, 0], [0, 10], [-10, 0], [0, -10]]
    ok = parse_scenario(with_("robots.initial", {"kind": "points", "xy": square}))
    assert np.array_equal(initial_positions(ok, ok.rng("initial")), np.array(square, dtype=float))
    # Rotations of the start are fine; order is what matters.
    parse_scenario(with_("robots.initial", {"kind": "points", "xy": square[2:] + square[:2]}))
    clockwise = square[::-1]
    assert refused(with_("robots.initial", {"kind": "points", "xy": clockwise})).field == "robots.initial.xy"
    swapped = [square[0], square[2], square[1], square[3]]
    refused(with_("robots.initial", {"kind": "points", "xy": swapped}))
    two_turns = [[10, 0], [-10, 1], [10, 1], [-10, -1]]  # CCW steps, but more than one turn
    refused(with_("robots.initial", {"kind": "points", "xy": two_turns}))
    same_ray = [[10, 0], [20, 0], [-10, 0], [0, -10]]
    refused(with_("robots.initial", {"kind": "points", "xy": same_ray}))
    on_target = [[10, 0], [0, 10], [0, 0], [0, -10]]
    assert refused(with_("robots.initial", {"kind": "points", "xy": on_target})).field == "robots.initial.xy[2]"


def test_points_initial_is_relative_to_a_moving_targets_start() -> None:
    # The circle target starts at centre + (radius, 0) = (110, 0).
    data = with_("target", {"kind": "circle", "position_m": [100.0, 0.0], "radius_m": 10.0, "rate_rad_s": 1.0})
    xy = [[120, 0], [110, 10], [100, 0], [110, -10]]
    parse_scenario(with_("robots.initial", {"kind": "points", "xy": xy}, data))
    shifted = [[p[0] - 110, p[1]] for p in xy]  # CCW about (0, 0)? no: all but one are left of it
    refused(with_("robots.initial", {"kind": "points", "xy": shifted}, data))


def test_impossible_random_start_is_refused() -> None:
    dense = with_("robots", {"count": 1000, "initial": {"kind": "random", "half_width_m": 5.0,
                                                        "min_separation_m": 100.0,
                                                        "min_target_distance_m": 0.0}})
    assert refused(dense).field == "robots.initial.min_separation_m"
    # Passes the packing bound but random sequential placement jams well before it.
    jam = parse_scenario(with_("robots", {"count": 115, "initial": {
        "kind": "random", "half_width_m": 10.0, "min_separation_m": 2.0, "min_target_distance_m": 0.0}}),
        "x.toml")
    with pytest.raises(ScenarioError) as info:
        initial_positions(jam, jam.rng("initial"))
    assert info.value.field == "robots.initial" and str(info.value).startswith("x.toml: ")


@pytest.mark.parametrize("separation", [5e-324, 1e-310, 1e-300, 0.0])
def test_a_vanishing_min_separation_places_every_robot(separation) -> None:
    # 5e-324: a coordinate over it is not a finite float (found by the scenario fuzz)
    s = parse_scenario(with_("robots", {"count": 9, "initial": {
        "kind": "random", "half_width_m": 150.0, "min_separation_m": separation, "min_target_distance_m": 10.0}}))
    pos = initial_positions(s, s.rng("initial"))
    assert pos.shape == (9, 2) and np.isfinite(pos).all()
    unconstrained = parse_scenario(with_("robots", {"count": 9, "initial": {
        "kind": "random", "half_width_m": 150.0, "min_separation_m": 0.0, "min_target_distance_m": 10.0}}))
    assert np.array_equal(pos, initial_positions(unconstrained, unconstrained.rng("initial")))


def test_faults_round_trip_through_to_dict() -> None:
    faults = [{"kind": "kill", "robots": [3], "start_s": 0.2},
              {"kind": "delay", "robots": "0-2", "start_s": 0.1, "end_s": 5.0, "delay_ms": 150.0},
              {"kind": "occlude", "start_s": 0.5, "side": "prev"}]
    s = parse_scenario(with_("faults", faults))
    assert [f.kind for f in s.faults] == ["kill", "delay", "occlude"]
    assert s.faults[1].robots == (0, 1, 2) and s.faults[2].robots == tuple(range(s.count))
    assert parse_scenario(s.to_dict()) == s


@pytest.mark.parametrize(("fault", "needle"), [
    ({"kind": "kill", "robots": [9], "start_s": 0.2}, "faults[0].robots: robot 9 does not exist"),
    ({"kind": "drop", "start_s": 0.5, "end_s": 0.4, "probability": 0.2}, "faults[0].end_s: must be after"),
    ({"kind": "meteor", "start_s": 0.2}, "faults[0].kind: unknown kind 'meteor'"),
    ({"kind": "drop", "start_s": 0.2, "probability": 2.0}, "faults[0].probability"),
    ({"kind": "delay", "start_s": 0.2, "delay_ms": 10.0, "probability": 0.1}, "faults[0].probability: unknown key"),
    ({"kind": "kill", "robots": "4-2", "start_s": 0.2}, "faults[0].robots: range '4-2' runs backwards"),
    ({"kind": "kill", "start_s": 5.0}, "faults[0].start_s: must be before the end of the run"),
])
def test_bad_faults_name_the_field(fault, needle) -> None:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(with_("faults", [fault]))
    assert needle in str(info.value)


def test_scenario_error_is_a_zenform_error() -> None:
    assert issubclass(ScenarioError, ZenformError)


# --- files ---------------------------------------------------------------------------------


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError, match="no such file") as info:
        load_scenario(path)
    assert str(info.value).startswith(str(path))


def test_directory(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="directory"):
        load_scenario(tmp_path)


def test_invalid_toml_says_where(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\nseed = \n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert "invalid TOML" in msg and "line 2" in msg and "\n" not in msg


def test_non_utf8(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes('name = "café"\n'.encode("latin-1"))
    with pytest.raises(ScenarioError, match="UTF-8"):
        load_scenario(path)


def test_field_errors_from_a_file_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "x.toml"
    path.write_text("[formation]\nkind = 'uniform'\nradius_m = -5.0\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value) == f"{path}: formation.radius_m: must be > 0, got -5"


def test_inline_table_unknown_key_from_toml(tmp_path: Path) -> None:
    path = tmp_path / "x.toml"
    path.write_text('[robots]\ncount = 3\ninitial = { kind = "random", halfwidth_m = 3.0 }\n')
    with pytest.raises(ScenarioError, match=r"robots\.initial\.halfwidth_m: unknown key"):
        load_scenario(path)


def test_overrides_apply_before_validation(tmp_path: Path) -> None:
    path = tmp_path / "o.toml"
    path.write_text("seed = 1\nduration_s = 5.0\n[robots]\ncount = 4\n")
    s = load_scenario(path, robots=12, duration_s=2.5, seed=9)
    assert (s.count, s.duration_s, s.seed, s.ticks, s.name) == (12, 2.5, 9, 250, "o")
    with pytest.raises(ScenarioError, match="robots.count"):
        load_scenario(path, robots=0)
    data = spacings()
    assert refused(data, robots=5).field == "formation.angles_rad"
    assert base()["robots"]["count"] == 4  # the caller's dict is not modified
    parse_scenario(data, robots=4)
    assert data["robots"]["count"] == 4


# --- formations ----------------------------------------------------------------------------


def test_spiral_reference_figures() -> None:
    """docs/theory.md ("Spiral figures"): r = 50 + 10θ, N = 9, equal arc length over one turn."""
    s = load_scenario(SCENARIOS / "spiral.toml")
    radii, gaps = s.radii_m, s.gaps_rad
    assert radii[0] == 50.0
    assert np.all(np.diff(radii) > 0) and np.all(np.diff(gaps) < 0)
    # Oracle: slot angles from a fine trapezoid quadrature of ds = sqrt(r² + b²) dθ.
    theta = np.linspace(0.0, TWO_PI, 400_001)
    ds = np.hypot(50.0 + 10.0 * theta, 10.0)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * np.diff(theta))])
    slot_theta = np.interp(np.arange(9) * arc[-1] / 9, arc, theta)
    assert np.allclose(radii, 50.0 + 10.0 * slot_theta, atol=1e-6)
    assert np.allclose(gaps, np.diff(np.append(slot_theta, TWO_PI)), atol=1e-7)
    # The figures this gives (docs/theory.md, "Spiral figures"; the design notes quoted "50 to 106 m, 1.08 to 0.52 rad").
    assert radii[-1] == pytest.approx(107.657, abs=1e-3)
    assert gaps[0] == pytest.approx(1.0227, abs=1e-4)
    assert gaps[-1] == pytest.approx(0.5175, abs=1e-4)
    assert gaps.sum() == pytest.approx(TWO_PI, abs=1e-12)


def test_spiral_arc_length_closed_form() -> None:
    assert spiral_arc_length_m(50.0, 0.0, np.array(1.0)) == 50.0  # a circle
    theta = np.linspace(0.0, 3.0, 200_001)
    ds = np.hypot(2.0 + 0.5 * theta, 0.5)
    quad = np.sum(0.5 * (ds[1:] + ds[:-1]) * np.diff(theta))
    assert spiral_arc_length_m(2.0, 0.5, np.array(3.0)) == pytest.approx(quad, rel=1e-10)
    # No cancellation for a nearly circular spiral.
    expected = 200.0 * math.pi + 1e-9 * TWO_PI**2 / 2  # s ≈ aθ + bθ²/2 for tiny b
    assert spiral_arc_length_m(100.0, 1e-9, np.array(TWO_PI)) == pytest.approx(expected, rel=1e-15)


def check_goals(s) -> None:
    goals = s.goals(t_ns=7, seq=2)
    assert len(goals) == s.count
    nxt = np.array([g.gap_next_rad for g in goals])
    assert math.fsum(nxt) == pytest.approx(TWO_PI, abs=1e-6)
    for i, g in enumerate(goals):
        assert g.gap_prev_rad == goals[i - 1].gap_next_rad
        assert g.radius_m == s.radii_m[i] > 0 and g.gap_next_rad > 0
        assert (g.t_ns, g.seq, g.k_r, g.feedforward) == (7, 2, s.control.k_r, s.control.feedforward)
        assert g.encode()  # every goal is a valid wire message


@settings(max_examples=40, deadline=None)
@given(weights=st.lists(st.floats(0.05, 1.0), min_size=1, max_size=30),
       radius=st.floats(0.1, 1e4))
def test_spacings_goals(weights: list[float], radius: float) -> None:
    total = math.fsum(weights)
    angles = [TWO_PI * w / total for w in weights]
    n = len(angles)
    s = parse_scenario(spacings(n, angles, [radius * (1 + i) for i in range(n)]))
    assert list(s.gaps_rad) == angles
    check_goals(s)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 200), a=st.floats(0.1, 1e3), b=st.floats(0.0, 100.0))
def test_spiral_formation_properties(n: int, a: float, b: float) -> None:
    s = parse_scenario(with_("formation", {"kind": "spiral", "a_m": a, "b_m_per_rad": b},
                             with_("robots.count", n)))
    theta = SpiralFormation(a, b).slot_angles_rad(n)
    assert s.gaps_rad.sum() == pytest.approx(TWO_PI, abs=1e-9)
    assert np.all(s.gaps_rad > 0)
    arcs = np.diff(spiral_arc_length_m(a, b, np.append(theta, TWO_PI)))
    assert np.allclose(arcs, arcs.mean(), rtol=1e-9)  # equal arc length, the closing one too
    check_goals(s)


@settings(max_examples=40, deadline=None)
@given(angles=st.lists(st.floats(-math.pi, math.pi), min_size=1, max_size=40, unique=True),
       radii=st.lists(st.floats(0.5, 500.0), min_size=40, max_size=40), start=st.integers(0, 39))
def test_points_formation_properties(angles: list[float], radii: list[float], start: int) -> None:
    phi = sorted(angles)
    if len(phi) > 1 and min(np.diff(np.append(phi, phi[0] + TWO_PI))) < 1e-6:
        return  # two points on nearly one ray (-π and π are one): not a meaningful formation
    k = start % len(phi)
    phi = phi[k:] + phi[:k]  # any starting slot, still CCW
    xy = [[r * math.cos(p), r * math.sin(p)] for r, p in zip(radii[: len(phi)], phi, strict=True)]
    s = parse_scenario(with_("formation", {"kind": "points", "xy": xy}, with_("robots.count", len(xy))))
    assert np.allclose(s.radii_m, radii[: len(xy)])
    assert np.allclose(s.gaps_rad, np.mod(np.diff(np.append(phi, phi[0])), TWO_PI) if len(phi) > 1 else [TWO_PI])
    check_goals(s)


def test_uniform_goals() -> None:
    s = parse_scenario(with_("robots.count", 6))
    check_goals(s)
    assert np.allclose(s.gaps_rad, TWO_PI / 6)
    one = parse_scenario(with_("robots.count", 1))
    assert one.gaps_rad[0] == TWO_PI
    check_goals(one)


def test_points_formation_slots() -> None:
    f = PointsFormation(xy=((10.0, 0.0), (0.0, 20.0), (-30.0, 0.0)))
    radii, gaps = f.slots(3)
    assert np.allclose(radii, [10, 20, 30]) and np.allclose(gaps, [math.pi / 2, math.pi / 2, math.pi])


# --- seeds and initial positions ------------------------------------------------------------


def test_rng_streams_are_stable_and_independent() -> None:
    s = parse_scenario(base())
    expected = np.random.default_rng(np.random.SeedSequence(3, spawn_key=(zlib.crc32(b"initial"),)))
    assert s.rng("initial").random() == expected.random()
    assert s.rng("initial").random() == s.rng("initial").random()
    assert s.rng("initial").random() != s.rng("disturbance").random()
    assert s.rng("sensing").random() != parse_scenario(base(), seed=4).rng("sensing").random()


@pytest.mark.parametrize("target", [[0.0, 0.0], [500.0, -200.0]])
def test_random_initial_positions(target: list[float]) -> None:
    data = with_("target.position_m", target, with_("robots.count", 60))
    s = parse_scenario(data)
    pos = initial_positions(s, s.rng("initial"))
    assert pos.shape == (60, 2)
    rel = pos - np.array(target)
    assert np.all(np.abs(rel) <= 50.0)
    assert np.all(np.hypot(rel[:, 0], rel[:, 1]) >= 5.0)
    d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
    assert d[np.triu_indices(60, 1)].min() >= 2.0
    phi = np.arctan2(rel[:, 1], rel[:, 0])
    assert np.all(np.diff(phi) > 0)  # ids 0..N-1 in CCW order
    assert np.array_equal(pos, initial_positions(s, s.rng("initial")))  # reproducible
    assert not np.array_equal(pos, initial_positions(s, parse_scenario(data, seed=99).rng("initial")))


def test_to_dict_round_trips_every_kind() -> None:
    data = with_("formation", {"kind": "points", "xy": [[1, 0], [0, 2], [-3, 0], [0, -4]]})
    data = with_("target", {"kind": "waypoints", "xy": [[0, 0], [10, 0]], "speed_mps": 2, "loop": True}, data)
    data = with_("robots.initial", {"kind": "points", "xy": [[5, 0], [0, 5], [-5, 0], [0, -5]]}, data)
    data = with_("disturbances", [
        {"kind": "wind", "velocity_mps": [1, 2]},
        {"kind": "sinusoid", "amplitude_mps": 0.5},
        {"kind": "random", "amplitude_mps": 0.3, "max_frequency_hz": 1},
        {"kind": "vortex", "strength_mps": -1.0, "core_radius_m": 5, "centre_m": [1, 1]},
    ], data)
    data = with_("sensing", {"noise_std_m": 0.1, "noise_std_mps": 0.2}, data)
    s = parse_scenario(data)
    plain = s.to_dict()
    json.dumps(plain)
    assert parse_scenario(plain) == s
    assert plain["disturbances"][1] == {"kind": "sinusoid", "amplitude_mps": 0.5, "frequency_hz": 0.2}
    assert plain["target"]["loop"] is True
