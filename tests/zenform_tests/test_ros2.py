"""zenform.ros2 without processes: RIHS01 hashes against the ones ROS 2 Jazzy ships, rmw_zenoh's keys,
tokens, QoS and attachment against published examples and zenoh-ros2-sdk's own encoders, the
conversions' edge cases, and `zenform export --ros2`'s one-line refusals."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from mcap.writer import Writer

pytest.importorskip("rosbags")

from protocol import Cmd, Event, Keys, WorldState  # noqa: E402
from zenform.cli import main  # noqa: E402
from zenform.ros2 import mapping, wire  # noqa: E402

# RIHS01 hashes of ROS 2 Jazzy's own type descriptions (/opt/ros/jazzy/share/<pkg>/msg/<Type>.json),
# as rmw_zenoh puts them in its keys, copied from published projects that use them on the wire.
JAZZY_HASHES = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "std_msgs/msg/Bool": "RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9",
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/Wrench": "RIHS01_018e8519d57c16adbe97c9fe1460ef21fec7e31bc541de3d653a35895677ce52",
    "sensor_msgs/msg/Imu": "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b",
    "sensor_msgs/msg/Joy": "RIHS01_0d356c79cad3401e35ffeb75a96a96e08be3ef896b8b83841d73e890989372c5",
}
# rmw_zenoh's talker/listener example tokens (its documentation)
LISTENER_NODE = "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
TALKER_PUB = ("@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
              "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")


@pytest.mark.parametrize("msgtype", sorted(JAZZY_HASHES))
def test_type_hashes_are_jazzys(msgtype):
    assert mapping.type_hash(msgtype) == JAZZY_HASHES[msgtype]


def test_every_topic_type_is_a_standard_one_with_a_hash():
    store = mapping.typestore()
    for msgtype in mapping.MSGTYPES:
        assert msgtype in store.types
        assert mapping.type_hash(msgtype).startswith("RIHS01_") and len(mapping.type_hash(msgtype)) == 71


def test_keys_and_tokens_match_rmw_zenohs_examples():
    twist = JAZZY_HASHES["geometry_msgs/msg/Twist"]
    assert wire.data_key(0, "/cmd_vel", "geometry_msgs/msg/Twist", twist) == \
        f"0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{twist}"
    assert wire.Node(0, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener").token() == LISTENER_NODE
    talker = wire.Node(0, "8b20917502ee955ac4476e0266340d5c", 0, "talker")
    assert talker.endpoint_token(10, wire.PUBLISHER, "/chatter", "std_msgs/msg/String",
                                 JAZZY_HASHES["std_msgs/msg/String"], wire.Qos(depth=7)) == TALKER_PUB
    assert wire.mangle("/zenform/robot_3/odom") == "%zenform%robot_3%odom" and wire.mangle("/") == "%"


def test_qos_and_attachment_agree_with_zenoh_ros2_sdk():
    sdk_qos = pytest.importorskip("zenoh_ros2_sdk.qos")
    from zenoh_ros2_sdk.attachment import Attachment

    # rmw_zenoh_cpp leaves the default depth (10) out, as foxglove_bridge's tokens show; the SDK writes
    # it, and reads either as the default profile
    assert wire.Qos().encode() == "::,:,:,:,,"
    assert sdk_qos.QosProfile.decode(wire.Qos().encode()) == sdk_qos.QosProfile()
    for ours, theirs in [
        (wire.Qos(transient_local=True, depth=1),
         sdk_qos.QosProfile(durability=sdk_qos.QosDurability.TRANSIENT_LOCAL, history_depth=1)),
        (wire.Qos(reliable=False, depth=5),
         sdk_qos.QosProfile(reliability=sdk_qos.QosReliability.BEST_EFFORT, history_depth=5))]:
        assert ours.encode() == theirs.encode()
    gid = wire.gid_of(TALKER_PUB)
    att = wire.attachment(42, 1_798_000_000_123_456_789, gid)
    assert len(att) == 33 and att[16] == 16
    assert att == Attachment(42, 1_798_000_000_123_456_789, gid).to_bytes()
    assert wire.parse_attachment(att) == (42, 1_798_000_000_123_456_789, gid)
    with pytest.raises(ValueError):
        wire.parse_attachment(att[:20])


def _state(tick, vel, heading=None):
    n = len(vel)
    return WorldState(tick=tick, t_ns=tick * 10_000_000, pos=np.arange(2.0 * n).reshape(n, 2),
                      vel=np.array(vel, float), alive=np.ones(n, bool), target=(0.0, 0.0, 0.0, 0.0),
                      heading=None if heading is None else np.array(heading, float))


def test_a_point_keeps_its_heading_while_it_stands_still():
    keys, conv = Keys("t"), mapping.Converter()
    yaws = []
    for tick, vel in enumerate([[(0.0, 0.0)], [(0.0, 2.0)], [(0.0, 0.0)], [(-1.0, 0.0)]]):
        outs = conv.add(keys.world_state, _state(tick, vel).encode(), 1000 + tick)
        odom = next(o.msg for o in outs if o.msgtype == mapping.ODOM)
        q = odom.pose.pose.orientation
        yaws.append(2 * math.atan2(q.z, q.w))
        assert odom.twist.twist.linear.y == pytest.approx(0.0, abs=1e-12)  # body frame: all of it is forward
    assert yaws == pytest.approx([0.0, math.pi / 2, math.pi / 2, math.pi])
    assert [o.topic for o in outs][:1] == ["/zenform/robots"]


def test_a_unicycle_heading_is_its_own_and_stamps_can_be_log_times():
    keys, conv = Keys("t"), mapping.Converter(mapping.Topics("/a/b"), stamp="log")
    outs = conv.add(keys.world_state, _state(3, [(1.0, 0.0)], heading=[2.5]).encode(), 77_000_000_123)
    pa = outs[0].msg
    assert outs[0].topic == "/a/b/robots" and pa.header.stamp.sec == 77 and pa.header.stamp.nanosec == 123
    assert 2 * math.atan2(pa.poses[0].orientation.z, pa.poses[0].orientation.w) == pytest.approx(2.5)


def test_live_commands_are_the_holders_first_of_each_tick_and_bad_bytes_are_counted():
    keys, conv = Keys("t"), mapping.Converter()
    ready = Event(t_ns=1, kind="robot_ready", source="world", robot=2, data={"inc": "2.1"})
    assert [o.topic for o in conv.add(keys.events, ready.encode(), 5)] == ["/zenform/events"]
    send = [Cmd(7, 1, (1.0, 2.0), "2.0"), Cmd(7, 1, (3.0, 4.0), "2.1"), Cmd(7, 1, (5.0, 6.0), "2.1"),
            Cmd(8, 1, (7.0, 8.0), "2.1")]
    got = [o.msg.linear for c in send for o in conv.add(keys.cmd(2), c.encode(), 9)]
    assert [(v.x, v.y) for v in got] == [(3.0, 4.0), (7.0, 8.0)]
    assert conv.add(keys.world_state, b"\x00garbage", 1) == [] and conv.skipped == 1
    assert conv.add(keys.sense(1), b"anything", 1) == []  # not a topic of ours


def _other_tools_mcap(path) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone-else")
        cid = w.register_channel("/imu", "json", w.register_schema("Imu", "jsonschema", b"{}"))
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()


def _one_line_exit_2(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exc:
        code = main(argv)
        raise SystemExit(code)
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err


def test_export_refuses_bad_input_in_one_line(tmp_path, capsys):
    text, other = tmp_path / "text.mcap", tmp_path / "other.mcap"
    text.write_text("not MCAP\n")
    _other_tools_mcap(other)
    assert "not an MCAP file" in _one_line_exit_2(capsys, ["export", str(text), "--ros2", str(tmp_path / "b1")])
    assert "no zenform channels" in _one_line_exit_2(capsys, ["export", str(other), "--ros2", str(tmp_path / "b2")])
    assert not (tmp_path / "b1").exists() and not (tmp_path / "b2").exists()
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("mine")
    assert "not empty" in _one_line_exit_2(capsys, ["export", str(text), "--ros2", str(full)])
    assert (full / "keep.txt").read_text() == "mine"
    assert "not a directory" in _one_line_exit_2(capsys, ["export", str(text), "--ros2", str(text)])
    assert "no such directory" in _one_line_exit_2(capsys, ["export", str(text), "--ros2", str(tmp_path / "x" / "y")])
    assert "not a ROS 2 topic namespace" in _one_line_exit_2(
        capsys, ["export", str(text), "--ros2", str(tmp_path / "b3"), "--prefix", "/zenform/9lives"])
    assert "ROS 2 node name" in _one_line_exit_2(capsys, ["ros2", "--node", "my-bridge"])
    assert "--domain-id" in _one_line_exit_2(capsys, ["ros2", "--domain-id", "-1"])
    assert "secure mode" in _one_line_exit_2(capsys, ["ros2", "--secure", str(tmp_path)])


def test_without_the_extra_a_one_line_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rosbags.typesys", None)  # import rosbags.typesys now fails
    err = _one_line_exit_2(capsys, ["export", str(tmp_path / "x.mcap"), "--ros2", str(tmp_path / "b")])
    assert "pip install 'zenform[ros2]'" in err


def test_a_tick_already_converted_is_left_out():
    """A resumed world's first state is the last one its predecessor published: once in the topics."""
    keys, conv = Keys("t"), mapping.Converter()
    assert conv.add(keys.world_state, _state(5, [(1.0, 0.0)]).encode(), 1)
    assert conv.add(keys.world_state, _state(5, [(1.0, 0.0)]).encode(), 2) == [] and conv.repeated == 1
    assert [o.topic for o in conv.add(keys.world_state, _state(6, [(1.0, 0.0)]).encode(), 3)][0] == "/zenform/robots"
