"""zenform's messages as standard ROS 2 messages, for a bag and for live topics alike.

`Converter.add(key, payload, log_time_ns)` takes one message as it crossed the bus (or as a
log holds it) and returns the ROS 2 messages it makes, as `Out` (topic, type, message of
rosbags' Jazzy typestore, bag time). Under a prefix (`/zenform` by default):

| topic | type | from |
|---|---|---|
| `/zenform/robots` | geometry_msgs/msg/PoseArray | each world state: every robot, in slot order |
| `/zenform/robot_<i>/odom` | nav_msgs/msg/Odometry | each world state: robot i |
| `/zenform/robot_<i>/cmd_vel` | geometry_msgs/msg/Twist | robot i's command the world applied |
| `/zenform/target` | geometry_msgs/msg/PoseStamped | each world state: the target |
| `/zenform/formation` | visualization_msgs/msg/MarkerArray | 10 Hz of sim time: goals and trails |
| `/zenform/events` | std_msgs/msg/String | each event, as JSON |

Conventions (docs/ros2.md says them too):
- Frame `world` (z = 0), the plane zenform's world uses. Positions are those of each robot's
  reference point (what it senses from and is sensed at).
- Heading (the orientation of a pose, the yaw of an odometry): the body's own heading for a
  model that has one (a unicycle: `WorldState.heading`); for a point or a double integrator,
  which have none, the direction of its velocity, held while it stands still (0 until it
  first moves).
- Odometry: pose in `world`, child frame `robot_<i>`, twist in the child frame as REP 105
  asks (the world velocity rotated by -yaw; angular z the yaw's change over the last tick).
  Covariances are zero: this is the simulator's truth, not an estimate.
- cmd_vel: the model's input the world applied (`Cmd.u`, `twist_fields`): a point's velocity
  of its reference point in `world` as linear x, y; a unicycle's forward speed and turn rate
  (v, ω) as linear.x and angular.z (ROS's differential-drive convention); a double
  integrator's acceleration in `world` as linear x, y. A Twist has no header.
- Target: its position; its orientation along its velocity, identity while it is static.
- Events: `std_msgs/msg/String` holding the event as JSON (`t_ns`, `kind`, `source`, `robot`,
  `detail`, `data`): lossless (an event's data nests), and `ros2 topic echo` shows it as it
  is. `diagnostic_msgs` would flatten data into string pairs and force a severity level no
  event kind has.
- One world state a tick: a state whose tick is not after the last one's (a resumed world starts
  with the state its predecessor's log ended with) is left out.
- Header stamps: the simulated time of the world state (`stamp="sim"`, default), or the
  message's receive time (`stamp="log"`). The bag time of each message is its log time.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from protocol import Cmd, Goal, ProtocolError, WorldState, decode_event, message_type_of_topic

from ..logs.foxglove import formation_points

FRAME = "world"
FORMATION_PERIOD_NS = 100_000_000  # the formation markers: 10 Hz of simulated time
TRAIL_POINTS = 100  # each trail: the last 10 s, sampled at the formation's rate
STILL_MPS = 1e-9  # below this speed a point keeps the heading it had

ROBOTS, ODOM, CMD_VEL, TARGET, FORMATION, EVENTS = (
    "geometry_msgs/msg/PoseArray", "nav_msgs/msg/Odometry", "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/PoseStamped", "visualization_msgs/msg/MarkerArray", "std_msgs/msg/String")
MSGTYPES = (ROBOTS, ODOM, CMD_VEL, TARGET, FORMATION, EVENTS)

Applied = dict[int, dict[int, tuple[float, float]]]  # tick -> robot -> the command the world applied


@lru_cache(maxsize=1)
def typestore() -> Any:
    """Rosbags' built-in ROS 2 Jazzy typestore (the message classes, CDR and RIHS01 hashes)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def serialize(msg: Any, msgtype: str) -> bytes:
    """The CDR (little-endian, with its encapsulation header) bytes of a message."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def type_hash(msgtype: str) -> str:
    """The RIHS01 hash of a type, as rosidl computes it (`RIHS01_<64 hex>`)."""
    return str(typestore().hash_rihs01(msgtype))


ROBOT_NODE = "zenform_robot_"  # + the slot: the ROS 2 node of a robot run with --ros2-controller


def robot_node(robot: int) -> str:
    """The ROS 2 node name of robot `robot` when a ROS 2 controller serves it."""
    return f"{ROBOT_NODE}{robot}"


@dataclass(frozen=True)
class Topics:
    """The topic names under a prefix (validated by `zenform.ros2.topic_prefix`)."""

    prefix: str = "/zenform"

    @property
    def robots(self) -> str:
        """Every robot's pose, one PoseArray a tick."""
        return f"{self.prefix}/robots"

    def odom(self, robot: int) -> str:
        """Robot `robot`'s odometry."""
        return f"{self.prefix}/robot_{robot}/odom"

    def cmd_vel(self, robot: int) -> str:
        """Robot `robot`'s applied command."""
        return f"{self.prefix}/robot_{robot}/cmd_vel"

    @property
    def target(self) -> str:
        """The target's pose."""
        return f"{self.prefix}/target"

    @property
    def formation(self) -> str:
        """The goal formation and the robots' trails."""
        return f"{self.prefix}/formation"

    @property
    def events(self) -> str:
        """Every event, as JSON."""
        return f"{self.prefix}/events"


