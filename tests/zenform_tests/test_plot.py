"""`zenform plot` on the log of a real swarm: every figure is a readable, non-blank PNG."""

from __future__ import annotations

import argparse
import uuid
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread
from mcap.writer import Writer

from protocol import Event
from protocol.mcap_schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, schema_for
from tests.conftest import SCENARIOS, Procs
from zenform.logs import plot
from zenform.logs.reader import LogError, load_run

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def log_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real 3 s uniform-circle run: router, recorder, world and 9 robot processes."""
    tmp = tmp_path_factory.mktemp("plot-run")
    procs = Procs(tmp)
    try:
        done = procs.run("run", str(SCENARIOS / "uniform_circle.toml"), "--duration", "3", "--out", str(tmp),
                         "-q", "--swarm", "t" + uuid.uuid4().hex[:10], timeout=120)
    finally:
        procs.cleanup()
    assert done.returncode == 0, done.stderr
    path = tmp / "uniform-circle.mcap"
    assert path.is_file()
    return path


@pytest.fixture(scope="module")
def figures(log_path: Path, tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return plot.plot_run(load_run(log_path), tmp_path_factory.mktemp("figures"))


def assert_figure(path: Path) -> None:
    assert path.is_file(), path
    assert path.read_bytes()[:8] == PNG_MAGIC, f"{path} is not a PNG"
    img = imread(path)
    height, width = img.shape[:2]
    assert 400 <= height <= 2000 and 600 <= width <= 2000, (path, img.shape)
    rgb = np.round(img[..., :3] * 255).astype(np.uint32)
    colours = np.unique((rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2])
    assert colours.size > 20, f"{path} is (nearly) blank: {colours.size} colours"
    assert (rgb < 230).any(axis=-1).mean() > 0.01, f"{path} draws almost nothing"


def test_plot_run_writes_every_figure(figures: list[Path]) -> None:
    assert [p.name for p in figures] == list(plot.FIGURES)
    for path in figures:
        assert_figure(path)


def test_series_matches_the_run(log_path: Path) -> None:
    run = load_run(log_path)
    series = plot.run_series(run)
    ticks = len(run.states)
    assert series.n == 9 and series.t_s.shape == (ticks,)
    assert series.radial_m.shape == series.spacing_rad.shape == (ticks, 9)
    assert series.t_s[-1] == pytest.approx(3.0)
    assert series.goal_xy is not None
    sc = run.scenario()  # the goals sit at R_i about the final target
    dist = np.hypot(*(series.goal_xy - series.target[-1, :2]).T)
    np.testing.assert_allclose(dist, sc.radii_m)
    assert np.all(np.isfinite(series.min_distance_m)) and series.min_distance_m.min() > 0
    assert series.windows == [] and series.marks == {}


def test_the_plot_verb_prints_each_figure(log_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="zenform")
    sub = parser.add_subparsers(dest="verb")
    plot.register(sub)
    args = parser.parse_args(["plot", str(log_path)])
    assert args.func(args) == 0
    printed = [Path(line) for line in capsys.readouterr().out.splitlines()]
    out_dir = log_path.with_name(f"{log_path.stem}-plots")  # the default: next to the log
    assert printed == [out_dir / name for name in plot.FIGURES]
    for path in printed:
        assert_figure(path)
    assert parser.parse_args(["plot", str(log_path), "--out", "elsewhere"]).out == "elsewhere"


def test_a_run_without_world_states_is_one_line_error(log_path: Path, tmp_path: Path) -> None:
    with pytest.raises(LogError) as err:
        plot.plot_run(load_run(log_path, states=False), tmp_path)
    assert "\n" not in str(err.value) and "no world states" in str(err.value)


def test_the_verb_refuses_a_log_that_holds_only_events(tmp_path: Path) -> None:
    path = tmp_path / "events-only.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="zenform")
        name, data = schema_for("event")
        channel = writer.register_channel("zenform/x/events", MESSAGE_ENCODING,
                                          writer.register_schema(name, SCHEMA_ENCODING, data))
        writer.add_message(channel, 0, Event(0, "run_start", "world").encode(), 0)
        writer.finish()
    parser = argparse.ArgumentParser(prog="zenform")
    plot.register(parser.add_subparsers(dest="verb"))
    args = parser.parse_args(["plot", str(path), "--out", str(tmp_path / "figs")])
    with pytest.raises(LogError) as err:
        args.func(args)
    assert "\n" not in str(err.value) and str(path) in str(err.value)
    assert not (tmp_path / "figs").exists()


def test_fault_windows_pair_by_fault_id_and_losses_by_robot() -> None:
    s = 1_000_000_000
    events = [Event(2 * s, "partition_start", "faults", data={"fault": 7}),
              Event(3 * s, "fault_start", "world", data={"fault": 8, "fault_kind": "delay"}),
              Event(4 * s, "partition_end", "faults", data={"fault": 7}),
              Event(5 * s, "robot_lost", "world", robot=3),
              Event(6 * s, "robot_lost", "world", robot=4),
              Event(7 * s, "robot_alive", "world", robot=3),
              Event(8 * s, "order_violation", "world"),
              Event(9 * s, "run_end", "world")]
    windows = plot.event_windows(events, end_s=10.0)
    spans = [(w.start_s, w.end_s, w.label, w.robot) for w in windows]
    assert spans == [(2.0, 4.0, "fault: partition", None), (3.0, 10.0, "fault: delay", None),
                     (5.0, 7.0, "robot lost", 3), (6.0, 10.0, "robot lost", 4)]
    assert windows[0].colour != windows[1].colour
    marks = plot.event_marks(events)
    assert list(marks) == ["order violation"] and marks["order violation"].tolist() == [8.0]


def _edited(run, **changes):
    """The same run with its states and scenario edited (a log we could not easily record)."""
    import dataclasses
    import json

    run = dataclasses.replace(run, states=list(run.states), events=list(run.events))
    if "robots" in changes:
        keep = changes["robots"]
        run.states = [dataclasses.replace(s, pos=s.pos[:keep], vel=s.vel[:keep], alive=s.alive[:keep],
                                          present=s.present[:keep]) for s in run.states]
        scenario = json.loads(json.dumps(run.scenario_dict))
        scenario["robots"]["count"] = keep
        run.scenario_dict = scenario
    if "gone" in changes:
        rid, from_tick = changes["gone"]
        for k in range(from_tick, len(run.states)):
            present = run.states[k].present.copy()
            present[rid] = False
            run.states[k] = dataclasses.replace(run.states[k], present=present)
        run.events.append(Event(run.states[from_tick].t_ns, "robot_lost", "world", robot=rid))
    return run


def test_a_robot_that_leaves_leaves_a_gap(log_path: Path, tmp_path: Path) -> None:
    run = _edited(load_run(log_path), gone=(4, 100))
    series = plot.run_series(run)
    assert np.isnan(series.radial_m[100:, 4]).all() and np.isfinite(series.radial_m[:100, 4]).all()
    assert np.isnan(series.pos[100:, 4]).all()
    assert np.isfinite(np.delete(series.spacing_rad[100:], 4, axis=1)).all()
    assert [(w.robot, w.end_s) for w in series.windows] == [(4, series.t_s[-1])]
    for path in plot.plot_run(run, tmp_path):
        assert_figure(path)


def test_a_lone_robot(log_path: Path, tmp_path: Path) -> None:
    series = plot.run_series(_edited(load_run(log_path), robots=1))
    assert series.n == 1 and np.isnan(series.min_distance_m).all()
    for path in plot.plot_run(_edited(load_run(log_path), robots=1), tmp_path):
        assert_figure(path)
