"""The robot's bus logic on the in-memory bus: own keys only, one command per valid sense."""

from __future__ import annotations

import dataclasses

import msgpack

from agents.robot import RobotNode
from protocol import Cmd, Event, Goal, Keys, Sense
from protocol.bus import MemoryBus

KEYS = Keys("unit")


def _goal_server(bus: MemoryBus, goal: Goal) -> None:
    """The world's side: answers robot 2's request and grants it incarnation "2.0"."""
    def answer(key: str, params: str):
        assert params.startswith("nonce=")
        return dataclasses.replace(goal, holder="2.0").encode() if key == KEYS.goal(2) else None

    bus.serve(KEYS.all_goals, answer)


def _sense(tick: int) -> bytes:
    return Sense(tick, tick * 10_000_000, (-100.0, 0.0, 0.0, 0.0), (10.0, 50.0, 0.0, 0.0),
                 (10.0, -50.0, 0.0, 0.0), (0.0, 0.0)).encode()


def test_robot_fetches_goal_and_answers_each_sense():
    bus = MemoryBus()
    _goal_server(bus, Goal(0, 0, 100.0, 0.7, 0.7))
    cmds: list[Cmd] = []
    bus.subscribe(KEYS.cmd(2), lambda k, p: cmds.append(Cmd.decode(p)))
    node = RobotNode(bus, KEYS, 2)
    assert KEYS.alive_robot(2) in bus.tokens
    bus.put(KEYS.sense(2), _sense(0))  # before the goal: nothing to do yet
    assert cmds == [] and node.senses_without_goal == 1
    assert node.fetch_goal()
    # ... and once the goal is here, that sense is answered: the world granted the slot when it
    # answered, so the sense of the tick it then waits for may have overtaken the answer.
    assert [c.tick for c in cmds] == [0]
    for tick in range(1, 3):
        bus.put(KEYS.sense(2), _sense(tick))
    assert [c.tick for c in cmds] == [0, 1, 2]
    assert all(c.t_ns == c.tick * 10_000_000 and c.inc == "2.0" for c in cmds)
    subscribed = {expr for expr, _ in bus.subs if expr != KEYS.cmd(2)}
    assert subscribed == {KEYS.sense(2), KEYS.goal(2)}  # nothing about other robots


def test_robot_rejects_bad_sense_and_keeps_going():
    bus = MemoryBus()
    _goal_server(bus, Goal(0, 0, 100.0, 0.7, 0.7))
    cmds, events = [], []
    bus.subscribe(KEYS.cmd(2), lambda k, p: cmds.append(p))
    bus.subscribe(KEYS.events, lambda k, p: events.append(Event.decode(p)))
    node = RobotNode(bus, KEYS, 2)
    node.fetch_goal()
    bad = msgpack.unpackb(_sense(1))
    bad["target"][0] = float("nan")
    for payload in (b"\xff\x00garbage", msgpack.packb(bad), msgpack.packb({**bad, "v": 99}),
                    msgpack.packb({**bad, "tick": "one"})):
        bus.put(KEYS.sense(2), payload)
    assert cmds == []
    assert node.events.rejected == 4
    assert [e.kind for e in events] == ["rejected_message"] * 4
    assert "sense.target[0]: not finite" in events[1].detail
    bus.put(KEYS.sense(2), _sense(2))
    assert len(cmds) == 1


def test_newer_goal_replaces_older_only():
    bus = MemoryBus()
    node = RobotNode(bus, KEYS, 2)
    bus.put(KEYS.goal(2), Goal(2, 0, 80.0, 0.7, 0.7).encode())
    bus.put(KEYS.goal(2), Goal(1, 0, 90.0, 0.7, 0.7).encode())
    assert node.goal is not None and node.goal.radius_m == 80.0
    node.close()
    assert any(k == KEYS.events and Event.decode(p).kind == "robot_exit" for k, p in bus.log)
