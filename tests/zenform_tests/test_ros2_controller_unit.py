"""zenform.ros2.controller without processes: zenform_msgs' RIHS01 hashes pinned and recomputed by
rosbags from the shipped .msg files, the files shipped as package data, Sense and Goal as ROS 2
messages, the Twist of each model, and a robot node (on a memory bus and a local Zenoh session)
turning Twists into the Cmd of the latest Sense's tick, bad values passed on for the world to refuse."""

from __future__ import annotations

import dataclasses
import math
import time
from importlib import resources
from pathlib import Path

import pytest

from world.scenario.toml_reader import tomllib

pytest.importorskip("rosbags")

from protocol import Cmd, Goal, Keys, ProtocolError, Sense  # noqa: E402
from protocol.bus import MemoryBus  # noqa: E402
from zenform.ros2 import controller as ctl  # noqa: E402
from zenform.ros2.mapping import CMD_VEL, command_of_twist, twist_fields  # noqa: E402
from zenform.ros2.wire import data_key  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SENSE_HASH = "RIHS01_1b416075b55f94923637b83ef013290b55dd7c92ebf7a977b516e6be9d48290c"
GOAL_HASH = "RIHS01_817a73f302ab583c5325adfa126b6751e5a8ca538b4623c01994d99c1230dbe8"
KEYS = Keys("unit")


def test_the_hashes_are_what_rosbags_computes_from_the_shipped_files():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)  # a fresh store: the files as they are on disk
    for name in ("Goal", "Sense"):
        path = resources.files("zenform.ros2") / "msg" / f"{name}.msg"
        store.register(get_types_from_msg(path.read_text(), f"zenform_msgs/msg/{name}"))
    assert store.hash_rihs01("zenform_msgs/msg/Sense") == ctl.type_hash(ctl.SENSE) == SENSE_HASH
    assert store.hash_rihs01("zenform_msgs/msg/Goal") == ctl.type_hash(ctl.GOAL) == GOAL_HASH


def test_the_msg_files_are_package_data():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert data["zenform.ros2"] == ["msg/*.msg"]
    assert sorted(p.name for p in ctl.MSG_DIR.glob("*.msg")) == ["Goal.msg", "Sense.msg"]


GOAL = Goal(3, 0, 100.0, 0.7, 0.8, k_r=2.0, feedforward="none", model="unicycle", offset_m=1.0,
            model_max_speed_mps=40.0, max_turn_rate_rad_s=1.5)


def test_a_sense_as_a_ros2_message_and_back():
    sense = Sense(12, 3_120_000_000, (-1.0, 2.0, 0.5, -0.5), None, (3.0, 4.0, 0.0, 1e-300), (0.25, 0.0),
                  heading=-2.5)
    raw = ctl.serialize(ctl.sense_message(sense, GOAL), ctl.SENSE)
    msg = ctl.typestore().deserialize_cdr(raw, ctl.SENSE)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id, msg.tick) == (3, 120_000_000, "world", 12)
    assert tuple(msg.target) == sense.target and tuple(msg.prev) == sense.prev and tuple(msg.target_vel) == (0.25, 0.0)
    assert not msg.has_next and msg.has_prev and msg.has_target_vel and msg.has_heading and not msg.has_vel
    assert msg.heading == -2.5
    g = msg.goal
    assert (g.seq, g.model, g.feedforward, g.k_r, g.gap_prev_rad, g.max_turn_rate_rad_s) == (3, "unicycle", "none", 2.0, 0.8, 1.5)


@pytest.mark.parametrize("model", ["point", "unicycle", "double_integrator"])
def test_a_twist_carries_the_models_input(model):
    lx, ly, wz = twist_fields(model, (1.5, -0.25))
    assert command_of_twist(model, lx, ly, wz) == (1.5, -0.25)
    assert (lx, ly, wz) == ((1.5, 0.0, -0.25) if model == "unicycle" else (1.5, -0.25, 0.0))


