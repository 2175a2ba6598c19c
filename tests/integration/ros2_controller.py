"""The ROS 2 controller of tests/integration/test_ros2_controller.py, written against zenoh-ros2-sdk
(ROBOTIS's independent, pure-Python rmw_zenoh implementation), as a ROS 2 user would write one.

Run as a process: `ros2_controller.py MSGDIR PORT DOMAIN OUT SLOTS [FAULT ...]`. MSGDIR holds the
.msg files (zenform_msgs' as shipped, the standard ones written from rosbags' Jazzy store): the
SDK reads them and computes the type hashes itself. For each slot of SLOTS (e.g. `0,1,2,3`) it
subscribes to /zenform/robot_<i>/sense (zenform_msgs/msg/Sense), turns each message back into a
zenform Sense and Goal, runs the law (`agents.models.controller(goal)`, the one zenform's own robots
run, with its state) and publishes the command as a geometry_msgs/msg/Twist on
/zenform/robot_<i>/cmd_vel. It writes OUT.ready once its endpoints are declared, and on SIGTERM
the type hashes, what it received and published, as JSON to OUT.

FAULTs, each `kind:slot:tick`: `nan` publishes a Twist of NaN before the good one for that tick;
`huge` publishes a Twist of 1e13 m/s instead of it; `junk:slot:0` publishes a Twist of 7 m/s on
that slot's cmd_vel at every tick of the controlled slots (a slot this process does not serve).
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
from pathlib import Path

msgdir, port, domain, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4])
slots = [int(s) for s in sys.argv[5].split(",")]
faults = [(k, int(s), int(t)) for k, s, t in (f.split(":") for f in sys.argv[6:])]

from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber, get_registry  # noqa: E402
from zenoh_ros2_sdk.session import ZenohSession  # noqa: E402

from agents.law import initial_state  # noqa: E402
from agents.models import controller  # noqa: E402
from protocol import Goal, Sense  # noqa: E402
from zenform.ros2.controller import SENSE, sense_message, serialize  # noqa: E402  (warm-up bytes only)

get_registry(msgdir)
lock = threading.Lock()
state = {i: initial_state() for i in slots}
received = {i: 0 for i in slots}
published = {i: 0 for i in slots}
ticks: dict[int, list[int]] = {i: [] for i in slots}
stop = threading.Event()
GOAL_FLOATS = ("radius_m", "gap_next_rad", "gap_prev_rad", "k_r", "k_theta", "k_w", "omega0_rad_s", "dob_tau_s",
               "max_speed_mps", "eps_rho_m", "offset_m", "model_max_speed_mps", "max_turn_rate_rad_s",
               "max_accel_mps2", "inner_gain_per_s")


def to_zenform(msg) -> tuple[Sense, Goal]:
    """A zenform_msgs/msg/Sense as the Sense and Goal zenform's law takes."""
    def vec(flag: bool, values) -> tuple[float, ...] | None:
        return tuple(float(v) for v in values) if flag else None

    g = msg.goal
    goal = Goal(seq=int(g.seq), t_ns=0, feedforward=g.feedforward, model=g.model,
                **{name: float(getattr(g, name)) for name in GOAL_FLOATS})
    t_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    sense = Sense(tick=int(msg.tick), t_ns=t_ns, target=vec(True, msg.target), next=vec(msg.has_next, msg.next),
                  prev=vec(msg.has_prev, msg.prev), target_vel=vec(msg.has_target_vel, msg.target_vel),
                  heading=float(msg.heading) if msg.has_heading else None, vel=vec(msg.has_vel, msg.vel))
    return sense, goal


session = ZenohSession.get_instance("127.0.0.1", port)
# The types registered and their CDR code built before any endpoint is declared (the robots wait for
# those): the first tick's round trip must not pay for it, or it can miss the lockstep deadline.
for msgtype in ("zenform_msgs/msg/Sense", "geometry_msgs/msg/Twist"):
    session.register_message_type(None, msgtype)
_V = session.store.types["geometry_msgs/msg/Vector3"]
session.store.deserialize_cdr(session.store.serialize_cdr(session.store.types["geometry_msgs/msg/Twist"](
    linear=_V(x=0.0, y=0.0, z=0.0), angular=_V(x=0.0, y=0.0, z=0.0)), "geometry_msgs/msg/Twist"),
    "geometry_msgs/msg/Twist")
_warm = Goal(seq=0, t_ns=0, radius_m=1.0, gap_next_rad=1.0, gap_prev_rad=1.0)  # bytes to decode once, nothing more
to_zenform(session.store.deserialize_cdr(serialize(sense_message(Sense(0, 0, (0.0,) * 4), _warm), SENSE), SENSE))
pubs: dict[int, ROS2Publisher] = {}
subs = []
Vector3 = None


def twist(pub: ROS2Publisher, x: float, y: float, wz: float = 0.0) -> None:
    pub.publish(linear=Vector3(x=x, y=y, z=0.0), angular=Vector3(x=0.0, y=0.0, z=wz))


def on_sense(slot: int, msg) -> None:
    sense, goal = to_zenform(msg)
    with lock:
        received[slot] += 1
        ticks[slot].append(sense.tick)
        u, state[slot] = controller(goal)(sense, goal, state[slot])
        pub = pubs[slot]
        for kind, s, tick in faults:
            if kind == "junk":
                twist(pubs[s], 7.0, 7.0)
            elif s == slot and tick == sense.tick and kind == "nan":
                twist(pub, math.nan, 0.0)
            elif s == slot and tick == sense.tick and kind == "huge":
                twist(pub, 1e13, 0.0)
                return
        if goal.model == "unicycle":
            twist(pub, u[0], 0.0, u[1])  # ROS's differential-drive convention: (v, ω)
        else:
            twist(pub, u[0], u[1])
        published[slot] += 1


for i in [*slots, *(s for k, s, _ in faults if k == "junk")]:
    pubs[i] = ROS2Publisher(f"/zenform/robot_{i}/cmd_vel", "geometry_msgs/msg/Twist", domain_id=domain,
                            router_port=port, node_name=f"law_{i}")
Vector3 = session.store.types["geometry_msgs/msg/Vector3"]
for i in slots:
    subs.append(ROS2Subscriber(f"/zenform/robot_{i}/sense", "zenform_msgs/msg/Sense",
                               lambda m, i=i: on_sense(i, m), domain_id=domain, router_port=port,
                               node_name=f"law_{i}"))
signal.signal(signal.SIGTERM, lambda *_: stop.set())
out.with_suffix(".ready").write_text("ready")
stop.wait(600)
with lock:
    out.write_text(json.dumps({"sense_hash": subs[0].type_hash, "twist_hash": pubs[slots[0]].type_hash,
                               "received": received, "published": published, "ticks": ticks}))
for sub in subs:
    sub.close()
for pub in pubs.values():
    pub.close()
session.close()
