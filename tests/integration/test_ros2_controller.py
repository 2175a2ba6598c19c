"""`zenform robot --ros2-controller`: robot slots whose law is a ROS 2 node written against
zenoh-ros2-sdk (an independent rmw_zenoh implementation, tests/integration/ros2_controller.py),
in real lockstep swarms (router, world, recorder, robot processes, the controller process).

- All 4 slots ROS-controlled: the run is the native run of the same scenario, state for state,
  and the log holds the commands the controller computed.
- 2 of 4: a NaN Twist and a 1e13 m/s Twist are rejected and counted by the world, the run goes
  on to its end, and Twists on a natively driven slot's cmd_vel move nothing.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT, SCENARIOS, free_port, wait_until
from tests.integration.test_ros2_bridge import write_msg_files
from zenform.logs.multi import load_runs
from zenform.logs.resim import logged_commands
from zenform.ros2.controller import MSG_DIR

pytest.importorskip("zenoh_ros2_sdk")
pytestmark = pytest.mark.integration
N, DOMAIN, DURATION = 4, 3, "3"
HERE = Path(__file__).resolve().parent
SENSE_HASH = "RIHS01_1b416075b55f94923637b83ef013290b55dd7c92ebf7a977b516e6be9d48290c"


def _msgdir(tmp: Path) -> Path:
    d = tmp / "msgs"
    write_msg_files(d, ["std_msgs/msg/Header", "geometry_msgs/msg/Twist"])
    (d / "zenform_msgs" / "msg").mkdir(parents=True)
    for f in MSG_DIR.glob("*.msg"):  # as shipped: the SDK parses them and computes the hashes itself
        shutil.copy(f, d / "zenform_msgs" / "msg" / f.name)
    return d


def _swarm(procs, tmp: Path, name: str, ros_slots: list[int], faults: tuple[str, ...] = ()):
    """One lockstep run of uniform_circle with N robots, `ros_slots` ROS-controlled: (summary, log,
    what the controller saw, or None)."""
    port = free_port()
    endpoint, swarm = f"tcp/127.0.0.1:{port}", f"r2c{name}{port}"
    common = ["--connect", endpoint, "--swarm", swarm]
    procs.start("router", "--listen", endpoint, name=f"{name}-router")
    log, summary = tmp / f"{name}.mcap", tmp / f"{name}.json"
    rec = procs.start("record", *common, "-o", str(log), name=f"{name}-rec")
    assert wait_until(log.exists, 30)
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), "--robots", str(N), "--duration", DURATION,
                        "--summary-json", str(summary), *common, "--wait-recorder", name=f"{name}-world")
    robots = [procs.start("robot", "--id", str(i), *common, *(["--ros2-controller", "--domain-id", str(DOMAIN)]
                                                               if i in ros_slots else []), name=f"{name}-robot{i}")
              for i in range(N)]
    side = out = None
    if ros_slots:
        out = tmp / f"{name}-ctl.json"
        env = {**os.environ, "GIT_CONFIG_GLOBAL": str(tmp / "gitconfig"), "PYTHONUNBUFFERED": "1"}
        side = subprocess.Popen([sys.executable, str(HERE / "ros2_controller.py"), str(_msgdir(tmp)), str(port),
                                 str(DOMAIN), str(out), ",".join(map(str, ros_slots)), *faults],
                                stdin=subprocess.DEVNULL, stdout=open(tmp / f"{name}-ctl.log", "wb"),
                                stderr=subprocess.STDOUT, start_new_session=True, cwd=ROOT, env=env)
        procs.procs.append(side)  # killed by pid at teardown, pass or fail
    assert world.wait(240) == 0, Path(world.log_file.name).read_text()[-3000:]
    for p in robots:
        assert procs.stop(p) == 0, Path(p.log_file.name).read_text()[-2000:]
    seen = None
    if side is not None:
        side.send_signal(signal.SIGTERM)
        assert side.wait(60) == 0, (tmp / f"{name}-ctl.log").read_text()[-3000:]
        seen = json.loads(out.read_text())
    rec.send_signal(signal.SIGINT)
    assert rec.wait(30) == 0
    return json.loads(summary.read_text()), log, seen, robots


def _robot_log(p) -> str:
    return Path(p.log_file.name).read_text()


def _errors(run, k: int) -> tuple[float, float]:
    """The largest radial (m) and spacing (rad) errors of the log's k-th state."""
    from world.metrics import radial_errors, spacing_errors

    s = run.states[k]
    radii = np.array([run.goals[i].radius_m for i in range(N)])
    gaps = np.array([run.goals[i].gap_next_rad for i in range(N)])
    return (float(np.max(np.abs(radial_errors(s.pos, s.target[:2], radii)))),
            float(np.max(np.abs(spacing_errors(s.pos, s.target[:2], gaps)))))