class _Side:
    """A real RosSide on a Zenoh session of its own (no scouting, no links: nothing else hears it)."""

    def __init__(self):
        import zenoh

        cfg = zenoh.Config()
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("listen/endpoints", "[]")
        cfg.insert_json5("timestamping/enabled", "true")
        self.session = zenoh.open(cfg)
        self.ros = ctl.RosSide(self.session, 2, domain_id=5, prefix="/lab")
        self.senses: list = []
        key = data_key(5, "/lab/robot_2/sense", ctl.SENSE, ctl.type_hash(ctl.SENSE))
        self.sub = self.session.declare_subscriber(
            key, lambda s: self.senses.append(ctl.typestore().deserialize_cdr(s.payload.to_bytes(), ctl.SENSE)))
        self.cmd_vel = data_key(5, "/lab/robot_2/cmd_vel", CMD_VEL, ctl.type_hash(CMD_VEL))

    def twist(self, x: float, y: float, wz: float = 0.0) -> None:
        t = ctl.typestore().types
        v = t["geometry_msgs/msg/Vector3"]
        self.session.put(self.cmd_vel, ctl.serialize(t[CMD_VEL](linear=v(x=x, y=y, z=0.0), angular=v(x=0.0, y=0.0, z=wz)),
                                                     CMD_VEL))

    def close(self):
        self.sub.undeclare()
        self.ros.close()
        self.session.close()


