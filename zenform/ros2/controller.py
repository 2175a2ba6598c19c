"""`zenform robot --ros2-controller`: a robot slot whose control law is an external ROS 2 node.

The robot process keeps everything a robot process does (the slot grant and its incarnation,
its liveliness token, the goal query, rejections counted and announced, a kill fault carried
out on itself); only the law moves out. As an rmw_zenoh node `zenform_robot_<i>` (its own
Zenoh session, a client of the swarm's router, as an rmw_zenoh context is) it:

- publishes each valid Sense it gets as `zenform_msgs/msg/Sense` on `<prefix>/robot_<i>/sense`
  (header stamp: the tick's simulated time; `tick`: the world's tick; the goal inside), and its
  Goal as `zenform_msgs/msg/Goal` on `<prefix>/robot_<i>/goal` (transient local, depth 1: a
  late subscriber gets the current goal);
- subscribes to `geometry_msgs/msg/Twist` on `<prefix>/robot_<i>/cmd_vel` and turns each Twist
  into the Cmd answering the latest Sense it published (that tick, that simulated time, the
  slot's incarnation), put on the bus unchecked: the world validates and applies it as any
  Cmd (NaN, infinite or beyond 1e12: rejected and counted; a tick the world has left: late).
  A Twist that does not decode is rejected and counted here; one before any Sense is dropped
  and counted (`twists_before_sense`).

The Twist carries the model's input (`mapping.command_of_twist`): a point's velocity in world
(linear.x, linear.y), a unicycle's forward speed and turn rate (linear.x, angular.z), a double
integrator's acceleration in world (linear.x, linear.y).

Lockstep: the world sends tick k+1's sensing only once it has every awaited command of tick
k (or its deadline passed), so a controller that answers each Sense once, within the deadline,
answers exactly that Sense's tick. Before it declares itself alive to the world, the robot
waits until a ROS 2 subscription of its sense topic (of this Sense type) and a publisher on
its cmd_vel exist (their liveliness tokens), so a lockstep run does not start without its law.

Discovery: liveliness tokens for the node (NN), its two publishers (MP) and its subscription (MS),
all declared before the robot waits for its controller. The MS token (node `zenform_robot_<i>`,
subscribing to `<prefix>/robot_<i>/cmd_vel`) is what tells `zenform ros2` on the same domain and
prefix that this cmd_vel belongs to the controller: the bridge then publishes no applied commands
on it (zenform.ros2.bridge), so the robot never takes the bridge's Twists for its controller's.
"""

from __future__ import annotations

import sys
import threading
import time
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agents.robot import RobotNode, run_robot
from protocol import Cmd, Goal, Keys, Sense
from protocol.bus import Bus

from .mapping import CMD_VEL, FRAME, Topics, command_of_twist, robot_node
from .wire import (
    PUBLISHER,
    SUBSCRIPTION,
    Node,
    Qos,
    attachment,
    data_key,
    dds_type_name,
    gid_of,
    mangle,
)

if TYPE_CHECKING:
    from ..roles.common import ZenohOptions

MSG_DIR = Path(__file__).resolve().parent / "msg"
PACKAGE = "zenform_msgs"
SENSE, GOAL = f"{PACKAGE}/msg/Sense", f"{PACKAGE}/msg/Goal"
LATCHED = Qos(transient_local=True, depth=1)


