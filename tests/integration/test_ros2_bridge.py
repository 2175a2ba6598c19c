"""`zenform ros2`: a real swarm's topics seen by zenoh-ros2-sdk, an independent pure-Python
implementation of rmw_zenoh, as a ROS 2 node: its subscriber decodes /zenform/robots (each
message the world state of the same tick in the log), its discovery lists every topic with
its type and QoS, and a late transient-local subscriber gets the last formation."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT, SCENARIOS, free_port, wait_until
from zenform.logs.multi import load_runs

pytest.importorskip("zenoh_ros2_sdk")
pytestmark = pytest.mark.integration
N, DOMAIN, COUNT = 4, 7, 40
HERE = Path(__file__).resolve().parent


def write_msg_files(root: Path, msgtypes: list[str]) -> None:
    """The .msg file of each type and of every type it uses, from rosbags' Jazzy store."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for msgtype in msgtypes:
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
        parts = text.split("=" * 80 + "\nMSG: ")
        own = [(msgtype, parts[0])] + [(p.split("\n", 1)[0], p.split("\n", 1)[1]) for p in parts[1:]]
        for name, body in own:
            pkg, _, typ = name.rpartition("/")
            pkg = pkg.split("/")[0]
            path = root / pkg / "msg" / f"{typ}.msg"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body)


def test_a_ros2_node_sees_the_swarm(procs, tmp_path):
    port = free_port()
    endpoint, swarm = f"tcp/127.0.0.1:{port}", "r2live" + str(port)
    common = ["--connect", endpoint, "--swarm", swarm]
    msgdir = tmp_path / "msgs"
    write_msg_files(msgdir, ["geometry_msgs/msg/PoseArray", "visualization_msgs/msg/MarkerArray"])
    procs.start("router", "--listen", endpoint, name="router")
    bridge = procs.start("ros2", *common, "--domain-id", str(DOMAIN), name="bridge")
    assert wait_until(lambda: b"as ROS 2 topics" in Path(bridge.log_file.name).read_bytes(), 60), \
        Path(bridge.log_file.name).read_text()
    out = tmp_path / "side.json"
    env = {**os.environ, "GIT_CONFIG_GLOBAL": str(tmp_path / "gitconfig"), "PYTHONUNBUFFERED": "1"}
    side = subprocess.Popen([sys.executable, str(HERE / "ros2_side.py"), str(msgdir), str(port), str(DOMAIN),
                             str(out), str(COUNT)], stdin=subprocess.DEVNULL, stdout=open(tmp_path / "side.log", "wb"),
                            stderr=subprocess.STDOUT, start_new_session=True, cwd=ROOT, env=env)
    procs.procs.append(side)  # killed by pid at teardown, pass or fail
    assert wait_until(lambda: out.with_suffix(".ready").exists(), 60), (tmp_path / "side.log").read_text()
    time.sleep(0.5)  # the subscriptions reach the router
    log = tmp_path / "run.mcap"
    rec = procs.start("record", *common, "-o", str(log), name="rec")
    assert wait_until(log.exists, 30)
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), "--robots", str(N), "--duration", "2",
                        *common, "--wait-recorder", name="world")
    robots = [procs.start("robot", "--id", str(i), *common, name=f"robot{i}") for i in range(N)]
    assert world.wait(180) == 0
    for p in robots:
        assert procs.stop(p) == 0
    out.with_suffix(".late").write_text("the world has ended")
    assert side.wait(120) == 0, (tmp_path / "side.log").read_text()
    time.sleep(0.3)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(30) == 0
    bridge.send_signal(signal.SIGINT)
    assert bridge.wait(30) == 0
    assert "published" in Path(bridge.log_file.name).read_text()

    seen = json.loads(out.read_text())
    assert seen["received"] and len(seen["robots"]) >= COUNT
    # the SDK computed the type hash itself, from the .msg files: the one the bridge puts in its key
    assert seen["type_hash"] == "RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0"
    states = {s.t_ns: s for s in load_runs([log]).states}
    for msg in seen["robots"]:
        s = states[msg["sec"] * 1_000_000_000 + msg["nanosec"]]  # the header stamp is the sim time of a logged state
        assert msg["frame"] == "world" and len(msg["poses"]) == N
        for (x, y, z, qz, qw), (lx, ly) in zip(msg["poses"], s.pos, strict=True):
            assert (x, y, z) == (lx, ly, 0.0) and qz * qz + qw * qw == pytest.approx(1.0)
    raw = seen["raw"]
    assert len(raw) >= COUNT
    assert {r["attachment_len"] for r in raw} == {33}
    assert [r["seq"] for r in raw] == list(range(1, len(raw) + 1))  # one publisher, from 1, none lost
    assert len({r["gid"] for r in raw}) == 1 and len(raw[0]["gid"]) == 32
    assert all(abs(r["ts"] / 1e9 - time.time()) < 3600 for r in raw)  # a wall-clock source timestamp
    assert {r["encoding"] for r in raw} == {"application/cdr"}
    assert {r["key"] for r in raw} == {f"{DOMAIN}/zenform/robots/geometry_msgs::msg::dds_::PoseArray_/{seen['type_hash']}"}
    topics = {name: types for name, types in seen["topics"]}
    want = {"/zenform/robots": ["geometry_msgs/msg/PoseArray"], "/zenform/target": ["geometry_msgs/msg/PoseStamped"],
            "/zenform/formation": ["visualization_msgs/msg/MarkerArray"], "/zenform/events": ["std_msgs/msg/String"],
            **{f"/zenform/robot_{i}/odom": ["nav_msgs/msg/Odometry"] for i in range(N)},
            **{f"/zenform/robot_{i}/cmd_vel": ["geometry_msgs/msg/Twist"] for i in range(N)}}
    assert {t: topics.get(t) for t in want} == want
    assert seen["formation_publishers"] == [{"node": "zenform_bridge", "qos": ":1:,1:,:,:,,",
                                             "type_hash": "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf"}]
    assert seen["late_formation"] == [N + 2]  # the last one: the formation, the goals, 4 trails
    assert not math.isnan(seen["robots"][-1]["poses"][0][0])