def twist_fields(model: str, u: tuple[float, float]) -> tuple[float, float, float]:
    """(linear.x, linear.y, angular.z) of the Twist carrying a model's input `Cmd.u`: a unicycle's
    (v, ω) as linear.x and angular.z (ROS's convention for a differential drive), a point's
    velocity and a double integrator's acceleration, both in world, as linear.x and linear.y."""
    if model == "unicycle":
        return float(u[0]), 0.0, float(u[1])
    return float(u[0]), float(u[1]), 0.0


def command_of_twist(model: str, linear_x: float, linear_y: float, angular_z: float) -> tuple[float, float]:
    """The `Cmd.u` a Twist carries for a model (the inverse of `twist_fields`); no value checked."""
    if model == "unicycle":
        return (float(linear_x), float(angular_z))
    return (float(linear_x), float(linear_y))


@dataclass(frozen=True)
class Out:
    """One ROS 2 message made from a zenform one: its topic, type, message and bag time (ns)."""

    topic: str
    msgtype: str
    msg: Any
    log_time_ns: int


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation by `yaw` about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class _Msgs:
    """Constructors of the typestore's message classes (looked up once)."""

    def __init__(self) -> None:
        t = typestore().types
        self.Time, self.Duration = t["builtin_interfaces/msg/Time"], t["builtin_interfaces/msg/Duration"]
        self.Header, self.String, self.ColorRGBA = t["std_msgs/msg/Header"], t["std_msgs/msg/String"], t["std_msgs/msg/ColorRGBA"]
        self.Point, self.Quaternion, self.Pose = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"], t["geometry_msgs/msg/Pose"]
        self.Vector3, self.Twist = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Twist"]
        self.PoseArray, self.PoseStamped = t["geometry_msgs/msg/PoseArray"], t["geometry_msgs/msg/PoseStamped"]
        self.PoseCov, self.TwistCov = t["geometry_msgs/msg/PoseWithCovariance"], t["geometry_msgs/msg/TwistWithCovariance"]
        self.Odometry = t["nav_msgs/msg/Odometry"]
        self.Marker, self.MarkerArray = t["visualization_msgs/msg/Marker"], t["visualization_msgs/msg/MarkerArray"]
        self.MeshFile, self.CompressedImage = t["visualization_msgs/msg/MeshFile"], t["sensor_msgs/msg/CompressedImage"]

    def header(self, stamp_ns: int, frame: str = FRAME) -> Any:
        return self.Header(stamp=self.Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)),
                           frame_id=frame)

    def pose(self, x: float, y: float, yaw: float | None) -> Any:
        qx, qy, qz, qw = (0.0, 0.0, 0.0, 1.0) if yaw is None else yaw_quaternion(yaw)
        return self.Pose(position=self.Point(x=float(x), y=float(y), z=0.0),
                         orientation=self.Quaternion(x=qx, y=qy, z=qz, w=qw))

    def twist(self, vx: float, vy: float, wz: float = 0.0) -> Any:
        return self.Twist(linear=self.Vector3(x=float(vx), y=float(vy), z=0.0),
                          angular=self.Vector3(x=0.0, y=0.0, z=float(wz)))

    def marker(self, header: Any, ns: str, mid: int, kind: int, points: list, width: float, rgba: tuple) -> Any:
        r, g, b, a = rgba
        return self.Marker(
            header=header, ns=ns, id=mid, type=kind, action=0, pose=self.pose(0.0, 0.0, None),
            scale=self.Vector3(x=width, y=width, z=width), color=self.ColorRGBA(r=r, g=g, b=b, a=a),
            lifetime=self.Duration(sec=0, nanosec=0), frame_locked=False,
            points=[self.Point(x=float(x), y=float(y), z=0.0) for x, y in points], colors=[],
            texture_resource="", texture=self.CompressedImage(header=self.header(0, ""), format="",
                                                              data=np.zeros(0, np.uint8)),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=self.MeshFile(filename="", data=np.zeros(0, np.uint8)), mesh_use_embedded_materials=False)


