"""The run summary as the few lines `zenform run` and `zenform info` print."""

from __future__ import annotations

from typing import Any

# A robot model's limits as the summary names them: scenario key -> (label, unit), in print order.
MODEL_LIMITS = {
    "offset_m": ("offset", "m"),
    "max_speed_mps": ("max speed", "m/s"),
    "max_turn_rate_rad_s": ("max turn rate", "rad/s"),
    "max_accel_mps2": ("max accel", "m/s²"),
    "inner_gain_per_s": ("inner gain", "1/s"),
}
# Which of them each model has (a model this build does not know: every one its scenario gives).
MODEL_KEYS = {
    "unicycle": ("offset_m", "max_speed_mps", "max_turn_rate_rad_s"),
    "double_integrator": ("max_accel_mps2", "inner_gain_per_s"),
}


def _fixed(value: float | None, digits: int, unit: str) -> str:
    """A figure to `digits` decimals with its unit, or "none" where the run has none (one robot
    has no pair distance; no live robot, no error)."""
    return "none" if value is None else f"{value:.{digits}f} {unit}"


def robots_word(n: int) -> str:
    """How many robots, in words that read right for one: "1 robot", "9 robots"."""
    return f"{n} robot" if n == 1 else f"{n} robots"


def robot_model_of(scenario: dict | None) -> dict[str, Any] | None:
    """The robot model of a scenario dict (a run_start's) and its limits, as the summary's
    `robot_model`: {"model": name, limit key: value, ...}; None for kinematic points (the
    default), whose summary stays as it always was."""
    robots = scenario.get("robots") if isinstance(scenario, dict) else None
    if not isinstance(robots, dict):
        return None
    model = robots.get("model", "point")
    if not isinstance(model, str) or model == "point":
        return None
    out: dict[str, Any] = {"model": model}
    for key in MODEL_KEYS.get(model, tuple(MODEL_LIMITS)):  # flat in [robots], as world.scenario.specs writes them
        value = robots.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            out[key] = value
    return out


def robot_model_summary(sc: Any) -> dict[str, Any] | None:
    """A scenario's `robot_model` for its run summary (`robot_model_of`), with, for a double
    integrator, the inner gain below which its linearised loop is unstable at the run's tick and
    feed-forward (`world.model.theory.critical_inner_gain`); None for kinematic points."""
    model = robot_model_of(sc.to_dict())
    if model is not None and model["model"] == "double_integrator":
        from world.model.theory import critical_inner_gain

        c = sc.control
        model["critical_inner_gain_per_s"] = round(critical_inner_gain(
            c.k_r, c.k_theta, c.k_w, gaps=sc.gaps_rad if sc.count > 1 else None, n=sc.count,
            dt=1.0 / sc.tick_hz, dob_tau_s=c.dob_tau_s if c.feedforward == "dob" else None), 6)
    return model


def format_robot_model(model: dict[str, Any]) -> str:
    """`robot_model_of`'s dict as the summary line's text: "unicycle (offset 0.5 m, max speed 5 m/s)"."""
    limits = [f"{label} {model[key]:g} {unit}" for key, (label, unit) in MODEL_LIMITS.items() if key in model]
    critical = model.get("critical_inner_gain_per_s")
    if isinstance(critical, (int, float)):
        limits.append(f"stable above {critical:.3g} 1/s")
    return model["model"] + (f" ({', '.join(limits)})" if limits else "")


def format_summary(s: dict) -> str:
    """The run summary `s` as the lines `zenform run` and `zenform info` print, optional figures only when present."""
    conv = "never" if s["convergence_time_s"] is None else f"{s['convergence_time_s']:.2f} s"
    lines = [
        f"{s['scenario']}: {robots_word(s['robots'])}, {s['ticks']} ticks ({s['sim_time_s']:.2f} s simulated) "
        f"in {s['wall_time_s']:.2f} s",
        *([f"  robot model     {format_robot_model(s['robot_model'])}"] if s.get("robot_model") else []),
        f"  radial error    {_fixed(s['radial_error_max_m'], 4, 'm')}     "
        f"spacing error  {_fixed(s['spacing_error_max_rad'], 4, 'rad')}",
        f"  min distance    {_fixed(s['min_pair_distance_m'], 2, 'm')} "
        f"(initially {_fixed(s['initial_min_pair_distance_m'], 2, 'm')})"
        f"     order violations {s['order_violations']}",
        f"  converged       {conv}     deadline misses {s['deadline_misses']}     "
        f"rejected messages {s['rejected_messages']}",
    ]
    extra = []
    for key, label in (("late_commands", "late commands"), ("robots_lost", "robots lost"),
                       ("safety_violations", "safety violations"), ("divergence_events", "divergence")):
        if s.get(key):
            extra.append(f"{label} {s[key]}")
    for key, label in (("command_age_p99_ms", "command age p99"), ("tick_jitter_p99_ms", "tick jitter p99")):
        if s.get(key) is not None:
            extra.append(f"{label} {s[key]:.2f} ms")
    if extra:
        lines.append("  " + "     ".join(extra))
    if s.get("log_path"):
        lines.append(f"  log             {s['log_path']}")
    return "\n".join(lines)
