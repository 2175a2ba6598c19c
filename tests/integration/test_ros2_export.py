"""`zenform export --ros2`: real runs' logs as rosbag2 directories, read back with rosbags' built-in
Jazzy typestore (not the bag's own schemas) and decoded independently with mcap-ros2-support,
every value compared with the zenform log; a split recording exported by its name."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SCENARIOS, Procs, free_port, processes_matching, wait_until
from zenform.logs.foxglove import formation_points
from zenform.logs.multi import load_runs
from zenform.logs.reader import read_messages
from zenform.logs.recorder import split_files, split_path
from zenform.logs.resim import logged_commands

pytest.importorskip("rosbags")
pytestmark = pytest.mark.integration
N = 4


def _run(ps: Procs, tmp: Path, scenario: str, name: str, *extra: str) -> Path:
    res = ps.run("run", str(SCENARIOS / scenario), "--robots", str(N), "--out", str(tmp / name),
                 "--summary-json", str(tmp / f"{name}.json"), "--swarm", name + str(free_port()), "--quiet", *extra)
    assert res.returncode == 0, res.stderr
    return Path(json.loads((tmp / f"{name}.json").read_text())["log_path"])


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Two real lockstep runs of 4 robot processes: points for 2 s, unicycles for 1 s."""
    tmp = tmp_path_factory.mktemp("ros2logs")
    ps = Procs(tmp)
    try:
        yield {"point": _run(ps, tmp, "uniform_circle.toml", "point", "--duration", "2"),
               "unicycle": _run(ps, tmp, "unicycle_circle.toml", "unicycle", "--duration", "1")}
    finally:
        ps.cleanup()


