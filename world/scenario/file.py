"""Scenario files: TOML in, one frozen, fully validated `Scenario` out.

Everything a run needs is checked here, once, before any process starts: a wrong
scenario becomes one `ScenarioError` line naming the dotted field, never a
traceback. Past this module nothing re-checks the scenario. Owns `load_scenario`,
`parse_scenario` and the parsers of each section (faults: `world.scenario.faultplan`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from protocol.messages import FEEDFORWARD_MODES

from .faultplan import parse_fault
from .placement import target_start_m
from .specs import (
    LOST_POLICIES,
    MODELS,
    MODES,
    RECORDER_FAILURE_POLICIES,
    TWO_PI,
    CircleTarget,
    ConstantVelocityTarget,
    ControlSpec,
    DisturbanceSpec,
    DoubleIntegratorModel,
    Formation,
    InitialSpec,
    ModelSpec,
    MonitorSpec,
    PointModel,
    PointsFormation,
    PointsInitial,
    RandomDisturbance,
    RandomInitial,
    RecorderSpec,
    RobotsSpec,
    Scenario,
    SensingSpec,
    SinusoidDisturbance,
    SpacingsFormation,
    SpiralFormation,
    StaticTarget,
    TargetSpec,
    UnicycleModel,
    UniformFormation,
    VortexDisturbance,
    WaypointsTarget,
    WindDisturbance,
    ccw_gaps,
)
from .toml_reader import REQUIRED, ScenarioError, Table, tomllib, type_name

__all__ = ["ANGLE_SUM_TOL_RAD", "MAX_ROBOTS", "MAX_TICK_HZ", "ScenarioError", "disturbance_bound", "load_scenario",
           "parse_scenario"]

ANGLE_SUM_TOL_RAD = 1e-6
MAX_ROBOTS = 100_000
MAX_TICKS = 10**12  # a run's tick count stays an exact integer (and a year at 10 kHz is 3e11)
MAX_TICK_HZ = 10_000.0
# The densest packing of equal discs in the plane (hexagonal) covers this fraction.
_DISC_PACKING_DENSITY = math.pi / (2.0 * math.sqrt(3.0))


def _parse_target(t: Table) -> TargetSpec:
    kind = t.kind("static", ("static", "constant_velocity", "circle", "waypoints"))
    spec: TargetSpec
    if kind == "static":
        spec = StaticTarget(position_m=t.vec2("position_m", (0.0, 0.0)))
    elif kind == "constant_velocity":
        spec = ConstantVelocityTarget(velocity_mps=t.vec2("velocity_mps"),
                                      position_m=t.vec2("position_m", (0.0, 0.0)))
    elif kind == "circle":
        spec = CircleTarget(radius_m=t.number("radius_m", ge=0.0), rate_rad_s=t.number("rate_rad_s"),
                            position_m=t.vec2("position_m", (0.0, 0.0)))
    else:
        spec = WaypointsTarget(xy=t.points("xy"), speed_mps=t.number("speed_mps", gt=0.0),
                               loop=t.boolean("loop", False))
    t.finish()
    return spec


def _parse_initial(t: Table, count: int, target0: np.ndarray) -> InitialSpec:
    kind = t.kind("random", ("random", "points"))
    spec: InitialSpec
    if kind == "random":
        hw = t.number("half_width_m", 150.0, gt=0.0)
        spec = RandomInitial(half_width_m=hw,
                             min_target_distance_m=t.number("min_target_distance_m", 10.0, ge=0.0),
                             min_separation_m=t.number("min_separation_m", 5.0, ge=0.0))
        t.finish()
        if spec.min_target_distance_m >= hw * math.sqrt(2.0):
            t.fail("min_target_distance_m", f"must be < half_width_m·√2 ({hw * math.sqrt(2.0):g}), "
                   f"got {spec.min_target_distance_m:g}: no point of the square is that far")
        s = spec.min_separation_m
        # Discs of diameter s around the points lie in a square of side 2hw + s.
        if count > 1 and count * math.pi * s * s / 4.0 > _DISC_PACKING_DENSITY * (2.0 * hw + s) ** 2:
            t.fail("min_separation_m", f"{count} robots {s:g} m apart cannot fit in a "
                   f"{2.0 * hw:g} m square (robots.initial.half_width_m = {hw:g})")
        return spec
    xy = t.points("xy", length=count)
    t.finish()
    rel = np.array(xy, dtype=float) - target0
    on_target = np.flatnonzero(np.hypot(rel[:, 0], rel[:, 1]) == 0.0)
    if on_target.size:
        t.fail(f"xy[{on_target[0]}]", "on the target's initial position")
    _, bad = ccw_gaps(rel)
    if bad is not None:
        t.fail("xy", f"points must be in CCW order around the target's start (angles from point 0 "
               f"increasing strictly, within one turn); point {bad} breaks it")
    return PointsInitial(xy=xy)


def _parse_formation(t: Table, count: int) -> Formation:
    kind = t.kind("uniform", ("uniform", "spacings", "spiral", "points"))
    spec: Formation
    if kind == "uniform":
        spec = UniformFormation(radius_m=t.number("radius_m", 100.0, gt=0.0))
    elif kind == "spacings":
        angles = t.numbers("angles_rad", length=count, gt=0.0)
        total = math.fsum(angles)
        if abs(total - TWO_PI) > ANGLE_SUM_TOL_RAD:
            t.fail("angles_rad", f"must sum to 2π ({TWO_PI:.4f}), got {total:.4f}")
        spec = SpacingsFormation(angles_rad=angles, radii_m=t.numbers("radii_m", length=count, gt=0.0))
    elif kind == "spiral":
        spec = SpiralFormation(a_m=t.number("a_m", gt=0.0), b_m_per_rad=t.number("b_m_per_rad", ge=0.0))
    else:
        xy = t.points("xy", length=count)
        rel = np.array(xy, dtype=float)
        on_target = np.flatnonzero(np.hypot(rel[:, 0], rel[:, 1]) == 0.0)
        if on_target.size:
            t.fail(f"xy[{on_target[0]}]", "a slot on the target (radius 0)")
        _, bad = ccw_gaps(rel)
        if bad is not None:
            t.fail("xy", f"points must be in CCW order around the target (angles from point 0 "
                   f"increasing strictly, within one turn); point {bad} breaks it")
        spec = PointsFormation(xy=xy)
    t.finish()
    return spec


def _parse_law(t: Table, check_law: bool) -> tuple[str, str]:
    """[control] `law` and [control.params]: (the import path, the params as JSON text), the law
    imported and made with its params here, before anything starts (unless `check_law` is False)."""
    path = t.string("law", "")
    params = t.raw("params", {})
    if not path:
        if "params" in t.data:
            t.fail("params", "given without control.law (the paper's law takes its gains as [control] keys)")
        return "", ""
    if not isinstance(params, dict):
        t.fail("params", f"expected a table, got {type_name(params)}")
    try:
        text = json.dumps(params, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        t.fail("params", f"must be plain TOML values (numbers, strings, booleans, arrays, tables): {exc}")
    if not check_law:
        return path, text
    # The robots' package, imported only when a scenario names a law.
    from agents.plugin import LawError, load

    try:
        load(path, params)
    except LawError as err:
        t.fail(err.field.removeprefix("control."), err.message)
    return path, text


def _parse_control(t: Table, check_law: bool = True) -> ControlSpec:
    law, params_json = _parse_law(t, check_law)
    spec = ControlSpec(
        k_r=t.number("k_r", 1.0, gt=0.0),
        k_theta=t.number("k_theta", 1.0, gt=0.0),
        k_w=t.number("k_w", 0.0, ge=0.0),
        omega0=t.number("omega0", 0.0),
        feedforward=t.string("feedforward", "known", FEEDFORWARD_MODES),
        dob_tau_s=t.number("dob_tau_s", 0.1, gt=0.0),
        max_speed_mps=t.number("max_speed_mps", 0.0, ge=0.0),
        law=law,
        params_json=params_json,
    )
    t.finish()
    return spec


# Each model's keys in [robots] (all required for that model, > 0, refused for the others).
_MODEL_KEYS = {"point": (), "unicycle": ("offset_m", "max_speed_mps", "max_turn_rate_rad_s"),
               "double_integrator": ("max_accel_mps2", "inner_gain_per_s")}


def _parse_model(t: Table) -> ModelSpec:
    """[robots] `model` and its keys (the table is the robots table; `finish` is the caller's)."""
    kind = t.string("model", "point", MODELS, what="unknown model")
    for other in MODELS:
        for key in _MODEL_KEYS[other]:
            if key in t.data and key not in _MODEL_KEYS[kind]:
                keys = ", ".join(_MODEL_KEYS[kind]) or "none"
                t.fail(key, f"not a key of model {kind!r} (its keys: {keys})")
    values = {key: t.number(key, gt=0.0) for key in _MODEL_KEYS[kind]}
    if kind == "unicycle":
        return UnicycleModel(**values)
    if kind == "double_integrator":
        return DoubleIntegratorModel(**values)
    return PointModel()


def _target_bounds(spec: TargetSpec) -> tuple[float, float, float]:
    """The target's largest speed (m/s), acceleration (m/s²) and turn rate of its path (rad/s),
    away from a waypoint path's corners."""
    if isinstance(spec, ConstantVelocityTarget):
        return math.hypot(*spec.velocity_mps), 0.0, 0.0
    if isinstance(spec, CircleTarget):
        w = abs(spec.rate_rad_s)
        return spec.radius_m * w, spec.radius_m * w * w, w if spec.radius_m > 0.0 else 0.0
    if isinstance(spec, WaypointsTarget):
        return spec.speed_mps, 0.0, 0.0
    return 0.0, 0.0, 0.0


def disturbance_bound(specs: tuple[DisturbanceSpec, ...]) -> float:
    """An upper bound of |g| over the plane and time (m/s, or m/s² for a double integrator)."""
    total = 0.0
    for spec in specs:
        if isinstance(spec, WindDisturbance):
            total += math.hypot(*spec.velocity_mps)
        elif isinstance(spec, (SinusoidDisturbance, RandomDisturbance)):
            total += spec.amplitude_mps
        elif isinstance(spec, VortexDisturbance):
            total += abs(spec.strength_mps)
    return total


def _check_model(t: Table, model: ModelSpec, formation: Formation, count: int, control: ControlSpec,
                 target: TargetSpec, disturbances: tuple[DisturbanceSpec, ...]) -> None:
    """Refuse, with the numbers, a model whose offset or limits cannot hold the formation."""
    if isinstance(model, PointModel):
        return
    radii, gaps = formation.slots(count)
    r_max = float(np.max(radii))
    w0 = abs(control.omega0)
    speed, accel, turn = _target_bounds(target)
    g_max = disturbance_bound(disturbances)
    if isinstance(model, UnicycleModel):
        if count > 1:
            angles = np.concatenate([[0.0], np.cumsum(gaps[:-1])])
            xy = radii[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
            gap_m = float(np.min(np.hypot(*(np.roll(xy, -1, axis=0) - xy).T)))
            if model.offset_m > gap_m:
                t.fail("offset_m", f"{model.offset_m:g} m is larger than the robots' minimum separation "
                       f"(neighbouring slots {gap_m:.4g} m apart)")
        need = speed + w0 * r_max + g_max
        if model.max_speed_mps < need:
            t.fail("max_speed_mps", f"{model.max_speed_mps:g} m/s cannot keep up: the formation needs "
                   f"{need:.4g} m/s (target {speed:.4g} + |omega0|·R_max {w0 * r_max:.4g} + disturbance {g_max:.4g})")
        need = w0 + turn
        if model.max_turn_rate_rad_s < need:
            t.fail("max_turn_rate_rad_s", f"{model.max_turn_rate_rad_s:g} rad/s cannot keep up: the formation "
                   f"turns at {need:.4g} rad/s (|omega0| {w0:.4g} + the target's path {turn:.4g})")
        return
    need = w0 * w0 * r_max + accel + g_max
    if model.max_accel_mps2 < need:
        t.fail("max_accel_mps2", f"{model.max_accel_mps2:g} m/s² cannot hold the formation: it needs "
               f"{need:.4g} m/s² (omega0²·R_max {w0 * w0 * r_max:.4g} + target {accel:.4g} + disturbance {g_max:.4g})")


def _parse_disturbance(t: Table) -> DisturbanceSpec:
    kind = t.kind(REQUIRED, ("wind", "sinusoid", "random", "vortex"))
    spec: DisturbanceSpec
    if kind == "wind":
        spec = WindDisturbance(velocity_mps=t.vec2("velocity_mps"))
    elif kind == "sinusoid":
        spec = SinusoidDisturbance(amplitude_mps=t.number("amplitude_mps", ge=0.0),
                                   frequency_hz=t.number("frequency_hz", 0.2, ge=0.0))
    elif kind == "random":
        spec = RandomDisturbance(amplitude_mps=t.number("amplitude_mps", ge=0.0),
                                 max_frequency_hz=t.number("max_frequency_hz", 0.5, gt=0.0))
    else:
        spec = VortexDisturbance(strength_mps=t.number("strength_mps"),
                                 core_radius_m=t.number("core_radius_m", gt=0.0),
                                 centre_m=t.vec2("centre_m", (0.0, 0.0)))
    t.finish()
    return spec


def parse_scenario(data: dict[str, Any], source: str = "<scenario>", *, robots: int | None = None,
                   duration_s: float | None = None, seed: int | None = None, check_law: bool = True) -> Scenario:
    """Validate already-parsed TOML data (or `Scenario.to_dict()` output) into a Scenario.

    `robots`, `duration_s` and `seed` override the file (the CLI's flags) and are
    checked like the file's own values. A plug-in law (`control.law`) is imported and made
    with its params, unless `check_law` is False (a log's reader that never runs the law).
    """
    if not isinstance(data, dict):
        raise ScenarioError(source, "", f"expected a table at the top level, got {type_name(data)}")
    data = dict(data)
    if duration_s is not None:
        data["duration_s"] = duration_s
    if seed is not None:
        data["seed"] = seed
    if robots is not None:
        table = data.get("robots", {})
        data["robots"] = {**table, "count": robots} if isinstance(table, dict) else table

    top = Table(data, "", source)
    default_name = Path(source).stem if source.endswith(".toml") else "scenario"
    name = top.string("name", default_name)
    if not name.strip():
        top.fail("name", "must not be empty")
    seed_value = top.integer("seed", 0, ge=0)
    duration = top.number("duration_s", 10.0, gt=0.0)
    tick_hz = top.number("tick_hz", 100.0, gt=0.0, le=MAX_TICK_HZ)
    if not duration * tick_hz <= MAX_TICKS:  # also inf: 1e308 s would overflow the tick count
        top.fail("duration_s", f"{duration:g} s at tick_hz = {tick_hz:g} is more than {MAX_TICKS:.0e} ticks")
    if round(duration * tick_hz) < 1:
        top.fail("duration_s", f"shorter than one tick ({1.0 / tick_hz:g} s at tick_hz = {tick_hz:g})")
    mode = top.string("mode", "lockstep", MODES)
    deadline_ms = top.number("deadline_ms", 1000.0, gt=0.0)

    target = _parse_target(top.table("target"))
    rt = top.table("robots")
    count = rt.integer("count", 9, ge=1, le=MAX_ROBOTS)
    lost_policy = rt.string("lost_policy", "hold", LOST_POLICIES)
    initial = _parse_initial(rt.table("initial"), count, target_start_m(target))
    model = _parse_model(rt)
    rt.finish()
    formation = _parse_formation(top.table("formation"), count)
    control = _parse_control(top.table("control"), check_law)
    disturbances = tuple(_parse_disturbance(t) for t in top.tables("disturbances"))
    _check_model(rt, model, formation, count, control, target, disturbances)
    st = top.table("sensing")
    sensing = SensingSpec(noise_std_m=st.number("noise_std_m", 0.0, ge=0.0),
                          noise_std_mps=st.number("noise_std_mps", 0.0, ge=0.0))
    st.finish()
    mt = top.table("monitors")
    monitors = MonitorSpec(safety_distance_m=mt.number("safety_distance_m", 1.0, ge=0.0),
                           divergence_window_s=mt.number("divergence_window_s", 2.0, gt=0.0))
    mt.finish()
    rec = top.table("recorder")
    recorder = RecorderSpec(on_failure=rec.string("on_failure", "continue", RECORDER_FAILURE_POLICIES))
    rec.finish()
    faults = [parse_fault(ft, count, duration) for ft in top.tables("faults")]
    top.finish()

    return Scenario(name=name, seed=seed_value, duration_s=duration, tick_hz=tick_hz, mode=mode,
                    deadline_ms=deadline_ms,
                    robots=RobotsSpec(count=count, initial=initial, lost_policy=lost_policy, model=model),
                    formation=formation, control=control, target=target, disturbances=disturbances,
                    sensing=sensing, monitors=monitors, recorder=recorder, faults=tuple(faults), source=source)


def load_scenario(path: str | Path, *, robots: int | None = None, duration_s: float | None = None,
                  seed: int | None = None) -> Scenario:
    """Read and validate a scenario TOML file; every failure is a one-line ScenarioError."""
    source = str(path)
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(source, "", "no such file") from None
    except IsADirectoryError:
        raise ScenarioError(source, "", "is a directory, not a scenario file") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(source, "", f"not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise ScenarioError(source, "", f"cannot read: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "", f"invalid TOML: {exc}") from None
    return parse_scenario(data, source, robots=robots, duration_s=duration_s, seed=seed)
