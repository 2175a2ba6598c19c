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
import re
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
from zenform.ros2.wire import gid_of, parse_attachment, parse_endpoint_token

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


class Observer:
    """What a ROS 2 network of the domain carries, seen in this process over raw Zenoh: every
    liveliness token (as it comes and goes) and every sample (key, GID of its attachment, bytes)."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        from protocol import open_session, zenoh_config

        self.session = open_session(zenoh_config(mode="client", connect=[endpoint]))
        self.tokens: list[tuple[str, bool]] = []
        self.samples: list[tuple[str, str, bytes]] = []
        self._subs = [
            self.session.liveliness().declare_subscriber(
                f"@ros2_lv/{DOMAIN}/**", lambda s: self.tokens.append((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
                history=True),
            self.session.declare_subscriber(f"{DOMAIN}/**", lambda s: self.samples.append(
                (str(s.key_expr), parse_attachment(s.attachment.to_bytes())[2].hex(), s.payload.to_bytes())))]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


def _swarm(procs, tmp: Path, name: str, ros_slots: list[int], faults: tuple[str, ...] = (),
           bridge: str | None = None, realtime: bool = False):
    """One run of uniform_circle with N robots (lockstep, or `realtime`), `ros_slots`
    ROS-controlled: (summary, log, what the controller saw or None, the robot processes, and with
    `bridge` its process and an Observer's records). `bridge="first"`: `zenform ros2` on the same
    domain and prefix starts before the robots; `"late"`: after the controlled robots found their
    controller (their tokens exist already), before the world."""
    port = free_port()
    endpoint, swarm = f"tcp/127.0.0.1:{port}", f"r2c{name}{port}"
    common = ["--connect", endpoint, "--swarm", swarm]
    procs.start("router", "--listen", endpoint, name=f"{name}-router")
    scenario = SCENARIOS / "uniform_circle.toml"
    if realtime:
        text = scenario.read_text().replace('mode = "lockstep"', 'mode = "realtime"')
        assert 'mode = "realtime"' in text
        scenario = tmp / f"{name}-realtime.toml"
        scenario.write_text(text)
    observer = bridge_proc = None
    if bridge:
        observer = Observer(endpoint)

    def start_bridge():
        p = procs.start("ros2", *common, "--domain-id", str(DOMAIN), name=f"{name}-bridge")
        assert wait_until(lambda: b"as ROS 2 topics" in Path(p.log_file.name).read_bytes(), 60), _robot_log(p)
        return p

    if bridge == "first":
        bridge_proc = start_bridge()
    log, summary = tmp / f"{name}.mcap", tmp / f"{name}.json"

    def start_world():
        return procs.start("world", str(scenario), "--robots", str(N), "--duration", DURATION,
                           "--summary-json", str(summary), *common, "--wait-recorder", name=f"{name}-world")

    rec = procs.start("record", *common, "-o", str(log), name=f"{name}-rec")
    assert wait_until(log.exists, 30)
    world = start_world() if bridge != "late" else None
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
    if bridge == "late":
        assert observer is not None
        for i in ros_slots:  # the robot's cmd_vel subscription exists before the bridge does
            assert wait_until(lambda i=i: _robot_token(observer, i), 120), _robot_log(robots[i])
        bridge_proc = start_bridge()
        world = start_world()
    assert world is not None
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
    if bridge_proc is not None:
        bridge_proc.send_signal(signal.SIGINT)
        assert bridge_proc.wait(30) == 0, _robot_log(bridge_proc)
        assert observer is not None
        observer.close()
        return json.loads(summary.read_text()), log, seen, robots, (bridge_proc, observer)
    return json.loads(summary.read_text()), log, seen, robots


def _endpoints(observer: Observer, node: str, kind: str) -> list[tuple[str, str]]:
    """(topic, token) of every endpoint of `kind` node `node` declared, as the observer saw them come."""
    eps = ((parse_endpoint_token(k), k) for k, alive in list(observer.tokens) if alive)
    return [(ep.topic.replace("%", "/"), k) for ep, k in eps if ep and ep.node == node and ep.kind == kind]


def _robot_token(observer: Observer, i: int) -> bool:
    """The observer has seen robot i's ROS 2 node subscribe to its cmd_vel."""
    return f"/zenform/robot_{i}/cmd_vel" in {t for t, _ in _endpoints(observer, f"zenform_robot_{i}", "MS")}


_NATIVE: dict[str, tuple] = {}


def _native(procs, tmp: Path) -> tuple:
    """The all-native lockstep run (once a module): (summary, log)."""
    if "run" not in _NATIVE:
        summary, log, _, _ = _swarm(procs, tmp, "native", [])
        _NATIVE["run"] = (summary, log)
    return _NATIVE["run"]


def _robot_log(p) -> str:
    return Path(p.log_file.name).read_text()


def _errors(run, k: int) -> tuple[float, float]:
    """The largest radial (m) and spacing (rad) errors of the log's k-th state."""
    from world.model.metrics import radial_errors, spacing_errors

    s = run.states[k]
    radii = np.array([run.goals[i].radius_m for i in range(N)])
    gaps = np.array([run.goals[i].gap_next_rad for i in range(N)])
    return (float(np.max(np.abs(radial_errors(s.pos, s.target[:2], radii)))),
            float(np.max(np.abs(spacing_errors(s.pos, s.target[:2], gaps)))))


def test_a_swarm_driven_by_a_ros2_node_is_the_native_run(procs, tmp_path):
    native, native_log = _native(procs, tmp_path)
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


def _twists(observer: Observer, topic: str, gids: set[str]) -> list[tuple[float, float, float]]:
    """(linear.x, linear.y, angular.z) of every Twist on `topic` from a publisher of `gids`, in order."""
    from zenform.ros2.mapping import CMD_VEL, typestore

    key = f"{DOMAIN}{topic}/geometry_msgs::msg::dds_::Twist_/"
    out = []
    for k, gid, raw in list(observer.samples):
        if k.startswith(key) and gid in gids:
            t = typestore().deserialize_cdr(raw, CMD_VEL)
            out.append((t.linear.x, t.linear.y, t.angular.z))
    return out


def _bridge_checks(observer: Observer, bridge, robots, seen, ros_slots: list[int], applied=None) -> dict[int, int]:
    """The bridge on the controlled robots' domain and prefix: it published every topic but the
    controlled slots' cmd_vel (native slots' cmd_vel: with `applied`, exactly the applied commands),
    and each controlled robot took exactly its controller's Twists. Returns how many each took."""
    pubs = _endpoints(observer, "zenform_bridge", "MP")
    topics = {t for t, _ in pubs}
    want = {"/zenform/robots", "/zenform/target", "/zenform/formation", "/zenform/events",
            *(f"/zenform/robot_{i}/odom" for i in range(N)),
            *(f"/zenform/robot_{i}/cmd_vel" for i in range(N) if i not in ros_slots)}
    assert topics == want, sorted(topics ^ want)  # no bridge publisher on a controlled slot's cmd_vel, ever
    gids = {gid_of(k).hex() for _, k in pubs}
    text = _robot_log(bridge)
    took: dict[int, int] = {}
    for i in range(N):
        mine = _twists(observer, f"/zenform/robot_{i}/cmd_vel", gids)
        if i in ros_slots:
            assert mine == [], i  # not one applied command on the controller's topic
            assert f"robot {i}: /zenform/robot_{i}/cmd_vel left to its ROS 2 controller" in text, text
            m = re.search(rf"robot {i}: (\d+) Twists received, (\d+) commands sent", _robot_log(robots[i]))
            assert m, _robot_log(robots[i])
            took[i] = int(m.group(1))
            assert took[i] == seen["published"][str(i)] == int(m.group(2)), (i, m.group(0), seen["published"])
            assert re.search(rf"\d+ applied commands of robot {i} withheld", text), text
        elif applied is None:  # realtime: the first command of each tick the world took
            assert len(mine) >= 200, (i, len(mine))
        else:  # a native slot's cmd_vel: its applied commands, tick by tick
            want_u = [applied[k][i] for k in sorted(applied) if i in applied[k]]
            assert [(x, y) for x, y, _ in mine] == [tuple(u) for u in want_u] and len(mine) >= 290, i
    for topic in ("robots", "target", "formation", "events", "robot_0/odom"):
        key = f"{DOMAIN}/zenform/{topic}/"
        assert any(k.startswith(key) and g in gids for k, g, _ in observer.samples), topic
    return took


def test_the_bridge_leaves_a_controlled_slots_cmd_vel_to_its_controller(procs, tmp_path):
    # slots 0 and 2 ROS-controlled, 1 and 3 native; `zenform ros2` on the same domain and prefix,
    # started before the robots (it learns of each controlled robot as its tokens come)
    native, native_log = _native(procs, tmp_path)
    ros, ros_log, seen, robots, (bridge, observer) = _swarm(procs, tmp_path, "mixed", [0, 2], bridge="first")
    assert ros["ticks"] == native["ticks"] == 300
    assert ros["deadline_misses"] == ros["rejected_messages"] == 0
    a, b = load_runs([native_log], cmds=True), load_runs([ros_log], cmds=True)
    assert len(a.states) == len(b.states) == 301
    for sa, sb in zip(a.states, b.states, strict=True):  # the native run, state for state
        assert sa.tick == sb.tick and np.array_equal(sa.pos, sb.pos) and np.array_equal(sa.vel, sb.vel)
    applied = logged_commands(b)
    assert logged_commands(a) == applied
    took = _bridge_checks(observer, bridge, robots, seen, [0, 2], applied)
    print(f"\nbridge + ROS 2 controller on one domain: Twists taken {took}, controller published "
          f"{seen['published']}; {len(observer.samples)} samples seen on domain {DOMAIN}")


def test_a_ros2_controlled_robot_in_realtime_with_the_bridge(procs, tmp_path):
    # realtime: slot 1 ROS-controlled; the bridge starts after that robot's tokens exist (it
    # queries them), before the world
    summary, log, seen, robots, (bridge, observer) = _swarm(procs, tmp_path, "rt", [1], bridge="late",
                                                            realtime=True)
    assert summary["ticks"] == 300 and summary["rejected_messages"] == 0
    run = load_runs([log], cmds=True)
    (r0, s0), (r1, s1) = _errors(run, 0), _errors(run, -1)
    assert r1 < 0.25 * r0 and s1 < s0  # it converges, within the lockstep runs' bounds
    assert len(run.cmds[1]) >= 200  # the controller's commands, through robot 1, in the log
    took = _bridge_checks(observer, bridge, robots, seen, [1])
    print(f"\nrealtime, robot 1 ROS-controlled: radial {r0:.4g} -> {r1:.4g} m, spacing {s0:.4g} -> {s1:.4g} rad, "
          f"{summary['deadline_misses']} deadline misses, {took} Twists taken")