def _read_bag(bag: Path) -> dict[str, list]:
    """Every message of the bag, per topic, as (bag time, message) decoded with the built-in store."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list] = {}
    with Reader(bag) as reader:
        for conn in reader.connections:
            assert conn.msgtype in store.types
            assert conn.digest == store.hash_rihs01(conn.msgtype)  # the bag names the standard type
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, store.deserialize_cdr(raw, conn.msgtype)))
    return out


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _yaw(q) -> float:
    assert q.x == 0 and q.y == 0 and q.z * q.z + q.w * q.w == pytest.approx(1.0)
    return 2 * math.atan2(q.z, q.w)


def _check_against_log(bag: dict[str, list], run, *, heading: bool) -> None:
    states = run.states
    robots = bag["/zenform/robots"]
    assert len(robots) == len(states) > 50
    assert [t for t, _ in robots] == run.state_log_ns  # bag time = the log time
    yaws = [0.0] * N
    for (_, pa), s in zip(robots, states, strict=True):
        assert pa.header.frame_id == "world" and _ns(pa.header.stamp) == s.t_ns  # stamp = sim time
        assert len(pa.poses) == N
        for i, pose in enumerate(pa.poses):
            assert (pose.position.x, pose.position.y, pose.position.z) == (s.pos[i][0], s.pos[i][1], 0.0)
            if heading:
                yaws[i] = float(s.heading[i])
            elif math.hypot(*s.vel[i]) > 1e-9:
                yaws[i] = math.atan2(s.vel[i][1], s.vel[i][0])
            q = pose.orientation
            assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, math.sin(yaws[i] / 2), math.cos(yaws[i] / 2))
    for i in range(N):
        odom = bag[f"/zenform/robot_{i}/odom"]
        assert len(odom) == len(states)
        for (_, od), s in zip(odom, states, strict=True):
            assert od.header.frame_id == "world" and od.child_frame_id == f"robot_{i}"
            assert _ns(od.header.stamp) == s.t_ns
            assert (od.pose.pose.position.x, od.pose.pose.position.y) == (s.pos[i][0], s.pos[i][1])
            yaw = _yaw(od.pose.pose.orientation)
            if heading:
                assert od.pose.pose.orientation.z == math.sin(s.heading[i] / 2)
            vb = od.twist.twist.linear  # body frame: rotated back into the world it is the state's velocity
            vx, vy = math.cos(yaw) * vb.x - math.sin(yaw) * vb.y, math.sin(yaw) * vb.x + math.cos(yaw) * vb.y
            assert (vx, vy) == (pytest.approx(s.vel[i][0], abs=1e-9), pytest.approx(s.vel[i][1], abs=1e-9))
    target = bag["/zenform/target"]
    assert len(target) == len(states)
    for (_, ps), s in zip(target, states, strict=True):
        assert (ps.pose.position.x, ps.pose.position.y) == (s.target[0], s.target[1])
    applied = logged_commands(run)
    assert applied, "a lockstep log says what its world applied"
    for i in range(N):
        want = [applied[k][i] for k in sorted(applied) if i in applied[k]]
        # a unicycle's (v, ω) as linear.x and angular.z, ROS's differential-drive convention
        got = [(tw.linear.x, tw.angular.z if heading else tw.linear.y) for _, tw in bag[f"/zenform/robot_{i}/cmd_vel"]]
        assert got == want and len(got) >= len(states) - 2
    events = [json.loads(m.data) for _, m in bag["/zenform/events"]]
    assert [(e["t_ns"], e["kind"], e["source"], e["robot"]) for e in events] == \
        [(e.t_ns, str(e.kind), e.source, e.robot) for e in run.events]
    assert "run_start" in {e["kind"] for e in events} and "commands_applied" in {e["kind"] for e in events}
    formation = bag["/zenform/formation"]
    assert len(formation) == len({s.t_ns // 100_000_000 for s in states})
    last = formation[-1][1].markers
    by_ns = {(m.ns, m.id): m for m in last}
    goal_pts = [(p.x, p.y) for p in by_ns[("goals", 0)].points]
    s = next(s for s in reversed(states) if _ns(last[0].header.stamp) == s.t_ns)
    expected = formation_points((s.target[0], s.target[1]), (s.pos[0][0], s.pos[0][1]),
                                [run.goals[i] for i in range(N)])
    assert goal_pts == expected  # the same computation on the same floats
    assert len(by_ns[("formation", 0)].points) == N + 1  # a closed loop
    trail = [(p.x, p.y) for p in by_ns[("trails", 0)].points]
    assert trail[-1] == (s.pos[0][0], s.pos[0][1]) and len(trail) == min(100, len(formation))


@pytest.mark.parametrize("model", ["point", "unicycle"])
def test_export_reads_back_with_the_builtin_typestore(procs, logs, tmp_path, model):
    log = logs[model]
    bag_dir = tmp_path / "bag"
    res = procs.run("export", str(log), "--ros2", str(bag_dir), timeout=120)
    assert res.returncode == 0, res.stderr
    assert (bag_dir / "metadata.yaml").exists() and len(list(bag_dir.glob("*.mcap"))) == 1
    run = load_runs([log], cmds=True)
    assert (run.states[0].heading is not None) == (model == "unicycle")
    bag = _read_bag(bag_dir)
    assert set(bag) == {"/zenform/robots", "/zenform/target", "/zenform/formation", "/zenform/events",
                        *(f"/zenform/robot_{i}/{t}" for i in range(N) for t in ("odom", "cmd_vel"))}
    _check_against_log(bag, run, heading=model == "unicycle")
    assert f"{len(run.states)} ticks of {N} robots" in res.stdout


def test_export_decodes_with_mcap_ros2_support(procs, logs, tmp_path):
    """An independent decoder: mcap-ros2-support reads the bag's MCAP with the schemas it carries."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    log = logs["point"]
    bag_dir = tmp_path / "bag"
    assert procs.run("export", str(log), "--ros2", str(bag_dir), "--prefix", "/swarm_a", timeout=120).returncode == 0
    run = load_runs([log])
    with open(next(bag_dir.glob("*.mcap")), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        decoded = list(reader.iter_decoded_messages(topics=["/swarm_a/robots", "/swarm_a/robot_2/odom"]))
    schemas = {ch.topic: sc.name for sc, ch, _m, _d in decoded}
    assert schemas == {"/swarm_a/robots": "geometry_msgs/msg/PoseArray", "/swarm_a/robot_2/odom": "nav_msgs/msg/Odometry"}
    robots = [d for _s, ch, _m, d in decoded if ch.topic == "/swarm_a/robots"]
    odom = [d for _s, ch, _m, d in decoded if ch.topic == "/swarm_a/robot_2/odom"]
    assert len(robots) == len(odom) == len(run.states)
    for pa, od, s in zip(robots, odom, run.states, strict=True):
        assert [(p.position.x, p.position.y) for p in pa.poses] == [(x, y) for x, y in s.pos]
        assert pa.header.stamp.sec * 10**9 + pa.header.stamp.nanosec == s.t_ns
        assert (od.pose.pose.position.x, od.pose.pose.position.y) == tuple(s.pos[2])


def test_export_of_a_split_recording_is_one_run(procs, tmp_path):
    """A recording split in parts, exported by its name: one message a tick, as one file would give."""
    swarm, endpoint = "r2split" + str(free_port()), f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm]
    stem = tmp_path / "rec" / "run.mcap"
    procs.start("router", "--listen", endpoint, name="router")
    rec = procs.start("record", *common, "-o", str(stem), "--split-size", "40kB", name="rec")
    assert wait_until(lambda: split_path(stem, 0).exists(), 30), "the recorder did not come up"
    time.sleep(0.3)
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), "--robots", str(N), "--duration", "2",
                        *common, "--wait-recorder", name="world")
    robots = [procs.start("robot", "--id", str(i), *common, name=f"robot{i}") for i in range(N)]
    assert world.wait(180) == 0
    for p in robots:
        assert procs.stop(p) == 0
    time.sleep(0.5)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(30) == 0
    assert len(split_files(stem)) >= 3
    bag_dir = tmp_path / "bag"
    bag_dir.mkdir()  # an empty directory is taken
    res = procs.run("export", str(stem), "--ros2", str(bag_dir), timeout=120)
    assert res.returncode == 0, res.stderr
    run = load_runs([stem], cmds=True)
    assert len(run.states) == 201
    _check_against_log(_read_bag(bag_dir), run, heading=False)