GREEN, BLUE = (0.17, 0.63, 0.17, 0.8), (0.12, 0.47, 0.71, 0.6)
LINE_STRIP, SPHERE_LIST = 4, 7


class Converter:
    """zenform messages in, ROS 2 messages out (see the module doc); never raises on bad bytes
    (a message that does not decode is counted in `skipped`).

    Which commands become cmd_vel: with `applied` (a log's, from `zenform.logs.resim`), exactly
    those the world applied, once each; without (live), each slot's first command of a tick
    from the process the world last granted the slot to (its `robot_ready` event), or from
    any process before one is seen."""

    def __init__(self, topics: Topics | None = None, *, applied: Applied | None = None,
                 stamp: str = "sim") -> None:
        if stamp not in ("sim", "log"):
            raise ValueError(f"stamp must be 'sim' or 'log', got {stamp!r}")
        self.topics = topics or Topics()
        self.applied = applied
        self.stamp = stamp
        self.m = _Msgs()
        self.goals: dict[int, Goal] = {}
        self.holders: dict[int, str] = {}
        self.cmd_ticks: dict[int, int] = {}  # live: the last tick whose command went out, per robot
        self.cmds_written: set[tuple[int, int]] = set()  # with `applied`: (robot, tick) written
        self.yaw: list[float] = []
        self.prev: WorldState | None = None
        self.trails: list[list[tuple[float, float]]] = []
        self.formation_bucket: int | None = None
        self.skipped = 0
        self.repeated = 0  # world states of a tick already converted (a resumed world's first), left out
        self.sim_ns = 0  # the latest world state's simulated time: events' and commands' sim stamp
        self._handlers: dict[str, Callable[[str, bytes, int], list[Out]]] = {
            "world_state": self._state, "goal": self._goal, "cmd": self._cmd, "event": self._event}

    def add(self, key: str, payload: bytes, log_time_ns: int) -> list[Out]:
        """The ROS 2 messages one zenform message makes (none for most: sensing, queries, ...)."""
        kind = message_type_of_topic(key)
        handler = self._handlers.get(kind) if kind is not None else None
        if handler is None:
            return []
        try:
            return handler(key, payload, log_time_ns)
        except (ProtocolError, ValueError, IndexError, TypeError):
            self.skipped += 1
            return []

    def _stamp(self, sim_ns: int, log_ns: int) -> int:
        return sim_ns if self.stamp == "sim" else log_ns

    def _goal(self, key: str, payload: bytes, log_ns: int) -> list[Out]:
        self.goals[int(key.split("/")[3])] = Goal.decode(payload)
        return []

    def _cmd(self, key: str, payload: bytes, log_ns: int) -> list[Out]:
        rid, cmd = int(key.split("/")[3]), Cmd.decode(payload)
        if self.applied is not None:
            if self.applied.get(cmd.tick, {}).get(rid) != cmd.u or (rid, cmd.tick) in self.cmds_written:
                return []
            self.cmds_written.add((rid, cmd.tick))
        else:
            holder = self.holders.get(rid)
            if (holder is not None and cmd.inc != holder) or cmd.tick <= self.cmd_ticks.get(rid, -1):
                return []
            self.cmd_ticks[rid] = cmd.tick
        goal = self.goals.get(rid)
        vx, vy, wz = twist_fields(goal.model if goal is not None else "point", cmd.u)
        return [Out(self.topics.cmd_vel(rid), CMD_VEL, self.m.twist(vx, vy, wz), log_ns)]

    def _event(self, key: str, payload: bytes, log_ns: int) -> list[Out]:
        ev = decode_event(payload)
        if ev.kind == "robot_ready" and ev.robot is not None and isinstance(ev.data.get("inc"), str):
            self.holders[ev.robot] = ev.data["inc"]
        text = json.dumps({"t_ns": ev.t_ns, "kind": ev.kind, "source": ev.source, "robot": ev.robot,
                           "detail": ev.detail, "data": ev.data}, default=str)
        return [Out(self.topics.events, EVENTS, self.m.String(data=text), log_ns)]

    def _yaws(self, state: WorldState) -> tuple[list[float], list[float]]:
        """Each robot's yaw at this state and its rate over the last tick (see the module doc)."""
        n = int(state.pos.shape[0])
        if len(self.yaw) != n:
            self.yaw, self.prev = [0.0] * n, None
        old = list(self.yaw)
        if state.heading is not None:
            self.yaw = [float(h) for h in state.heading]
        else:
            for i, (vx, vy) in enumerate(state.vel):
                if math.hypot(vx, vy) > STILL_MPS:
                    self.yaw[i] = math.atan2(float(vy), float(vx))
        dt = (state.t_ns - self.prev.t_ns) * 1e-9 if self.prev is not None else 0.0
        rates = [_wrap(y - o) / dt if dt > 0 else 0.0 for y, o in zip(self.yaw, old, strict=True)]
        return list(self.yaw), rates

    def _state(self, key: str, payload: bytes, log_ns: int) -> list[Out]:
        state = WorldState.decode(payload)
        if self.prev is not None and state.tick <= self.prev.tick:
            self.repeated += 1  # a resumed world's first state is the last one its log held: once is enough
            return []
        m, topics = self.m, self.topics
        self.sim_ns = state.t_ns
        yaw, rates = self._yaws(state)
        self.prev = state
        header = m.header(self._stamp(state.t_ns, log_ns))
        out = [Out(topics.robots, ROBOTS, m.PoseArray(
            header=header, poses=[m.pose(x, y, yaw[i]) for i, (x, y) in enumerate(state.pos)]), log_ns)]
        zeros = np.zeros(36, np.float64)
        for i, ((x, y), (vx, vy)) in enumerate(zip(state.pos, state.vel, strict=True)):
            c, s = math.cos(yaw[i]), math.sin(yaw[i])
            out.append(Out(topics.odom(i), ODOM, m.Odometry(
                header=header, child_frame_id=f"robot_{i}",
                pose=m.PoseCov(pose=m.pose(x, y, yaw[i]), covariance=zeros),
                twist=m.TwistCov(twist=m.twist(c * vx + s * vy, -s * vx + c * vy, rates[i]), covariance=zeros)),
                log_ns))
        tx, ty, tvx, tvy = (float(v) for v in state.target)
        moving = math.hypot(tvx, tvy) > STILL_MPS
        out.append(Out(topics.target, TARGET, m.PoseStamped(
            header=header, pose=m.pose(tx, ty, math.atan2(tvy, tvx) if moving else None)), log_ns))
        bucket = state.t_ns // FORMATION_PERIOD_NS
        if bucket != self.formation_bucket:
            self.formation_bucket = bucket
            out.append(Out(topics.formation, FORMATION, self._formation(state, header), log_ns))
        return out

    def _formation(self, state: WorldState, header: Any) -> Any:
        n = int(state.pos.shape[0])
        if len(self.trails) != n:
            self.trails = [[] for _ in range(n)]
        for trail, (x, y) in zip(self.trails, state.pos, strict=True):
            trail.append((float(x), float(y)))
            del trail[:-TRAIL_POINTS]
        tx, ty = float(state.target[0]), float(state.target[1])
        goals = [self.goals.get(i) for i in range(n)]
        known = [g for g in goals if g is not None]
        scale = max((g.radius_m for g in known), default=0.0) or max(
            (math.hypot(float(x) - tx, float(y) - ty) for x, y in state.pos), default=1.0)
        width = min(max(0.005 * scale, 0.02), 5.0)
        markers = []
        if n and len(known) == n:
            pts = formation_points((tx, ty), (float(state.pos[0][0]), float(state.pos[0][1])), known)
            markers.append(self.m.marker(header, "formation", 0, LINE_STRIP, [*pts, pts[0]], width, GREEN))
            markers.append(self.m.marker(header, "goals", 0, SPHERE_LIST, pts, 4 * width, GREEN))
        for i, trail in enumerate(self.trails):
            markers.append(self.m.marker(header, "trails", i, LINE_STRIP, list(trail), width, BLUE))
        return self.m.MarkerArray(markers=markers)
