"""The run summary as the few lines `zenform run` and `zenform info` print."""

from __future__ import annotations


def _fixed(value: float | None, digits: int, unit: str) -> str:
    """A figure to `digits` decimals with its unit, or "none" where the run has none (one robot
    has no pair distance; no live robot, no error)."""
    return "none" if value is None else f"{value:.{digits}f} {unit}"


def robots_word(n: int) -> str:
    """How many robots, in words that read right for one: "1 robot", "9 robots"."""
    return f"{n} robot" if n == 1 else f"{n} robots"


def format_summary(s: dict) -> str:
    """The run summary `s` as the lines `zenform run` and `zenform info` print, optional figures only when present."""
    conv = "never" if s["convergence_time_s"] is None else f"{s['convergence_time_s']:.2f} s"
    lines = [
        f"{s['scenario']}: {robots_word(s['robots'])}, {s['ticks']} ticks ({s['sim_time_s']:.2f} s simulated) "
        f"in {s['wall_time_s']:.2f} s",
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