@lru_cache(maxsize=1)
def typestore() -> Any:
    """Rosbags' Jazzy typestore with zenform_msgs (the shipped .msg files) registered in it."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for name in ("Goal", "Sense"):
        types.update(get_types_from_msg((MSG_DIR / f"{name}.msg").read_text(), f"{PACKAGE}/msg/{name}"))
    store.register(types)
    return store


def type_hash(msgtype: str) -> str:
    """The RIHS01 hash of a type of this store (zenform_msgs and every Jazzy type)."""
    return str(typestore().hash_rihs01(msgtype))


def goal_message(goal: Goal) -> Any:
    """A zenform Goal as `zenform_msgs/msg/Goal` (every field but the world's `t_ns` and `holder`)."""
    Msg = typestore().types[GOAL]
    return Msg(seq=goal.seq, feedforward=goal.feedforward, model=goal.model,
               **{name: float(getattr(goal, name)) for name in (*Goal._FLOATS, *Goal._MODEL_FLOATS)})


def sense_message(sense: Sense, goal: Goal) -> Any:
    """A zenform Sense (with its robot's goal) as `zenform_msgs/msg/Sense`."""
    import numpy as np

    t = typestore().types

    def arr(v: Any, n: int) -> Any:
        return np.zeros(n, np.float64) if v is None else np.array(v, np.float64)

    stamp = t["builtin_interfaces/msg/Time"](sec=sense.t_ns // 1_000_000_000, nanosec=sense.t_ns % 1_000_000_000)
    return t[SENSE](
        header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=FRAME), tick=sense.tick, target=arr(sense.target, 4),
        has_next=sense.next is not None, next=arr(sense.next, 4), has_prev=sense.prev is not None,
        prev=arr(sense.prev, 4), has_target_vel=sense.target_vel is not None, target_vel=arr(sense.target_vel, 2),
        has_heading=sense.heading is not None, heading=0.0 if sense.heading is None else float(sense.heading),
        has_vel=sense.vel is not None, vel=arr(sense.vel, 2), goal=goal_message(goal))


def serialize(msg: Any, msgtype: str) -> bytes:
    """The CDR bytes of a message of this store."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


class RosPublisher:
    """One rmw_zenoh publisher: its Zenoh publisher, liveliness token, GID and sequence number."""

    def __init__(self, session: Any, node: Node, entity: int, topic: str, msgtype: str, qos: Qos) -> None:
        import zenoh

        digest = type_hash(msgtype)
        key = data_key(node.domain_id, topic, msgtype, digest)
        token = node.endpoint_token(entity, PUBLISHER, topic, msgtype, digest, qos)
        if qos.transient_local:
            from zenoh.ext import CacheConfig, declare_advanced_publisher

            self.publisher: Any = declare_advanced_publisher(
                session, key, encoding=zenoh.Encoding.APPLICATION_CDR, cache=CacheConfig(max_samples=qos.depth),
                publisher_detection=True)
        else:
            self.publisher = session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_CDR)
        self.msgtype, self.gid, self.seq = msgtype, gid_of(token), 0
        self.token = session.liveliness().declare_token(token)

    def put(self, msg: Any) -> None:
        """Publish one message, with its attachment."""
        self.seq += 1
        self.publisher.put(serialize(msg, self.msgtype), attachment=attachment(self.seq, time.time_ns(), self.gid))

    def close(self) -> None:
        """Withdraw the token and the publisher."""
        for entity in (self.token, self.publisher):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - the session may be closing
                pass


def endpoint_pattern(domain_id: int, kind: str, topic: str, msgtype: str, digest: str = "*") -> str:
    """The liveliness key expression of every endpoint of `kind` on `topic` of `msgtype`, any node."""
    return f"@ros2_lv/{domain_id}/*/*/*/{kind}/*/*/*/{mangle(topic)}/{dds_type_name(msgtype)}/{digest}/*"


class RosSide:
    """The ROS 2 node of one robot slot (see the module doc), on its own Zenoh session."""

    def __init__(self, session: Any, robot_id: int, domain_id: int = 0, prefix: str = "/zenform") -> None:
        self.session, self.id, self.domain_id = session, robot_id, domain_id
        topics = Topics(prefix)
        self.sense_topic, self.goal_topic = f"{prefix}/robot_{robot_id}/sense", f"{prefix}/robot_{robot_id}/goal"
        self.cmd_vel_topic = topics.cmd_vel(robot_id)
        # Rosbags builds each type's CDR code on first use: done now, not in the first tick's round trip
        # (which, on a loaded machine, it can make miss a lockstep deadline).
        warm = Goal(seq=0, t_ns=0, radius_m=1.0, gap_next_rad=1.0, gap_prev_rad=1.0)
        typestore().deserialize_cdr(serialize(sense_message(Sense(0, 0, (0.0,) * 4), warm), SENSE), SENSE)
        typestore().deserialize_cdr(serialize(typestore().types[CMD_VEL](
            linear=typestore().types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            angular=typestore().types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)), CMD_VEL), CMD_VEL)
        self.node = Node(domain_id, str(session.info.zid()), 0, robot_node(robot_id))
        self._node_token = session.liveliness().declare_token(self.node.token())
        self.sense_pub = RosPublisher(session, self.node, 1, self.sense_topic, SENSE, Qos())
        self.goal_pub = RosPublisher(session, self.node, 2, self.goal_topic, GOAL, LATCHED)
        # The cmd_vel subscription (and its MS token) from the start, before the robot waits for its
        # controller or serves a tick: `zenform ros2` on the same domain and prefix sees the token and
        # leaves this cmd_vel to the controller (zenform.ros2.bridge) before any command of this slot.
        self._callback: Any = None
        self.twists_unserved = 0  # Twists before the robot took them (no slot yet): dropped
        digest = type_hash(CMD_VEL)
        key = data_key(self.domain_id, self.cmd_vel_topic, CMD_VEL, digest)
        self._sub: Any = session.declare_subscriber(key, self._on_sample)
        self._sub_token: Any = session.liveliness().declare_token(
            self.node.endpoint_token(3, SUBSCRIPTION, self.cmd_vel_topic, CMD_VEL, digest, Qos()))

    def _on_sample(self, sample: Any) -> None:
        callback = self._callback
        if callback is None:
            self.twists_unserved += 1
            return
        callback(str(sample.key_expr), sample.payload.to_bytes())

    def subscribe_cmd_vel(self, callback) -> None:
        """`callback(key, cdr bytes)` for each Twist on this slot's cmd_vel from now on."""
        self._callback = callback

    def controller_present(self) -> bool:
        """True once some node subscribes to this slot's Sense (this type) and publishes on its cmd_vel."""
        live = self.session.liveliness()
        need = (endpoint_pattern(self.domain_id, SUBSCRIPTION, self.sense_topic, SENSE, type_hash(SENSE)),
                endpoint_pattern(self.domain_id, PUBLISHER, self.cmd_vel_topic, CMD_VEL, type_hash(CMD_VEL)))
        return all(any(r.ok is not None for r in live.get(pattern, timeout=1.0)) for pattern in need)

    def close(self) -> None:
        """Withdraw the node's tokens, publishers and subscription (ROS 2 nodes see them go)."""
        for pub in (self.sense_pub, self.goal_pub):
            pub.close()
        for entity in (self._sub_token, self._sub, self._node_token):
            try:
                if entity is not None:
                    entity.undeclare()
            except Exception:  # noqa: BLE001 - the session may be closing
                pass


class RosControlledNode(RobotNode):
    """A robot process whose law is a ROS 2 node: Sense and Goal out as ROS 2 messages, Twist in."""

    def __init__(self, ros: RosSide, bus: Bus, keys: Keys, robot_id: int, *args: Any, **kwargs: Any) -> None:
        self.ros = ros
        self.latest: Sense | None = None  # the newest Sense published to the controller
        self.twists_received = 0
        self.twists_before_sense = 0
        self._goal_sent = -1
        super().__init__(bus, keys, robot_id, *args, **kwargs)
        ros.subscribe_cmd_vel(self.on_twist)

    def _on_goal(self, key: str, payload: bytes, reply: bool = False) -> None:
        super()._on_goal(key, payload, reply)
        with self._lock:
            if self.goal is not None and self.goal.seq != self._goal_sent:
                self._goal_sent = self.goal.seq
                self.ros.goal_pub.put(goal_message(self.goal))

    def _answer(self, sense: Sense) -> None:
        """Instead of the law: the Sense to the ROS 2 controller (under the lock, goal and slot held)."""
        assert self.goal is not None
        self.events.sim_time_ns = sense.t_ns
        self.latest = sense
        self.ros.sense_pub.put(sense_message(sense, self.goal))

    def on_twist(self, key: str, payload: bytes) -> None:
        """A Twist on this slot's cmd_vel: the Cmd of the latest Sense's tick, on the bus (never raises)."""
        try:
            twist = typestore().deserialize_cdr(payload, CMD_VEL)
            vals = (twist.linear.x, twist.linear.y, twist.angular.z)
        except Exception as err:  # noqa: BLE001 - any bad bytes: rejected and counted, never raised
            self.events.reject(key, f"not a geometry_msgs/msg/Twist ({type(err).__name__})", self.id)
            return
        with self._lock:
            self.twists_received += 1
            sense, goal = self.latest, self.goal
            if sense is None or goal is None or not self.incarnation:
                self.twists_before_sense += 1
                return
            u = command_of_twist(goal.model, *vals)
            self._cmd_pub.put(Cmd(sense.tick, sense.t_ns, u, self.incarnation).encode())
            self.cmds_published += 1


def _wait_for_controller(ros: RosSide, stop: threading.Event, say) -> None:
    told = False
    while not stop.is_set() and not ros.controller_present():
        if not told:
            say(f"waiting for a ROS 2 controller: a subscription of {ros.sense_topic} ({SENSE}) and a "
                f"publisher on {ros.cmd_vel_topic} (domain {ros.domain_id})")
            told = True
        stop.wait(0.3)
    if told and not stop.is_set():
        say(f"ROS 2 controller found for robot {ros.id}")


def serve(z: ZenohOptions, robot_id: int | None, host: str, keys: Keys, bus: Bus, stop: threading.Event, say, *,
          domain_id: int, prefix: str) -> int:
    """`zenform robot --ros2-controller`: the robot process of module doc for slot `robot_id` (None:
    join one), declaring `host`, until `stop`; its own session as `z` says, its topics on ROS 2
    domain `domain_id` under `prefix` (`zenform.ros2.controller_options`)."""
    from protocol import open_session, zenoh_config

    timeout_s = z.connect_timeout
    cfg = zenoh_config(mode="client", connect=list(z.connect) or ["tcp/127.0.0.1:7447"], config_file=z.zenoh_config,
                       lease_ms=z.lease_ms,
                       connect_timeout_ms=-1 if timeout_s is None else max(1, round(timeout_s * 1000)))
    cfg.insert_json5("timestamping/enabled", "true")  # the latched goal's cache needs it
    session = open_session(cfg, who="zenform robot (ROS 2)")
    sides: list[RosSide] = []

    def node(bus: Bus, keys: Keys, slot: int, *rest: Any, **kw: Any) -> RosControlledNode:
        ros = RosSide(session, slot, domain_id, prefix)
        sides.append(ros)
        _wait_for_controller(ros, stop, say)
        return RosControlledNode(ros, bus, keys, slot, *rest, **kw)

    try:
        done = run_robot(bus, keys, robot_id, stop, on_wait=say, host=host, node_class=node)
    finally:
        for ros in sides:
            ros.close()
        session.close()
    if isinstance(done, RosControlledNode):
        early = done.twists_before_sense + done.ros.twists_unserved
        print(f"zenform robot: robot {done.id}: {done.twists_received} Twists received, {done.cmds_published} "
              f"commands sent, {early} before any Sense", file=sys.stderr, flush=True)
    return 0


__all__ = ["GOAL", "MSG_DIR", "SENSE", "RosControlledNode", "RosSide", "goal_message", "sense_message", "serve",
           "type_hash", "typestore"]
