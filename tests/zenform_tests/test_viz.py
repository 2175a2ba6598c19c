"""The Foxglove views: scene, plot rows and the shipped layout, from world states and goals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'zenform[foxglove]')")

from protocol import Event, Goal, Keys, WorldState  # noqa: E402
from zenform.viz.layout import layout_json  # noqa: E402
from zenform.viz.scene import SwarmScene  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _goal(gap: float) -> Goal:
    return Goal(seq=0, t_ns=0, radius_m=10.0, gap_next_rad=gap, gap_prev_rad=gap, k_r=1.0, k_theta=1.0, k_w=0.0,
                omega0_rad_s=0.0, feedforward="known", dob_tau_s=0.1, max_speed_mps=0.0)


def _state(tick: int, pos, alive=None) -> WorldState:
    pos = np.asarray(pos, dtype=float)
    n = len(pos)
    alive = np.ones(n, bool) if alive is None else np.asarray(alive, bool)
    return WorldState(tick, tick * 10_000_000, pos, np.zeros((n, 2)), alive, (0.0, 0.0, 0.0, 0.0), np.ones(n, bool))


def test_the_shipped_layout_is_what_the_code_builds():
    assert (ROOT / "docs" / "foxglove-layout.json").read_text() == layout_json()


def test_scene_rows_and_lost_robots():
    view = SwarmScene(Keys("v"))
    assert view.scene() is None and view.errors() is None
    for i in range(3):
        view.on_goal(i, _goal(2 * np.pi / 3))
    pos = [[10.5, 0.0], [-5.0, 8.66], [-5.0, -8.66]]
    view.on_state(_state(1, pos, alive=[True, False, True]))
    row = view.errors()
    assert row["radial_error_max_m"] == pytest.approx(0.5, abs=1e-9) and len(row["radial_error_m"]) == 3
    assert row["min_pair_distance_m"] > 0
    data = view.scene(123).encode()  # Foxglove's protobuf, from the SDK (its objects are opaque)
    assert b"1 lost" in data and b"0" in data and b"robots" in data and b"formation" in data
    view.on_event(Event(5, "robot_lost", "world", 1, "robot 1 lost"))
    view.on_event(Event(6, "commands_applied", "world", None, ""))  # one a tick: not for the table
    assert [r["kind"] for r in view.take_events()] == ["robot_lost"] and view.take_events() == []


def test_one_robot_has_no_spacing_and_no_pair():
    view = SwarmScene(Keys("v"))
    view.on_goal(0, _goal(2 * np.pi))
    view.on_state(_state(0, [[10.0, 0.0]]))
    row = view.errors()
    assert row["spacing_error_rad"] == [None] and row["spacing_error_max_rad"] is None
    assert row["min_pair_distance_m"] is None and row["radial_error_max_m"] == pytest.approx(0.0, abs=1e-12)
    assert view.scene(1) is not None


def test_trails_restart_when_time_goes_back():
    view = SwarmScene(Keys("v"))
    for k in range(0, 100, 5):
        view.on_state(_state(k, [[float(k), 0.0]]))
    assert len(view._trail) > 5
    view.on_state(_state(3, [[0.0, 0.0]]))  # a new run, or a world resumed earlier
    assert len(view._trail) == 1


def test_the_recorders_views_draw_every_event_but_the_per_tick_record_whatever_its_bytes():
    import msgpack

    from zenform.viz.scene import EVENTS_TOPIC, LogViews

    keys = Keys("v")
    views = LogViews(keys)
    quiet = Event(5, "commands_applied", "world", None, "", {"tick": 3, "robots": [0, 1]}).encode()
    loud = Event(6, "robot_lost", "world", 2, "no command for 1.0 s").encode()
    garbage = [b"\xc1", msgpack.packb({"kind": ["commands_applied"]}), msgpack.packb({"kind": "commands_applied"}),
               msgpack.packb([1, 2]), msgpack.packb({"kind": "robot_lost"})]
    assert views.observe(keys.events, quiet, 10) == []
    for g in garbage:
        assert views.observe(keys.events, g, 10) == []
    rows = views.observe(keys.events, loud, 11)
    assert [r[0] for r in rows] == [EVENTS_TOPIC] and b"robot_lost" in rows[0][2]
    assert views.observe(keys.sense(0), b"anything", 12) == [] and views.observe(keys.sense(0), b"", 13) == []
