"""zenform as ROS 2 sees it, without ROS 2: standard messages in a rosbag2 (`zenform export
--ros2`) and live topics in rmw_zenoh's wire format (`zenform ros2`).

`mapping` turns zenform's messages into standard ROS 2 messages (rosbags' Jazzy typestore);
`wire` is rmw_zenoh's format (data keys, attachments, liveliness tokens, QoS); `bridge` is
the live process. This module imports nothing heavy: every robot process builds the parser
that registers the two verbs here, and rosbags is an optional extra (`zenform[ros2]`).
"""

from __future__ import annotations

import argparse
import re

from protocol.errors import BadInput

DEFAULT_PREFIX = "/zenform"
# rmw's rule for a fully qualified topic name: absolute, tokens of letters, digits and
# underscores that do not start with a digit, no empty token, no trailing slash.
_TOPIC_RE = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)+")
_MAX_TOPIC = 200  # the longest topic built under it (".../robot_<id>/cmd_vel") stays under rmw's 255


def require() -> None:
    """Refuse, in one line, a verb that needs the `ros2` extra when rosbags is missing."""
    try:
        import rosbags.typesys  # noqa: F401
    except ImportError:
        raise BadInput("ROS 2 messages need rosbags: pip install 'zenform[ros2]'") from None


def topic_prefix(text: str) -> str:
    """Argparse type of `--prefix`: a ROS 2 topic namespace every topic is put under."""
    if not _TOPIC_RE.fullmatch(text) or len(text) > _MAX_TOPIC:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a ROS 2 topic namespace (absolute, tokens of letters, digits and '_' "
            "that do not start with a digit, no trailing '/')")
    return text


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--prefix", type=topic_prefix, default=DEFAULT_PREFIX, metavar="NS",
                   help=f"ROS 2 namespace of the topics (default {DEFAULT_PREFIX})")
    p.add_argument("--stamp", choices=("sim", "log"), default="sim",
                   help="header stamps: the simulated time (default), or the time the message was "
                        "received (the recorder's log time; the bridge's clock, live)")


def export_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `zenform export LOG --ros2 DIR`."""
    p.add_argument("log", nargs="+", help="a log: an MCAP file, a split recording's name, a directory, "
                                          "or several files of one run")
    p.add_argument("--ros2", required=True, metavar="DIR",
                   help="write a rosbag2 directory (metadata.yaml + MCAP, CDR) here: new or empty")
    _common(p)
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")


def bridge_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `zenform ros2` (the Zenoh ones are the CLI's own)."""
    from ..args import duration, integer

    p.add_argument("--domain-id", type=integer(0, 232), default=0, metavar="N",
                   help="ROS_DOMAIN_ID of the topics (default 0)")
    p.add_argument("--node", default="zenform_bridge", type=_node_name, metavar="NAME",
                   help="the ROS 2 node name the topics are published by (default zenform_bridge)")
    _common(p)
    p.add_argument("--duration", type=duration(0, strict=True), metavar="S", help="stop after S seconds")


def controller_arguments(p: argparse.ArgumentParser) -> None:
    """The ROS 2 arguments of `zenform robot` (`--ros2-controller`, its domain and namespace)."""
    from ..args import integer

    p.add_argument("--ros2-controller", action="store_true",
                   help="the law is an external ROS 2 node: publish this slot's sensing on <prefix>/robot_<id>/sense "
                        "(zenform_msgs/msg/Sense) and take geometry_msgs/msg/Twist from <prefix>/robot_<id>/cmd_vel, "
                        "in rmw_zenoh's format (needs zenform[ros2])")
    p.add_argument("--domain-id", type=integer(0, 232), metavar="N",
                   help="with --ros2-controller: ROS_DOMAIN_ID of its topics (default 0)")
    p.add_argument("--prefix", type=topic_prefix, metavar="NS",
                   help=f"with --ros2-controller: ROS 2 namespace of its topics (default {DEFAULT_PREFIX})")


def controller_options(ros2_controller: bool, domain_id: int | None, prefix: str | None, *,
                       secure: bool) -> tuple[int, str] | None:
    """A ROS 2 controlled robot's (domain id, prefix), defaults filled in; None for a robot whose
    law runs in-process; BadInput for its options without `--ros2-controller`."""
    if not ros2_controller:
        for flag, value in (("--domain-id", domain_id), ("--prefix", prefix)):
            if value is not None:
                raise BadInput(f"{flag}: only with --ros2-controller")
        return None
    require()
    if secure:
        raise BadInput("--ros2-controller: no secure mode (its ROS 2 keys are outside the swarm's access rules)")
    return 0 if domain_id is None else domain_id, prefix or DEFAULT_PREFIX


def _node_name(text: str) -> str:
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,254}", text):
        raise argparse.ArgumentTypeError(f"{text!r} is not a ROS 2 node name (letters, digits, '_', "
                                         "not starting with a digit)")
    return text
