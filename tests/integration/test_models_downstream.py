"""Every log verb downstream of a run, on real `zenform run` logs of the unicycle and double-integrator
scenarios: info names the model and its limits, plot draws the headings, the recorded Foxglove scene
has an arrow per robot along its heading (a double integrator's, none)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SCENARIOS, Procs

pytestmark = pytest.mark.integration


def _run(tmp: Path, scenario: str, swarm: str) -> Path:
    procs = Procs(tmp)
    try:
        res = procs.run("run", str(SCENARIOS / scenario), "--duration", "3", "--out", str(tmp), "-q",
                        "--swarm", swarm, timeout=180)
    finally:
        procs.cleanup()
    assert res.returncode == 0, res.stderr
    logs = list(tmp.glob("*.mcap"))
    assert len(logs) == 1, logs
    return logs[0]


@pytest.fixture(scope="module")
def unicycle_log(tmp_path_factory) -> Path:
    return _run(tmp_path_factory.mktemp("uni"), "unicycle_circle.toml", "tuni" + str(np.random.randint(1 << 30)))


@pytest.fixture(scope="module")
def di_log(tmp_path_factory) -> Path:
    return _run(tmp_path_factory.mktemp("di"), "double_integrator_disturbed.toml",
                "tdi" + str(np.random.randint(1 << 30)))


def _info(log: Path, tmp: Path) -> tuple[str, dict]:
    procs = Procs(tmp)
    try:
        text = procs.run("info", str(log), timeout=120)
        js = procs.run("info", str(log), "--json", timeout=120)
    finally:
        procs.cleanup()
    assert text.returncode == 0 and js.returncode == 0, text.stderr + js.stderr
    return text.stdout, json.loads(js.stdout)


def test_info_names_the_unicycle_and_its_limits(unicycle_log, tmp_path):
    text, info = _info(unicycle_log, tmp_path)
    model = info["summary"]["robot_model"]
    assert model == {"model": "unicycle", "offset_m": 1.0, "max_speed_mps": 40.0, "max_turn_rate_rad_s": 1.5}
    assert "robot model     unicycle (offset 1 m, max speed 40 m/s, max turn rate 1.5 rad/s)" in text


def test_info_names_the_double_integrator_and_its_critical_gain(di_log, tmp_path):
    from world.model import theory

    text, info = _info(di_log, tmp_path)
    model = info["summary"]["robot_model"]
    k_star = theory.critical_inner_gain(1.0, 1.0, 0.0, n=9, dt=0.01, dob_tau_s=0.1)
    assert model["model"] == "double_integrator" and model["inner_gain_per_s"] == 10.0
    assert model["max_accel_mps2"] == 20.0 and model["critical_inner_gain_per_s"] == pytest.approx(k_star, abs=1e-6)
    assert f"inner gain 10 1/s, stable above {k_star:.3g} 1/s" in text


def test_plot_draws_the_unicycles_headings_and_not_the_double_integrators(unicycle_log, di_log, tmp_path):
    from matplotlib.image import imread

    from zenform.logs import plot
    from zenform.logs.reader import load_run

    run = load_run(unicycle_log)
    series = plot.run_series(run)
    assert series.heading_rad is not None and np.isfinite(series.heading_rad).all()
    np.testing.assert_array_equal(series.heading_rad[-1], run.states[-1].heading)
    for path in plot.plot_run(run, tmp_path / "uni"):
        assert imread(path).shape[0] >= 400
    assert plot.run_series(load_run(di_log)).heading_rad is None


def test_the_recorded_scene_has_an_arrow_along_each_heading(unicycle_log, di_log):
    pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'zenform[foxglove]')")
    pytest.importorskip("google.protobuf", reason="protobuf is not installed")
    from mcap.reader import make_reader

    from tests.integration.test_foxglove import _protobuf_class
    from zenform.logs.reader import load_run, read_messages

    for log, arrows in ((unicycle_log, True), (di_log, False)):
        with open(log, "rb") as f:
            summary = make_reader(f).get_summary()
        channel = next(c for c in summary.channels.values() if c.topic == "/foxglove/scene")
        scene_type = _protobuf_class(summary.schemas[channel.schema_id].data, "foxglove.SceneUpdate")
        scenes = [(m.publish_time_ns, scene_type.FromString(m.data)) for m in read_messages(log)
                  if m.topic == "/foxglove/scene"]
        assert scenes
        t_ns, last = scenes[-1]
        robots = next(e for e in last.entities if e.id == "robots")
        if not arrows:
            assert len(robots.arrows) == 0
            continue
        state = next(s for s in load_run(log).states if s.t_ns == t_ns)  # the state the scene drew
        assert len(robots.arrows) == 9
        for arrow, theta in zip(robots.arrows, state.heading, strict=True):
            yaw = 2 * math.atan2(arrow.pose.orientation.z, arrow.pose.orientation.w)
            assert abs(math.remainder(yaw - theta, 2 * math.pi)) < 1e-9
