"""`zenform ros2`: a running swarm as live ROS 2 topics, in rmw_zenoh's wire format.

A process of its own, a client of the swarm's router like `zenform monitor`: it subscribes
to the world states, goals, commands and events of one swarm and publishes the topics of
`zenform.ros2.mapping` on the same Zenoh network, as an rmw_zenoh node called
`zenform_bridge` would (`zenform.ros2.wire`): a liveliness token for the node and one for
each publisher, so `ros2 topic list` on rmw_zenoh sees them, and a node that starts after
the bridge still does (liveliness tokens are queried on start). It takes the goals the world
already answered with, so a bridge started mid-run draws the formation at once.

A slot served by a ROS 2 controller (`zenform robot --ros2-controller` on the same domain and
prefix): its `cmd_vel` is the controller's topic, so the bridge publishes no applied commands
on it, as a ROS 2 user expects of a command topic (one source: the controller; `ros2 topic info`
shows the controller as its publisher and the robot as its subscriber). The bridge learns it
from the rmw_zenoh liveliness tokens: a subscription (MS) of node `zenform_robot_<i>` to
`<prefix>/robot_<i>/cmd_vel` of type Twist, which the robot declares before it serves a tick.
It queries them when it starts and follows them after (a controlled robot that comes later,
or goes: the bridge withdraws its cmd_vel publisher of that slot, or declares it again). The
other topics of that slot, and every native slot's cmd_vel, are published as always.

QoS: every topic reliable, volatile, keep last 10, except `/zenform/formation`: transient
local, depth 1, through Zenoh's advanced publisher with a cache of one sample and publisher
detection, as rmw_zenoh_cpp does for that durability (a late subscriber gets the last one).

Why a separate process, not an option of the world or the recorder: the world's tick loop
stays free of the CDR encoding (about N + 3 messages a tick) and a world or robot host
needs no rosbags; it can be started and stopped at any time, on any host that reaches the
router; and it is an observer, as `zenform foxglove` and `zenform monitor` are.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import Counter
from typing import Any

import zenoh

from protocol import Goal, Keys
from protocol.bus import ZenohBus, barriers_allowed, query_typed

from .mapping import CMD_VEL, FORMATION, ROBOT_NODE, Converter, Out, Topics, serialize, type_hash
from .wire import (
    ADMIN_SPACE,
    PUBLISHER,
    SUBSCRIPTION,
    Node,
    Qos,
    attachment,
    data_key,
    dds_type_name,
    gid_of,
    mangle,
    parse_endpoint_token,
)


class _Pub:
    """One ROS 2 publisher: its Zenoh publisher, liveliness token, GID and sequence number."""

    def __init__(self, publisher: Any, token: Any, gid: bytes) -> None:
        self.publisher, self.token, self.gid, self.seq = publisher, token, gid, 0


class Bridge:
    """Publishes a swarm's messages as ROS 2 topics on `session` (see the module doc)."""

    def __init__(self, session: zenoh.Session, *, domain_id: int = 0, node: str = "zenform_bridge",
                 prefix: str = "/zenform", stamp: str = "sim") -> None:
        self.session = session
        self.node = Node(domain_id, str(session.info.zid()), 0, node)
        self.converter = Converter(Topics(prefix), stamp=stamp)
        self.lock = threading.Lock()
        self.published: Counter = Counter()
        self._pubs: dict[str, _Pub] = {}
        self._next_entity = 1  # rmw_zenoh numbers a session's nodes and endpoints from one counter
        self._node_token = session.liveliness().declare_token(self.node.token())
        self.controlled: dict[int, set[str]] = {}  # slot -> live cmd_vel tokens of its ROS-controlled robot
        self._gone: set[str] = set()  # tokens seen withdrawn (a late query reply must not revive one)
        self.withheld: Counter = Counter()  # slot -> applied commands not published (its controller's topic)
        self._yielded: dict[str, int] = {}  # cmd_vel topic -> slot, while a ROS-controlled robot takes it
        self._watch: Any = None

    def controlled_slot(self, token: str) -> int | None:
        """The slot whose cmd_vel a liveliness token says a ROS-controlled robot takes, or None."""
        ep = parse_endpoint_token(token)
        if (ep is None or ep.kind != SUBSCRIPTION or ep.domain_id != self.node.domain_id
                or ep.dds_type != dds_type_name(CMD_VEL) or not ep.node.startswith(ROBOT_NODE)):
            return None
        slot = ep.node[len(ROBOT_NODE):]
        if not slot.isdigit() or ep.topic != mangle(self.converter.topics.cmd_vel(int(slot))):
            return None
        return int(slot)

    def watch_controllers(self, timeout_s: float = 1.0) -> None:
        """Follow the ROS-controlled robots of this domain and prefix (their cmd_vel tokens): the
        ones alive now, queried before this returns, then every one that comes or goes."""
        pattern = f"{ADMIN_SPACE}/{self.node.domain_id}/*/*/*/{SUBSCRIPTION}/**"
        live = self.session.liveliness()
        self._watch = live.declare_subscriber(
            pattern, lambda s: self.on_token(str(s.key_expr), s.kind == zenoh.SampleKind.PUT), history=True)
        for reply in live.get(pattern, timeout=timeout_s):
            if reply.ok is not None:
                self.on_token(str(reply.ok.key_expr), True, queried=True)

    def on_token(self, token: str, alive: bool, queried: bool = False) -> None:
        """A liveliness token that came (`alive`) or went: a slot's cmd_vel left to its controller, or back."""
        slot = self.controlled_slot(token)
        if slot is None:
            return
        with self.lock:
            tokens = self.controlled.setdefault(slot, set())
            before = bool(tokens)
            if not alive:
                tokens.discard(token)
                self._gone.add(token)
            elif not (queried and token in self._gone):
                self._gone.discard(token)
                tokens.add(token)
            topic = self.converter.topics.cmd_vel(slot)
            if tokens and not before:
                self._yielded[topic] = slot
                pub = self._pubs.pop(topic, None)
                if pub is not None:  # a native robot held the slot before: the bridge's publisher goes
                    self._undeclare(pub)
                self._say(f"robot {slot}: {topic} left to its ROS 2 controller (node /{ROBOT_NODE}{slot} "
                          "subscribes to it); applied commands not published there")
            elif before and not tokens:
                del self._yielded[topic]
                self._say(f"robot {slot}: no ROS 2 controller's robot on {topic} any more; applied commands "
                          "published there again")

    @staticmethod
    def _say(text: str) -> None:
        print(f"zenform ros2: {text}", file=sys.stderr, flush=True)

    @staticmethod
    def _undeclare(pub: _Pub) -> None:
        for entity in (pub.token, pub.publisher):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - the session may be closing
                pass

    def declare(self, topic: str, msgtype: str) -> _Pub:
        """The publisher of `topic` (declared, with its liveliness token, on first use)."""
        pub = self._pubs.get(topic)
        if pub is not None:
            return pub
        qos = Qos(transient_local=True, depth=1) if msgtype == FORMATION else Qos()
        digest = type_hash(msgtype)
        key = data_key(self.node.domain_id, topic, msgtype, digest)
        token_key = self.node.endpoint_token(self._next_entity, PUBLISHER, topic, msgtype, digest, qos)
        self._next_entity += 1
        publisher: Any
        if qos.transient_local:
            from zenoh.ext import CacheConfig, declare_advanced_publisher

            publisher = declare_advanced_publisher(self.session, key, encoding=zenoh.Encoding.APPLICATION_CDR,
                                                   cache=CacheConfig(max_samples=qos.depth), publisher_detection=True)
        else:
            publisher = self.session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_CDR)
        pub = self._pubs[topic] = _Pub(publisher, self.session.liveliness().declare_token(token_key), gid_of(token_key))
        return pub

    def put(self, out: Out) -> None:
        """Publish one ROS 2 message, with its attachment (an applied command of a ROS-controlled
        slot withheld: that cmd_vel is its controller's)."""
        slot = self._yielded.get(out.topic)
        if slot is not None:
            self.withheld[slot] += 1
            return
        pub = self.declare(out.topic, out.msgtype)
        pub.seq += 1
        pub.publisher.put(serialize(out.msg, out.msgtype), attachment=attachment(pub.seq, time.time_ns(), pub.gid))
        self.published[out.topic] += 1

    def on_message(self, key: str, payload: bytes) -> None:
        """A zenform message from the bus: its ROS 2 messages published (never raises)."""
        with self.lock:
            for out in self.converter.add(key, payload, time.time_ns()):
                try:
                    self.put(out)
                except Exception as exc:  # noqa: BLE001 - a Zenoh error on one put must not end the bridge
                    print(f"zenform ros2: {out.topic}: not published ({type(exc).__name__}: {exc})",
                          file=sys.stderr, flush=True)

    def close(self) -> None:
        """Withdraw every token and publisher (ROS 2 nodes see the topics go)."""
        with self.lock:
            for pub in self._pubs.values():
                self._undeclare(pub)
            self._pubs.clear()
            for entity in (self._watch, self._node_token):
                try:
                    if entity is not None:
                        entity.undeclare()
                except Exception:  # noqa: BLE001
                    pass


