"""zenform replay over the in-memory bus: every message, in log-time order, with its control.

The real thing over Zenoh is tests/integration/test_logs.py; this is the same Replayer
on MemoryBus, which it now needs nothing beyond (no Zenoh session of its own)."""

from __future__ import annotations

import json
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from protocol import Cmd, Event, Keys, Sense, WorldState
from protocol.bus import MemoryBus
from tests.conftest import wait_until
from zenform.logs.recorder import McapLog
from zenform.logs.replay import CommandsLeft, PuppetRobots, Replayer

KEYS = Keys("rp")
MS = 1_000_000


@pytest.fixture
def log(tmp_path: Path) -> tuple[Path, list[tuple[str, bytes]]]:
    """A small log: 10 ticks of state and two robots' commands, an event, and a viewing channel."""
    path = tmp_path / "small.mcap"
    log = McapLog(path, {"swarm": KEYS.swarm})
    sent = []
    t0 = 1_000 * MS
    for k in range(10):
        state = WorldState(k, k * 10 * MS, np.full((2, 2), float(k)), np.zeros((2, 2)), np.ones(2, bool),
                           (0.0, 0.0, 0.0, 0.0)).encode()
        msgs = [(KEYS.world_state, state)] + [(KEYS.cmd(i), Cmd(k, k * 10 * MS, (k, i), f"{i}.0").encode())
                                              for i in range(2)]
        for j, (topic, payload) in enumerate(msgs):
            log.write(topic, payload, t0 + k * MS + j * 1000)
            sent.append((topic, payload))
        log.write_scene(b"{}", t0 + k * MS, k * 10 * MS)  # /foxglove/scene: not a bus key, never replayed
    event = Event(0, "run_end", "world", None, "", {"summary": {}, "published": {}}).encode()
    log.write(KEYS.events, event, t0 + 10 * MS)
    sent.append((KEYS.events, event))
    log.close()
    return path, sent


def _listen(bus: MemoryBus, expr: str = f"{KEYS.ns}/**") -> list[tuple[str, bytes]]:
    got: list[tuple[str, bytes]] = []
    bus.subscribe(expr, lambda key, payload: got.append((key, payload)))
    return got


@pytest.mark.parametrize("timing", [{"max_speed": True}, {"rate": 50.0}])
def test_every_message_in_log_time_order(log, timing):
    path, sent = log
    bus = MemoryBus()
    got = _listen(bus)
    interval = sys.getswitchinterval()
    stats = Replayer(bus, str(path), wait_subscribers_s=1.0, **timing).run(threading.Event())
    assert got == sent
    assert stats.messages == len(sent) and stats.unmatched_keys == 0 and stats.loops == 1
    assert 0 <= stats.late_p50_ms <= stats.late_p99_ms <= stats.late_max_ms
    assert sys.getswitchinterval() == interval  # the sender's short switch interval does not outlive it


def test_topics_start_and_another_swarm(log):
    path, sent = log
    bus = MemoryBus()
    got = _listen(bus, "zenform/other/**")
    stats = Replayer(bus, str(path), max_speed=True, topics=["zenform/*/world/state"], start_s=0.0045,
                     swarm="other").run(threading.Event())
    states = [p for t, p in sent if t == KEYS.world_state]
    assert got == [("zenform/other/world/state", p) for p in states[5:]] and stats.messages == 5


def test_keys_without_a_subscriber_are_counted(log):
    path, _ = log
    bus = MemoryBus()
    _listen(bus, KEYS.world_state)  # nobody for the commands and the events
    stats = Replayer(bus, str(path), max_speed=True, wait_subscribers_s=0.05).run(threading.Event())
    assert stats.unmatched_keys == 3


def test_pause_step_resume_through_the_control_queryable(log):
    path, sent = log
    bus = MemoryBus()
    got = _listen(bus, KEYS.world_state)
    replayer = Replayer(bus, str(path), max_speed=True, topics=["zenform/*/world/state"], paused=True)
    replayer.serve_control(KEYS)
    control = f"{KEYS.ns}/replay/control"

    def ask(params: str = "", payload: bytes | None = None) -> dict:
        (reply,) = bus.query(control, 1.0, params, payload=payload)
        assert reply[0] == control
        return json.loads(reply[1])

    assert ask(payload=b"status") == {"paused": True, "sent": 0}
    done = threading.Event()
    runner = threading.Thread(target=lambda: (replayer.run(threading.Event()), done.set()), daemon=True)
    runner.start()
    try:
        for _ in range(3):
            ask(payload=b"step")
        assert wait_until(lambda: len(got) == 3, 5) and not done.wait(0.2) and len(got) == 3
        assert ask("cmd=status")["sent"] == 3
        assert ask("cmd=resume")["paused"] is False
        assert done.wait(10) and len(got) == 10
        assert "error" in ask(payload=b"\xff\xfe")
    finally:
        replayer.control.command("quit")
        runner.join(5)


# --- --into-world: the puppets and when they stop --------------------------------------------------

def _sense(bus: MemoryBus, robot: int, tick: int) -> None:
    bus.put(KEYS.sense(robot), Sense(tick, tick * 10 * MS, (1.0, 0.0, 0.0, 0.0)).encode())


def test_puppets_answer_with_the_logged_commands_and_know_when_they_are_used_up(log):
    path, _ = log
    bus = MemoryBus()
    answers = _listen(bus, f"{KEYS.ns}/robot/*/cmd")
    puppets = PuppetRobots(bus, str(path))
    assert puppets.robots == [0, 1]
    for tick in range(10):
        for rid in (0, 1):
            assert not puppets.progress.used_up.is_set()
            _sense(bus, rid, tick)
    assert puppets.answered == 20 and puppets.unknown_ticks == 0
    assert [Cmd.decode(p).u for k, p in answers if k == KEYS.cmd(1)] == [(float(k), 1.0) for k in range(10)]
    assert puppets.progress.used_up.is_set()  # tick 9 was the last logged for both
    assert puppets.wait_done(threading.Event(), grace_s=0.05) == "used up"


def test_puppets_stop_at_the_worlds_run_end_only(log):
    path, _ = log
    bus = MemoryBus()
    puppets = PuppetRobots(bus, str(path))
    stop = threading.Event()
    bus.put(KEYS.events, Event(0, "run_end", "robot", 0, "", {"summary": {}, "published": {}}).encode())
    bus.put(KEYS.events, b"\x00 not an event")
    assert not puppets.run_ended.is_set()
    threading.Timer(0.2, stop.set).start()
    assert puppets.wait_done(stop) == "stopped"
    bus.put(KEYS.events, Event(0, "run_end", "world", None, "", {"summary": {}, "published": {}}).encode())
    assert puppets.wait_done(threading.Event()) == "run_end"
    assert bus.errors == []


def test_commands_left_counts_a_later_tick_and_ignores_strangers():
    left = CommandsLeft({0: [0, 1, 2], 1: [5], 2: []})
    left.asked(7, 100)  # not a logged robot
    left.asked(0, 1)
    assert not left.used_up.is_set()
    left.asked(0, 40)  # a later tick than the last logged one: nothing more to come for robot 0
    left.asked(1, 5)
    assert left.used_up.is_set()
    assert CommandsLeft({}).used_up.is_set() and CommandsLeft({3: []}).used_up.is_set()
