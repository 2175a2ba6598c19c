"""`zenform monitor` on a terminal: the rich view fits the terminal and keeps its header."""

from __future__ import annotations

import numpy as np
import pytest
from rich.console import Console

from protocol import Event, Goal, Keys, WorldState
from protocol.bus import MemoryBus
from zenform.monitor import SwarmView

KEYS = Keys("mon")


def _view(n: int, events: int, lost: tuple[int, ...] = ()) -> SwarmView:
    bus = MemoryBus()
    view = SwarmView(bus, KEYS)
    gap = 2 * np.pi / n
    for i in range(n):
        bus.put(KEYS.goal(i), Goal(seq=0, t_ns=0, radius_m=100.0, gap_next_rad=gap, gap_prev_rad=gap, k_r=1.0,
                                   k_theta=1.0, k_w=0.0, omega0_rad_s=0.0, feedforward="known", dob_tau_s=0.1,
                                   max_speed_mps=0.0).encode())
    phi = np.arange(n) * gap
    pos = np.stack([100.5 * np.cos(phi), 100.5 * np.sin(phi)], axis=1)
    alive = np.ones(n, bool)
    alive[list(lost)] = False
    bus.put(KEYS.world_state, WorldState(7, 70_000_000, pos, np.zeros((n, 2)), alive, (0, 0, 0, 0)).encode())
    for k in range(events):
        bus.put(KEYS.events, Event(k * 10**9, "robot_lost", "world", k % n, f"robot {k % n} lost, a long "
                                   "detail that goes on and on past the edge of any terminal").encode())
    return view


def _screen(view: SwarmView, width: int, height: int) -> list[str]:
    console = Console(width=width, height=height, record=True, force_terminal=True, color_system=None)
    console.print(view.render(width, height))
    return console.export_text().rstrip("\n").split("\n")


@pytest.mark.parametrize("n", [1, 9, 50])
@pytest.mark.parametrize("events", [0, 3, 30])
def test_the_view_fits_80x24_and_keeps_its_header(n, events):
    lines = _screen(_view(n, events, lost=(0,)), 80, 24)
    assert len(lines) <= 24 and all(len(ln) <= 80 for ln in lines)
    assert lines[0].startswith("zenform monitor  zenform/mon   world")
    assert lines[1].startswith("tick 7")
    assert lines[2].startswith("radial error max")
    text = "\n".join(lines)
    rows = [ln for ln in lines if ln.strip()[:1].isdigit() and ("yes" in ln or "NO" in ln)]
    if n <= 9:
        assert len(rows) == n  # everyone fits
    else:
        assert "more robots" in text and len(rows) + int(text.split("… and ")[1].split()[0]) == n
    if events:
        assert "recent events:" in text and "robot_lost" in text
    assert "NO" in rows[0]  # robot 0 is lost


def test_a_tall_terminal_shows_every_robot_and_eight_events():
    lines = _screen(_view(50, 30), 100, 80)
    rows = [ln for ln in lines if ln.strip()[:1].isdigit() and "yes" in ln]
    assert len(rows) == 50 and "more robots" not in "\n".join(lines)
    assert sum("robot_lost" in ln for ln in lines) == 8


def test_a_tiny_terminal_still_shows_the_header():
    lines = _screen(_view(9, 5), 40, 5)
    assert lines[0].startswith("zenform monitor") and len(lines) <= 5
