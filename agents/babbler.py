"""A babbling robot, for fault injection: garbage, NaN and other robots' commands on the bus.

It is what a robot with corrupted memory or a confused id looks like from outside:
it publishes, at a steady rate, undecodable bytes and non-finite commands on its own
`cmd` key, and well-formed commands (with its own incarnation) on every other
robot's `cmd` key. The world must reject all of it without letting it move anyone.
"""

from __future__ import annotations

import secrets
import threading

import msgpack

from protocol import Cmd, Keys
from protocol.bus import Bus


def babble(bus: Bus, keys: Keys, robot_id: int, stop: threading.Event, rate_hz: float = 200.0,
           robots: int = 64) -> int:
    """Publish until `stop`; returns how many messages went out."""
    inc = "babbler-" + secrets.token_hex(4)
    own = bus.publisher(keys.cmd(robot_id))
    others = [bus.publisher(keys.cmd(i)) for i in range(robots) if i != robot_id]
    # Babble only once the world's subscription is known here: a declared Zenoh publisher drops
    # at the source what nobody subscribes to, and every message sent should reach the world.
    for _ in range(200):
        if own.matching or stop.wait(0.01):
            break
    sent = 0
    tick = 0
    while not stop.wait(1.0 / rate_hz):
        tick += 1
        kind = tick % 4
        if kind == 0:
            own.put(secrets.token_bytes(24))
        elif kind == 1:
            own.put(msgpack.packb({"v": 1, "tick": tick, "t_ns": 0, "u": [float("nan"), 1e308 * 10]}))
        elif kind == 2:
            own.put(msgpack.packb({"v": 7, "tick": "soon", "u": "fast"}))
        else:
            for pub in others:
                pub.put(Cmd(tick, 0, (50.0, -50.0), inc).encode())
            sent += len(others) - 1
        sent += 1
    return sent
