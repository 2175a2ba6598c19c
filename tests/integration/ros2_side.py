"""The ROS 2 side of tests/integration/test_ros2_bridge.py: zenoh-ros2-sdk (ROBOTIS's independent,
pure-Python rmw_zenoh implementation) as a ROS 2 node would see the bridge's topics.

Run as a process: `ros2_side.py MSGDIR PORT DOMAIN OUT COUNT`. It points the SDK's message
registry at MSGDIR (.msg files written from rosbags' Jazzy store, so the SDK never clones
anything and computes the type hashes itself), subscribes to /zenform/robots with the SDK's
subscriber and to the same data key with a raw Zenoh subscriber (for the attachment and the
encoding), writes OUT.ready, receives COUNT PoseArrays, waits for OUT.late (the world has
ended), then lists the topics with the SDK's discovery, subscribes late to the transient-local /zenform/formation, and writes it all as
JSON to OUT.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

msgdir, port, domain, out, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4]), int(sys.argv[5])

from zenoh.ext import HistoryConfig, declare_advanced_subscriber  # noqa: E402
from zenoh_ros2_sdk import ROS2Subscriber, get_registry, get_topic_info, get_topic_names_and_types  # noqa: E402
from zenoh_ros2_sdk.attachment import Attachment  # noqa: E402
from zenoh_ros2_sdk.keyexpr import topic_keyexpr  # noqa: E402
from zenoh_ros2_sdk.qos import QosDurability, QosProfile  # noqa: E402
from zenoh_ros2_sdk.session import ZenohSession  # noqa: E402
from zenoh_ros2_sdk.utils import ros2_to_dds_type  # noqa: E402

get_registry(msgdir)
got: list[dict] = []
raw: list[dict] = []
done = threading.Event()


def on_robots(msg) -> None:
    got.append({"sec": msg.header.stamp.sec, "nanosec": msg.header.stamp.nanosec, "frame": msg.header.frame_id,
                "poses": [[p.position.x, p.position.y, p.position.z, p.orientation.z, p.orientation.w]
                          for p in msg.poses]})
    if len(got) >= count:
        done.set()


sub = ROS2Subscriber("/zenform/robots", "geometry_msgs/msg/PoseArray", on_robots, domain_id=domain,
                     router_port=port, node_name="zenform_test_listener")
session = ZenohSession.get_instance("127.0.0.1", port)
key = topic_keyexpr(domain, "/zenform/robots", ros2_to_dds_type("geometry_msgs/msg/PoseArray"), sub.type_hash)


def on_raw(sample) -> None:
    att = Attachment.from_bytes(sample.attachment.to_bytes())
    raw.append({"seq": att.sequence_id, "ts": att.timestamp_ns, "gid": att.gid.hex(),
                "attachment_len": len(sample.attachment.to_bytes()), "encoding": str(sample.encoding),
                "key": str(sample.key_expr)})


raw_sub = session.session.declare_subscriber(key, on_raw)
out.with_suffix(".ready").write_text(sub.type_hash)
ok = done.wait(120)
deadline = time.monotonic() + 120
while not out.with_suffix(".late").exists() and time.monotonic() < deadline:
    time.sleep(0.05)  # the test says when the world has ended: what follows is late
topics = get_topic_names_and_types(domain_id=domain, router_port=port, timeout=2.0)
info = get_topic_info("/zenform/formation", domain_id=domain, router_port=port, timeout=2.0, verbose=True)
# A late transient-local subscriber, twice: the SDK's own (its query for cached samples finds the
# publishers by a token pattern that does not mangle a nested topic's '/', so it finds none of
# ours), and as rmw_zenoh_cpp subscribes for that durability: an advanced subscriber with history
# and late-publisher detection; the samples it gets decoded with the SDK's type store.
late_sdk: list[int] = []
late_sub = ROS2Subscriber("/zenform/formation", "visualization_msgs/msg/MarkerArray",
                          lambda m: late_sdk.append(len(m.markers)), domain_id=domain, router_port=port,
                          qos=QosProfile(durability=QosDurability.TRANSIENT_LOCAL, history_depth=1))
late: list[int] = []
formation_key = topic_keyexpr(domain, "/zenform/formation", ros2_to_dds_type("visualization_msgs/msg/MarkerArray"),
                              late_sub.type_hash)
adv = declare_advanced_subscriber(
    session.session, formation_key,
    lambda s: late.append(len(session.store.deserialize_cdr(s.payload.to_bytes(), "visualization_msgs/msg/MarkerArray").markers)),
    history=HistoryConfig(detect_late_publishers=True, max_samples=1))
time.sleep(2.0)
out.write_text(json.dumps({
    "received": ok, "robots": got, "raw": raw, "topics": topics, "type_hash": sub.type_hash,
    "formation_publishers": [{"node": p.node_name, "qos": p.qos, "type_hash": p.type_hash} for p in
                             (info.publishers if info else [])],
    "late_formation": late, "late_formation_sdk": late_sdk}))
sub.close()
late_sub.close()
raw_sub.undeclare()
adv.undeclare()
session.close()