def subscribe(bus: ZenohBus, keys: Keys, bridge: Bridge) -> None:
    """Feed `bridge` from the swarm: the goals the world already gave, then every new message."""
    for key_expr in (keys.world_state, keys.all_goals, keys.all_cmds, keys.events):
        bus.subscribe(key_expr, bridge.on_message)
    for key, goal in query_typed(bus, keys.all_goals, 1.0, Goal.decode):
        bridge.on_message(key, goal.encode())  # a bridge started mid-run knows the goals at once


def open_bus(args) -> tuple[Keys, ZenohBus]:
    """The bridge's Zenoh session: a client of the swarm's router, with timestamping on (the
    transient-local publisher's cache needs it, as rmw_zenoh's sessions have it)."""
    from protocol import open_session, zenoh_config
    from protocol.errors import BadInput

    if args.secure:
        raise BadInput("--secure: zenform ros2 has no identity in secure mode (its ROS 2 keys are outside the swarm's)")
    timeout_s = args.connect_timeout
    cfg = zenoh_config(mode="client", connect=args.connect or ["tcp/127.0.0.1:7447"], config_file=args.zenoh_config,
                       lease_ms=args.lease_ms,
                       connect_timeout_ms=-1 if timeout_s is None else max(1, round(timeout_s * 1000)))
    cfg.insert_json5("timestamping/enabled", "true")
    return Keys(args.swarm), ZenohBus(open_session(cfg, who="zenform ros2"),
                                      barriers=barriers_allowed(None, args.zenoh_config))


def run(args, close_bus) -> int:
    """`zenform ros2` (the CLI's session closer given): publish until a signal or `--duration`."""
    from protocol.process import stop_on_signals

    from . import require

    require()
    stop = stop_on_signals()
    keys, bus = open_bus(args)
    bridge = Bridge(bus.session, domain_id=args.domain_id, node=args.node, prefix=args.prefix, stamp=args.stamp)
    try:
        bridge.watch_controllers()  # before the first command: a controlled slot's cmd_vel is never published
        subscribe(bus, keys, bridge)
        print(f"zenform ros2: swarm {keys.swarm} as ROS 2 topics under {args.prefix}, domain {args.domain_id}, "
              f"node /{args.node}", file=sys.stderr, flush=True)
        stop.wait(args.duration)
    finally:
        bus.stop_receiving()
        bridge.close()
        close_bus(bus)
    withheld = "".join(f", {n} applied commands of robot {slot} withheld (its ROS 2 controller's cmd_vel)"
                       for slot, n in sorted(bridge.withheld.items()))
    print(f"zenform ros2: published {sum(bridge.published.values())} messages on {len(bridge.published)} topics"
          f"{withheld}", file=sys.stderr, flush=True)
    return 0