def test_a_swarm_driven_by_a_ros2_node_is_the_native_run(procs, tmp_path):
    native, native_log, _, _ = _swarm(procs, tmp_path, "native", [])
    ros, ros_log, seen, robots = _swarm(procs, tmp_path, "ros", list(range(N)))
    # zenoh-ros2-sdk computed the type hash from the shipped .msg files: the robots' (rosbags')
    assert seen["sense_hash"] == SENSE_HASH
    assert seen["twist_hash"] == "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
    ticks = ros["ticks"]
    assert ticks == native["ticks"] == 300
    for i in range(N):
        assert seen["received"][str(i)] == seen["published"][str(i)] >= ticks - 1
        assert seen["ticks"][str(i)] == sorted(set(seen["ticks"][str(i)]))  # each tick's Sense once, in order
        assert "ROS 2 controller found" in _robot_log(robots[i]) or "waiting" not in _robot_log(robots[i])
    assert ros["deadline_misses"] == native["deadline_misses"] == 0
    assert ros["rejected_messages"] == native["rejected_messages"] == 0
    # the same law in lockstep: the same run, state for state, and the same commands in the log
    a, b = load_runs([native_log], cmds=True), load_runs([ros_log], cmds=True)
    assert len(a.states) == len(b.states) == ticks + 1
    for sa, sb in zip(a.states, b.states, strict=True):
        assert sa.tick == sb.tick and np.array_equal(sa.pos, sb.pos) and np.array_equal(sa.vel, sb.vel)
    assert logged_commands(a) == logged_commands(b) and len(logged_commands(b)) >= ticks - 1
    for key in ("radial_error_max_m", "spacing_error_max_rad", "order_violations", "min_pair_distance_m"):
        assert ros[key] == native[key], key
    (r0, s0), (r1, s1) = _errors(b, 0), _errors(b, -1)
    assert (r1, s1) == _errors(a, -1) and r1 < 0.25 * r0 and s1 < s0  # it converges, as the native run
    print(f"\nROS 2 controlled: radial {r0:.4g} -> {r1:.4g} m, spacing {s0:.4g} -> {s1:.4g} rad "
          f"(native: {_errors(a, -1)}); summary radial {ros['radial_error_max_m']:.4g} m, "
          f"spacing {ros['spacing_error_max_rad']:.4g} rad")


def test_bad_twists_are_rejected_and_counted_by_the_world(procs, tmp_path):
    # slots 0 and 1 ROS-controlled; 2 and 3 native, and the controller also puts Twists on 3's cmd_vel
    summary, log, seen, robots = _swarm(procs, tmp_path, "bad", [0, 1], ("nan:0:40", "huge:1:80", "junk:3:0"))
    assert summary["ticks"] == 300  # the run went on to its end
    assert summary["rejected_messages"] == 2
    assert summary["deadline_misses"] == 1  # tick 80: robot 1's only answer was refused; the world held its command
    run = load_runs([log], cmds=True)
    rejected = [e for e in run.events if e.kind == "rejected_message" and e.source == "world"]
    assert len(rejected) == 2 and {e.robot for e in rejected} == {0, 1}
    text = " ".join(e.detail for e in rejected)
    assert "not finite" in text and "exceeds" in text, text
    applied = logged_commands(run)
    assert applied[40][0] == pytest.approx(applied[39][0], abs=50) and not math.isnan(applied[40][0][0])
    assert 80 not in applied or 1 not in applied[80]
    assert all(applied[k][3] != (7.0, 7.0) for k in applied if 3 in applied[k])  # robot 3 heard no ROS 2
    assert seen["received"]["0"] >= 299 and seen["received"]["1"] >= 299
    (r0, s0), (r1, s1) = _errors(run, 0), _errors(run, -1)
    assert r1 < 0.25 * r0 and s1 < s0
    print(f"\nbad twists: {summary['rejected_messages']} rejected, {summary['deadline_misses']} deadline miss; "
          f"radial {r0:.4g} -> {r1:.4g} m, spacing {s0:.4g} -> {s1:.4g} rad")