def test_export_of_a_resumed_run_is_one_run(procs, tmp_path):
    """A world SIGKILLed mid-run and resumed (`run --restart-world on-failure`): its two logs,
    exported by their directory, are one run in the bag."""
    swarm = "r2res" + str(free_port())
    out = tmp_path / "out"
    run_p = procs.start("run", str(SCENARIOS / "uniform_circle.toml"), "--robots", str(N), "--duration", "6",
                        "--out", str(out), "--summary-json", str(tmp_path / "summary.json"), "--swarm", swarm,
                        "--quiet", "--restart-world", "on-failure", name="run")
    first = out / "uniform-circle.mcap"

    def world_pid() -> int | None:
        for line in processes_matching(swarm):
            pid, _, cmd = line.partition(" ")
            if re.search(r"-m zenform world ", cmd):
                return int(pid)
        return None

    def ticks() -> int:
        try:
            return sum(1 for m in read_messages(first) if m.topic.endswith("/world/state"))
        except Exception:  # the recorder has not written the file's head yet
            return 0

    assert wait_until(lambda: world_pid() is not None and ticks() > 150, 120, 0.2), "the run never got going"
    os.kill(world_pid(), signal.SIGKILL)
    assert run_p.wait(180) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["log_paths"]) == 2 and summary["resumed_at_tick"] > 150
    bag_dir = tmp_path / "bag"
    res = procs.run("export", str(out), "--ros2", str(bag_dir), timeout=120)
    assert res.returncode == 0, res.stderr
    run = load_runs([out], cmds=True)
    assert run.states[-1].tick == 600 and run.seams
    # The resumed world starts with the state the first log ended with; the reader leaves the copy
    # out when the recorder's files show it doubled, and the bag always has each tick once.
    first_of: dict[int, int] = {}
    for i, s in enumerate(run.states):
        first_of.setdefault(s.tick, i)
        assert np.array_equal(s.pos, run.states[first_of[s.tick]].pos)
    keep = sorted(first_of.values())
    run.states, run.state_log_ns = [run.states[i] for i in keep], [run.state_log_ns[i] for i in keep]
    bag = _read_bag(bag_dir)
    _check_against_log(bag, run, heading=False)
    ticks_in_bag = [_ns(pa.header.stamp) // 10_000_000 for _, pa in bag["/zenform/robots"]]
    assert ticks_in_bag == list(range(601))  # each tick once: the resumed world's first state is the last logged one
