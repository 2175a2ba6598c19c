"""`zenform plot` draws a robot's heading when the log's states carry one (a unicycle's), and a point
model's figures as before; on a synthetic log written by the recorder's own McapLog."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib", reason="matplotlib is not installed (pip install 'zenform[plot]')")

from matplotlib.quiver import Quiver  # noqa: E402

from protocol import Event, Keys, WorldState  # noqa: E402
from world.scenario.file import parse_scenario  # noqa: E402
from zenform.logs import plot  # noqa: E402
from zenform.logs.reader import load_run  # noqa: E402
from zenform.logs.recorder import McapLog  # noqa: E402

N = 3
TICKS = 200
HZ = 100.0
R = 20.0
W = 0.5  # rad/s about the target
OFF = 0.4  # the heading's lead over the tangent, rad (as a unicycle's body lags its offset point)


def _heading(k: int) -> np.ndarray:
    return np.arange(N) * 2 * math.pi / N + W * k / HZ + math.pi / 2 + OFF


def _write(path: Path, *, headings: bool, gone_after: int | None = None) -> Path:
    """N robots turning on a circle of radius R about a static target, headings tangent plus OFF;
    robot 2's body leaves the plane after tick `gone_after`."""
    keys = Keys("hd")
    sc = parse_scenario({"name": "headings", "seed": 1, "duration_s": TICKS / HZ, "tick_hz": HZ,
                         "robots": {"count": N}, "formation": {"radius_m": R}})
    log = McapLog(path, {"swarm": keys.swarm})
    t0 = 1_800_000_000_000_000_000
    log.write(keys.events, Event(0, "run_start", "world", None, "",
                                 {"scenario_json": json.dumps(sc.to_dict(), sort_keys=True)}).encode(), t0)
    for k in range(TICKS + 1):
        angle = np.arange(N) * 2 * math.pi / N + W * k / HZ
        pos = R * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        vel = R * W * np.stack([-np.sin(angle), np.cos(angle)], axis=1)
        present = np.ones(N, bool)
        if gone_after is not None and k > gone_after:
            present[2] = False
        state = WorldState(k, int(k * 1e9 / HZ), pos, vel, present.copy(), (0.0, 0.0, 0.0, 0.0), present,
                           _heading(k) if headings else None)
        log.write(keys.world_state, state.encode(), t0 + (k + 1) * 10_000_000)
    log.close()
    return path


def _quivers(series: plot.RunSeries) -> list[Quiver]:
    fig = plot._trajectories_figure(series, plot.robot_colours(series.n))
    return [c for c in fig.axes[0].collections if isinstance(c, Quiver)]


def test_headings_are_read_from_the_states_and_drawn_along_each_path(tmp_path):
    series = plot.run_series(load_run(_write(tmp_path / "uni.mcap", headings=True)))
    assert series.heading_rad is not None and series.heading_rad.shape == (TICKS + 1, N)
    np.testing.assert_array_equal(series.heading_rad[57], _heading(57))
    along, last = plot.heading_samples(series)
    # each robot moves at a constant speed: equal path lengths are equal times
    for ticks in along:
        assert ticks[0] == 0 and ticks[-1] == TICKS and len(ticks) == plot.HEADING_ARROWS + 1
        assert np.ptp(np.diff(ticks)) <= 1
    assert last.tolist() == [TICKS] * N
    small, big = _quivers(series)
    for quiver, ticks in ((small, along), (big, [[TICKS]] * N)):
        want = np.concatenate([_heading(k)[i:i + 1] for i in range(N) for k in ticks[i]])
        np.testing.assert_allclose(np.arctan2(quiver.V, quiver.U), np.angle(np.exp(1j * want)), atol=1e-9)
        xy = np.array([[series.pos[k, i, 0], series.pos[k, i, 1]] for i in range(N) for k in ticks[i]])
        np.testing.assert_allclose(quiver.X, xy[:, 0])  # each arrow from the robot's reference point
        np.testing.assert_allclose(quiver.Y, xy[:, 1])
    assert np.all(np.hypot(big.U, big.V) > np.hypot(small.U, small.V).max())  # the end one is larger


def test_arrows_are_spread_along_the_path_not_bunched_where_a_robot_stands(tmp_path):
    series = plot.run_series(load_run(_write(tmp_path / "uni.mcap", headings=True)))
    series.pos[100:, 0] = series.pos[100, 0]  # robot 0 stops half way
    along, _ = plot.heading_samples(series)
    assert along[0][-1] == 100 and len(along[0]) == plot.HEADING_ARROWS + 1
    series.pos[:, 1] = series.pos[0, 1]  # robot 1 never moves
    assert plot.heading_samples(series)[0][1].tolist() == [0]


def test_a_body_that_left_the_plane_has_its_last_heading_where_it_was_last_seen(tmp_path):
    series = plot.run_series(load_run(_write(tmp_path / "gone.mcap", headings=True, gone_after=120)))
    assert np.isnan(series.heading_rad[121:, 2]).all() and np.isfinite(series.heading_rad[:, :2]).all()
    along, last = plot.heading_samples(series)
    assert last.tolist() == [TICKS, TICKS, 120] and along[2][-1] == 120
    small, big = _quivers(series)
    assert len(big.U) == N and len(small.U) == sum(len(a) for a in along)


def test_a_point_model_has_no_heading_and_no_arrow(tmp_path):
    series = plot.run_series(load_run(_write(tmp_path / "point.mcap", headings=False)))
    assert series.heading_rad is None and _quivers(series) == []


def test_the_trajectory_figure_with_headings_draws(tmp_path):
    """The arrows render (matplotlib draws at savefig); every figure of a real unicycle log is
    written by tests/integration/test_models_downstream.py."""
    series = plot.run_series(load_run(_write(tmp_path / "uni.mcap", headings=True)))
    buf = io.BytesIO()
    plot._trajectories_figure(series, plot.robot_colours(series.n)).savefig(buf, format="png", dpi=40)
    assert buf.getvalue()[:8] == b"\x89PNG\r\n\x1a\n"
