"""What the bench's sections share: the scenario every measurement runs, and a process's CPU time."""

from __future__ import annotations

import math
import os
from pathlib import Path


def scenario_toml(name: str, n: int, mode: str, tick_hz: float, duration_s: float) -> str:
    """The paper's uniform circle for N robots, its start area grown with N so any count fits 5 m apart."""
    half_width = 150.0 * math.sqrt(max(1.0, n / 9))
    return (f'name = "{name}"\nseed = 1\nduration_s = {duration_s!r}\ntick_hz = {tick_hz!r}\nmode = "{mode}"\n\n'
            f'[robots]\ncount = {n}\ninitial = {{ kind = "random", half_width_m = {half_width:.1f}, '
            f'min_target_distance_m = 10.0, min_separation_m = 5.0 }}\n\n'
            '[formation]\nkind = "uniform"\nradius_m = 100.0\n\n'
            '[control]\nk_r = 1.0\nk_theta = 1.0\nfeedforward = "known"\n\n'
            '[target]\nkind = "static"\nposition_m = [0.0, 0.0]\n')


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a live process (all its threads)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None