def _until(cond, timeout=5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and not cond():
        time.sleep(0.01)
    return cond()


def test_a_twist_becomes_the_cmd_of_the_latest_senses_tick_and_bad_values_go_on_to_the_world():
    bus, side = MemoryBus(), _Side()
    try:
        bus.serve(KEYS.all_goals, lambda key, params: dataclasses.replace(GOAL, holder="2.7").encode()
                  if key == KEYS.goal(2) else None)
        cmds: list[bytes] = []
        bus.subscribe(KEYS.cmd(2), lambda k, p: cmds.append(p))
        node = ctl.RosControlledNode(side.ros, bus, KEYS, 2)
        side.twist(1.0, 2.0)  # before any Sense: nothing to answer
        assert _until(lambda: node.twists_before_sense == 1) and cmds == []
        assert node.fetch_goal()
        bus.put(KEYS.sense(2), Sense(5, 50_000_000, (1.0, 0.0, 0.0, 0.0), heading=0.5).encode())
        assert _until(lambda: len(side.senses) == 1) and side.senses[0].tick == 5 and side.senses[0].goal.seq == 3
        side.twist(3.0, 99.0, -0.5)  # a unicycle's (v, ω): linear.x, angular.z
        side.twist(math.nan, 0.0)
        side.twist(1e13, 0.0)
        side.session.put(side.cmd_vel, b"\x00\x01 not CDR")
        assert _until(lambda: len(cmds) == 3 and node.events.rejected == 1)
        first = Cmd.decode(cmds[0])
        assert (first.tick, first.t_ns, first.u, first.inc) == (5, 50_000_000, (3.0, -0.5), "2.7")
        for bad, why in ((cmds[1], "not finite"), (cmds[2], "exceeds")):  # as the world decodes them: refused
            with pytest.raises(ProtocolError, match=why):
                Cmd.decode(bad)
        bus.put(KEYS.sense(2), Sense(6, 60_000_000, (1.0, 0.0, 0.0, 0.0), heading=0.5).encode())
        assert _until(lambda: len(side.senses) == 2)
        side.twist(4.0, 0.0, 0.25)
        assert _until(lambda: len(cmds) == 4) and Cmd.decode(cmds[3]).tick == 6
        assert node.twists_received == 5 and node.cmds_published == 4
    finally:
        side.close()


def test_the_robot_waits_for_its_controller():
    from zenform.ros2.wire import PUBLISHER, SUBSCRIPTION, Node, Qos

    side = _Side()
    try:
        assert not side.ros.controller_present()  # no one subscribes to its sense, nor publishes on cmd_vel
        law = Node(5, "ab" * 16, 4, "law")
        live = side.session.liveliness()
        sub = live.declare_token(law.endpoint_token(5, SUBSCRIPTION, "/lab/robot_2/sense", ctl.SENSE,
                                                    ctl.type_hash(ctl.SENSE), Qos()))
        assert not side.ros.controller_present()  # a subscriber, no publisher yet
        wrong = live.declare_token(law.endpoint_token(6, PUBLISHER, "/lab/robot_3/cmd_vel", CMD_VEL,
                                                      ctl.type_hash(CMD_VEL), Qos()))
        assert not side.ros.controller_present()  # another slot's cmd_vel
        pub = live.declare_token(law.endpoint_token(7, PUBLISHER, "/lab/robot_2/cmd_vel", CMD_VEL,
                                                    ctl.type_hash(CMD_VEL), Qos(depth=7)))
        assert side.ros.controller_present()
        for token in (sub, wrong, pub):
            token.undeclare()
    finally:
        side.close()


def test_an_endpoint_token_parses_and_a_node_token_does_not():
    from zenform.ros2.wire import SUBSCRIPTION, Endpoint, Node, Qos, parse_endpoint_token

    node = Node(5, "ab" * 16, 0, "zenform_robot_2")
    token = node.endpoint_token(3, SUBSCRIPTION, "/lab/robot_2/cmd_vel", CMD_VEL, ctl.type_hash(CMD_VEL), Qos())
    assert parse_endpoint_token(token) == Endpoint(5, "ab" * 16, "MS", "zenform_robot_2", "%lab%robot_2%cmd_vel",
                                                   "geometry_msgs::msg::dds_::Twist_")
    for other in (node.token(), "@ros2_lv/x/" + token.split("/", 2)[2], "unit/robot/2/cmd", token + "/extra"):
        assert parse_endpoint_token(other) is None, other


def test_the_bridge_leaves_a_controlled_slots_cmd_vel_to_its_controller_while_it_is_there():
    from zenform.ros2.bridge import Bridge
    from zenform.ros2.mapping import Out, typestore
    from zenform.ros2.wire import SUBSCRIPTION, Node, Qos

    side = _Side()  # robot 2's ROS 2 node, domain 5, prefix /lab: its cmd_vel subscription declared
    t = typestore().types
    v = t["geometry_msgs/msg/Vector3"]
    twist = t[CMD_VEL](linear=v(x=1.0, y=0.0, z=0.0), angular=v(x=0.0, y=0.0, z=0.0))
    bridges = [Bridge(side.session, domain_id=5, prefix="/lab"), Bridge(side.session, domain_id=5, node="other"),
               Bridge(side.session, domain_id=6, node="other_domain", prefix="/lab")]
    try:
        bridge, other_prefix, other_domain = bridges
        for b in bridges:
            b.watch_controllers()  # robot 2's token is there already: found by the query
        bridge.put(Out("/lab/robot_1/cmd_vel", CMD_VEL, twist, 0))  # a native slot: published
        bridge.put(Out("/lab/robot_2/cmd_vel", CMD_VEL, twist, 0))  # the controller's topic: withheld
        assert bridge.published == {"/lab/robot_1/cmd_vel": 1} and bridge.withheld == {2: 1}
        assert other_prefix.controlled_slot(next(iter(bridge.controlled[2]))) is None  # another prefix's slot
        assert not any(other_domain.controlled.values())
        # someone echoing robot 3's cmd_vel subscribes to it too: not its robot, nothing withheld
        bridge.on_token(Node(5, "cd" * 16, 0, "echo").endpoint_token(
            1, SUBSCRIPTION, "/lab/robot_3/cmd_vel", CMD_VEL, ctl.type_hash(CMD_VEL), Qos()), True)
        bridge.put(Out("/lab/robot_3/cmd_vel", CMD_VEL, twist, 0))
        assert bridge.published["/lab/robot_3/cmd_vel"] == 1
        side.ros.close()  # the controlled robot goes: its slot's applied commands are published again
        assert _until(lambda: not bridge.controlled[2])
        gone = next(iter(bridge._gone))
        bridge.on_token(gone, True, queried=True)  # a query's late reply: a token already gone stays gone
        assert not bridge.controlled[2]
        bridge.put(Out("/lab/robot_2/cmd_vel", CMD_VEL, twist, 0))
        assert bridge.published["/lab/robot_2/cmd_vel"] == 1 and bridge.withheld == {2: 1}
        again = ctl.RosSide(side.session, 2, domain_id=5, prefix="/lab")  # and comes back
        assert _until(lambda: bool(bridge.controlled[2]))
        assert "/lab/robot_2/cmd_vel" not in bridge._pubs  # the bridge's publisher there withdrawn
        bridge.put(Out("/lab/robot_2/cmd_vel", CMD_VEL, twist, 0))
        assert bridge.withheld == {2: 2}
        again.close()
    finally:
        for b in bridges:
            b.close()
        side.close()


def test_ros2_options_without_the_controller_flag_are_refused(capsys):
    from tests.zenform_tests.test_ros2 import _one_line_exit_2

    assert "only with --ros2-controller" in _one_line_exit_2(capsys, ["robot", "--id", "1", "--domain-id", "3"])
    assert "secure mode" in _one_line_exit_2(capsys, ["robot", "--id", "1", "--ros2-controller", "--secure", "x"])
    assert "ROS 2 topic namespace" in _one_line_exit_2(capsys, ["robot", "--id", "1", "--ros2-controller",
                                                                "--prefix", "/a-b"])
