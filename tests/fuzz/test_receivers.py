"""Every receiver, fuzzed through its real bus-facing object over the in-memory bus.

For each subscription callback and queryable handler: no exception escapes, a message
the protocol refuses (messages.py, `is_bad`) changes nothing and is counted once and
announced, and a valid message after it is still applied (the receiver did not wedge).
The number of generated cases per receiver is printed at the end of the session
(tests/fuzz/conftest.py).
"""

from __future__ import annotations

import dataclasses
import json
import math
import string

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.robot import RobotNode
from protocol import Cmd, Event, Goal, Keys, ProtocolError, Sense, WorldState
from protocol.bus import ErrorReply, EventLog, MemoryBus
from protocol.control import (
    FaultPlanAccepted,
    GoalRefusal,
    Refusal,
    SensingRequest,
)
from protocol.messages import MAX_MAGNITUDE
from tests.conftest import SCENARIOS
from tests.fuzz import CASES
from tests.fuzz.payloads import (
    ID_CHUNKS,
    cmd_messages,
    event_messages,
    fault_plans,
    fuzz_settings,
    goal_messages,
    is_bad,
    payloads,
    sense_messages,
)
from world.node.inbox import LatestInbox, LockstepInbox
from world.node.process import WorldNode
from world.scenario.file import load_scenario

KEYS = Keys("fuzz")
SCENARIO = load_scenario(SCENARIOS / "uniform_circle.toml")
N = SCENARIO.count
GOAL = Goal(0, 0, 100.0, 0.7, 0.7)


def _new_entries(bus: MemoryBus, since: int) -> list[tuple[str, bytes]]:
    return bus.log[since:]


def _only_rejection_events(entries: list[tuple[str, bytes]]) -> None:
    """A bad message may make its receiver publish an announcement, and nothing else."""
    for key, payload in entries:
        assert key == KEYS.events, f"published on {key} after a bad message"
        assert Event.decode(payload).kind == "rejected_message"


def _finite_message(msg) -> None:
    """What any accepted message guarantees: every number finite and within MAX_MAGNITUDE."""
    def walk(value):
        if isinstance(value, float):
            assert math.isfinite(value) and abs(value) <= MAX_MAGNITUDE
        elif isinstance(value, (tuple, list)):
            for item in value:
                walk(item)
    for name in msg.__slots__ if hasattr(msg, "__slots__") else vars(msg):
        walk(getattr(msg, name))


# --- the robot: _on_sense, _on_goal (put), the goal query's reply ------------------------------

def _robot(reply: bytes | None = None) -> tuple[MemoryBus, RobotNode]:
    bus = MemoryBus()
    answer = dataclasses.replace(GOAL, holder="2.0").encode() if reply is None else reply
    bus.serve(KEYS.all_goals, lambda key, params: answer if key == KEYS.goal(2) else None)
    return bus, RobotNode(bus, KEYS, 2)


def _sense(tick: int) -> bytes:
    return Sense(tick, tick * 10_000_000, (-100.0, 0.0, 0.0, 0.0), (10.0, 50.0, 0.0, 0.0),
                 (10.0, -50.0, 0.0, 0.0), (0.0, 0.0)).encode()


def _robot_snapshot(node: RobotNode) -> tuple:
    return (node.state, node.goal, node.incarnation, node.cmds_published, node.senses_without_goal)


@fuzz_settings(250)
@given(payloads("sense", sense_messages()))
def test_robot_sense_receiver(payload):
    CASES["robot _on_sense"] += 1
    bus, node = _robot()
    assert node.fetch_goal()
    bus.put(KEYS.sense(2), _sense(1))
    before, mark, rejected = _robot_snapshot(node), len(bus.log), node.events.rejected
    bus.put(KEYS.sense(2), payload)
    if is_bad("sense", payload):
        assert _robot_snapshot(node) == before
        assert node.events.rejected == rejected + 1
        _only_rejection_events(_new_entries(bus, mark + 1))
    else:
        cmds = [p for k, p in _new_entries(bus, mark + 1) if k == KEYS.cmd(2)]
        assert len(cmds) == 1 and node.events.rejected == rejected
        cmd = Cmd.decode(cmds[0])  # what the robot says is itself a valid message
        assert cmd.inc == "2.0" and cmd.tick == Sense.decode(payload).tick
    published = node.cmds_published
    bus.put(KEYS.sense(2), _sense(10_001))
    assert node.cmds_published == published + 1  # not wedged


@fuzz_settings(200)
@given(payloads("goal", goal_messages()))
def test_robot_goal_receiver(payload):
    CASES["robot _on_goal (put)"] += 1
    bus, node = _robot()
    assert node.fetch_goal()
    before, mark, rejected = _robot_snapshot(node), len(bus.log), node.events.rejected
    bus.put(KEYS.goal(2), payload)
    if is_bad("goal", payload):
        assert _robot_snapshot(node) == before and node.events.rejected == rejected + 1
        _only_rejection_events(_new_entries(bus, mark + 1))
    else:
        goal = Goal.decode(payload)
        _finite_message(goal)
        assert node.goal == (goal if goal.seq >= GOAL.seq else GOAL)
        assert node.incarnation == "2.0"  # a put never moves the slot: only the world's reply does
    published = node.cmds_published
    bus.put(KEYS.sense(2), _sense(3))
    assert node.cmds_published == published + 1


@fuzz_settings(200)
@given(payloads("goal", goal_messages()))
def test_robot_goal_reply_receiver(payload):
    CASES["robot goal query reply"] += 1
    bus, node = _robot(reply=payload)
    got = node.fetch_goal()
    if is_bad("goal", payload):
        assert not got and node.goal is None and node.incarnation == "" and node.events.rejected == 1
    else:
        goal = Goal.decode(payload)
        assert got == bool(goal.holder) and node.goal == goal
    # The world answers properly next time: the robot takes it.
    bus.queryables.clear()
    bus.serve(KEYS.all_goals, lambda key, params: dataclasses.replace(GOAL, holder="2.1", seq=10**6).encode())
    if not node.incarnation:
        assert node.fetch_goal() and node.incarnation == "2.1"


refusals = st.builds(GoalRefusal, st.integers(0, 20), st.text(string.printable.strip(), min_size=1, max_size=40))
# A refusal's bytes, or a goal's: as a reply error, either is only ever decoded as a refusal.
REFUSAL_PAYLOADS = st.one_of(payloads("goal_refusal", refusals), goal_messages().map(lambda g: g.encode()))


@fuzz_settings(200)
@given(REFUSAL_PAYLOADS)
def test_robot_goal_reply_error_receiver(payload):
    """A reply error is a refusal or nothing: a good one ends the robot with its reason (BadInput,
    exit 2), a bad one is counted and the robot asks again; its bytes are never taken for a goal."""
    from protocol.errors import BadInput

    CASES["robot goal query reply error"] += 1
    bus = MemoryBus()
    bus.serve(KEYS.all_goals, lambda key, params: ErrorReply(payload) if key == KEYS.goal(2) else None)
    node = RobotNode(bus, KEYS, 2)
    if is_bad("goal_refusal", payload):
        assert not node.fetch_goal() and node.goal is None and node.events.rejected == 1
    else:
        with pytest.raises(BadInput) as err:
            node.fetch_goal()
        assert str(err.value) == GoalRefusal.decode(payload).reason[:200] and node.goal is None


def test_robot_flood_is_counted_exactly_and_announced_at_a_bounded_rate(monkeypatch):
    CASES["robot _on_sense (flood)"] += 10_000
    monkeypatch.setattr("protocol.bus.time.monotonic", lambda: 1000.0)  # one budget window
    bus, node = _robot()
    node.fetch_goal()
    for i in range(10_000):
        bus.put(KEYS.sense(2), b"\xc1" + i.to_bytes(4, "little"))
    events = [Event.decode(p) for k, p in bus.log if k == KEYS.events]
    assert node.events.rejected == 10_000
    assert len(events) == 20  # EventLog's budget: 20 announcements a second
    node.events.flush_rejections()
    events = [Event.decode(p) for k, p in bus.log if k == KEYS.events]
    assert len(events) == 21 and sum(e.data["count"] for e in events) == 10_000  # every one accounted for
    assert node.cmds_published == 0
    bus.put(KEYS.sense(2), _sense(1))
    assert node.cmds_published == 1


# --- the world: _on_cmd, _on_event, _on_goal_query, _on_fault_query, _on_liveliness -------------

def _world(mode: str = "lockstep") -> tuple[MemoryBus, WorldNode]:
    bus = MemoryBus()
    w = WorldNode(bus, KEYS, dataclasses.replace(SCENARIO, mode=mode))
    for i in range(N):
        bus.declare_token(KEYS.alive_robot(i))
        w.on_goal_query(KEYS.goal(i), f"nonce=n{i}")  # robot i holds slot i as process "i.0"
    w.inbox.open(5, set(range(N)))
    return bus, w


def _world_snapshot(w: WorldNode) -> tuple:
    inbox, slots = w.inbox, w.slots
    lockstep = (sorted(inbox.waiting), dict(inbox.received), sorted(inbox.abandoned)) if isinstance(
        inbox, LockstepInbox) else ()
    latest = dict(inbox.latest) if isinstance(inbox, LatestInbox) else {}
    return (inbox.tick, lockstep, latest, dict(slots.incarnation), slots.ready_mask().tolist(),
            w.counters.late_commands, slots.alive.tolist(), slots.goal_delivered.tolist(), len(slots.ready),
            w.counters.robot_rejections, len(w.schedule.pending), w.sim.u.tolist())


def _step_world(w: WorldNode) -> None:
    """Integrate what the world accepted: its truth and what it publishes stay valid messages."""
    sim = w.sim
    tick = sim.observe(5)
    sim.apply_commands(tick, dict(w.inbox.received) if isinstance(w.inbox, LockstepInbox) else {})
    sim.advance(tick)
    tick = sim.observe(6)
    assert np.isfinite(sim.pos).all()
    WorldState.decode(WorldState(6, tick.t_ns, sim.pos, tick.vel, sim.alive, (0.0, 0.0, 0.0, 0.0)).encode())
    for delivered in sim.senses(tick):
        for sense in delivered:
            Sense.decode(sense.encode())


@st.composite
def cmd_for_world(draw):
    """A key (mostly a real robot's, sometimes a near miss) and a payload for it."""
    rid = draw(st.integers(0, N - 1))
    chunk = draw(st.one_of(st.just(str(rid)), st.just(str(rid)), ID_CHUNKS))
    inc = st.sampled_from([f"{rid}.0", f"{rid}.0", f"{rid}.1", "", f"{(rid + 1) % N}.0", "x" * 65])
    valid = st.builds(Cmd, st.integers(0, 7), st.integers(0, 10**9), st.tuples(
        st.floats(-200, 200), st.floats(-200, 200)), inc)
    return f"{KEYS.ns}/robot/{chunk}/cmd", draw(payloads("cmd", valid))


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@fuzz_settings(300)
@given(case=cmd_for_world())
def test_world_cmd_receiver(mode, case):
    CASES[f"world _on_cmd ({mode})"] += 1
    key, payload = case
    bus, w = _world(mode)
    before, mark, rejected = _world_snapshot(w), len(bus.log), w.events.rejected
    w.on_cmd(key, payload)  # as Zenoh delivers it; the key need not be one we would publish
    rk = KEYS.robot_of(key)
    rid = rk[0] if rk is not None and rk[0] < N else None
    cmd = None if rid is None or is_bad("cmd", payload) else Cmd.decode(payload)
    usable = cmd is not None and cmd.inc == f"{rid}.0" and cmd.tick <= 5
    if not usable:
        assert _world_snapshot(w) == before
        assert w.events.rejected == rejected + 1
        _only_rejection_events(_new_entries(bus, mark))
    else:
        _finite_message(cmd)
        assert w.events.rejected == rejected
        if mode == "lockstep" and cmd.tick == 5:
            assert w.inbox.received == {rid: cmd.u} and rid not in w.inbox.waiting
        elif mode == "realtime":
            assert w.inbox.latest[rid][:2] == (cmd.tick, cmd.u)
        else:
            assert w.counters.late_commands == before[5] + 1 and w.inbox.received == {}
    _step_world(w)
    # A robot's proper command after it is still taken.
    good = 1 if rid != 1 else 2  # not the robot just commanded: its tick-5 command may already be held
    w.on_cmd(KEYS.cmd(good), Cmd(5, 0, (1.0, 2.0), f"{good}.0").encode())
    if mode == "lockstep":
        assert w.inbox.received.get(good) == (1.0, 2.0)
    else:
        assert w.inbox.latest[good][:2] == (5, (1.0, 2.0))


@fuzz_settings(300)
@given(payloads("event", event_messages()))
def test_world_event_receiver(payload):
    CASES["world _on_event"] += 1
    bus, w = _world()
    before, mark, rejected = _world_snapshot(w), len(bus.log), w.events.rejected
    bus.put(KEYS.events, payload)
    if is_bad("event", payload):
        assert _world_snapshot(w) == before and w.events.rejected == rejected + 1
        _only_rejection_events(_new_entries(bus, mark + 1))
    else:
        ev = Event.decode(payload)
        count = ev.data.get("count", 1)
        counted = (ev.kind == "rejected_message" and ev.source != "world" and isinstance(count, int)
                   and not isinstance(count, bool) and 0 < count < 1 << 40)
        assert w.counters.robot_rejections == (count if counted else 0)
        assert w.events.rejected == rejected


GOAL_KEYS = st.one_of(
    st.integers(0, N - 1).map(KEYS.goal), ID_CHUNKS.map(lambda c: f"{KEYS.ns}/robot/{c}/goal"),
    st.sampled_from([KEYS.all_goals, f"{KEYS.ns}/robot/**", f"{KEYS.ns}/robot/3/goal/x", "zenform/other/robot/1/goal",
                     f"{KEYS.ns}/robot/3/goal?nonce=1"]))
PARAMS = st.one_of(
    st.text(max_size=40), st.text(string.printable, max_size=40).map(lambda t: "nonce=" + t),
    st.lists(st.text("=;nonce" + string.ascii_letters, max_size=8), max_size=6).map(";".join),
    st.sampled_from(["", "nonce", "nonce=", "=", ";;;", "nonce=a;nonce=b", "nonce=" + "x" * 100_000]))


@fuzz_settings(300)
@given(GOAL_KEYS, PARAMS)
def test_world_goal_queryable(key, params):
    CASES["world _on_goal_query"] += 1
    bus, w = _world()
    incarnation = dict(w.slots.incarnation)
    answer = w.on_goal_query(key, params)
    rk = KEYS.robot_of(key.split("?", 1)[0])
    if rk is not None and rk[1] == "goal" and rk[0] < N:
        goal = Goal.decode(answer)
        assert goal.holder == w.slots.incarnation[rk[0]]
        others = {i: v for i, v in w.slots.incarnation.items() if i != rk[0]}
        assert others == {i: v for i, v in incarnation.items() if i != rk[0]}
    elif key == KEYS.all_goals:
        assert [Goal.decode(p) for _, p in answer] == w.sim.goals
    else:
        assert answer is None and w.slots.incarnation == incarnation


FAULT_FIELDS = {
    "kind": st.sampled_from(["delay", "drop", "burst", "duplicate", "reorder", "noise", "bias", "blackout",
                             "partition", "kill", "freeze", "restart", "babble", "gremlin"]),
    "start_s": st.one_of(st.floats(0, 2), st.sampled_from([-1, 1e308, 2**64 - 1, "1", None, [1]])),
    "end_s": st.one_of(st.floats(0, 5), st.sampled_from([0, 1e308, None, "x"])),
    "robots": st.one_of(st.lists(st.integers(-2, 12), max_size=4), st.sampled_from(
        ["all", "0-4", "0-99999999999", "3", "x", "", "5-2", [True], [1.0], {}, 2**64 - 1])),
    "delay_ms": st.one_of(st.floats(0, 500), st.sampled_from([1e308, -1, 1e9, 1e12, float("inf")])),
    "jitter_ms": st.one_of(st.floats(0, 50), st.sampled_from([1e308, 1e200, 1e12, -1])),
    "probability": st.one_of(st.floats(0, 1), st.sampled_from([2, -0.1, 1e308])),
    "burst_ticks": st.one_of(st.floats(1, 10), st.sampled_from([0, 1e308, 2**63])),
    "std_m": st.one_of(st.floats(0, 5), st.sampled_from([1e308, 1e200, -1])),
    "std_mps": st.one_of(st.floats(0, 5), st.sampled_from([1e308, -1])),
    "bias_m": st.one_of(st.lists(st.floats(-5, 5), min_size=2, max_size=2), st.sampled_from([[1e308, 1e308], [1], "x"])),
    "link": st.sampled_from(["sense", "cmd", "both", 3]),
    "side": st.sampled_from(["next", "prev", "both", "left"]),
    "extra": st.integers(-(2**63), 2**64 - 1),
}
fault_tables = st.fixed_dictionaries({"kind": FAULT_FIELDS["kind"]},
                                     optional={k: v for k, v in FAULT_FIELDS.items() if k != "kind"})
# What can arrive as a chaos plan: near-valid plans, random bytes and maps, nothing at all.
FAULT_PAYLOADS = st.one_of(payloads("fault_plan", fault_plans(fault_tables)), st.none(),
                           st.sampled_from([msgpack.packb({"v": 1, "faults": [[[[[[[[1]]]]]]]]}),
                                            msgpack.packb({"v": 1, "faults": [{"kind": "drop"}] * 5000})]))


@fuzz_settings(300)
@given(FAULT_PAYLOADS)
def test_world_fault_queryable(payload):
    CASES["world _on_fault_query"] += 1
    bus, w = _world()
    before, rejected = _world_snapshot(w), w.events.rejected
    answer = w.on_fault_query(f"{KEYS.ns}/world/faults", "", payload)
    if isinstance(answer, ErrorReply):  # a reply error: one line that says why
        refusal = Refusal.decode(answer.payload)
        assert "\n" not in refusal.reason
        assert _world_snapshot(w) == before and w.events.rejected == rejected + 1
        return
    accepted = FaultPlanAccepted.decode(answer)
    assert len(w.schedule.pending) == len(accepted.accepted) == len(accepted.indices)
    # What was accepted must run: every fault active for a few ticks of the real world loop.
    for k in range(0, 600, 50):
        w.fault_windows(k / SCENARIO.tick_hz)
        tick = w.sim.observe(k)
        w.sim.senses(tick)
        w.sim.apply_commands(tick, {i: (0.0, 0.0) for i in range(N)})
        w.sim.advance(tick)
    assert np.isfinite(w.sim.pos).all()


ALIVE_KEYS = st.one_of(
    st.integers(0, N + 2).map(KEYS.alive_robot), ID_CHUNKS.map(lambda c: f"{KEYS.ns}/alive/robot/{c}"),
    st.sampled_from([KEYS.alive_world, KEYS.alive_recorder, f"{KEYS.ns}/alive/robot", f"{KEYS.ns}/alive/x/1",
                     "zenform/other/alive/robot/1"]))


@fuzz_settings(300)
@given(st.lists(st.tuples(ALIVE_KEYS, st.booleans()), min_size=1, max_size=6))
def test_world_liveliness_watcher(changes):
    CASES["world _on_liveliness"] += 1
    bus, w = _world()
    expected = w.slots.alive.copy()
    for key, alive in changes:
        w.on_liveliness(key, alive)
        rk = KEYS.robot_of(key)
        if rk is not None and rk[1] == "alive" and rk[0] < N:
            expected[rk[0]] = alive
    assert w.slots.alive.tolist() == expected.tolist()
    assert set(w.inbox.waiting) <= {i for i in range(N) if expected[i]}


# --- zenform monitor: SwarmView ------------------------------------------------------------------

def _state(n: int) -> bytes:
    rng = np.random.default_rng(n)
    return WorldState(3, 30, rng.normal(size=(n, 2)) * 100, rng.normal(size=(n, 2)), np.ones(n, bool),
                      (0.0, 0.0, 0.0, 0.0)).encode()


@st.composite
def world_states(draw):
    return WorldState.decode(_state(draw(st.integers(0, 12))))


@fuzz_settings(120)
@given(st.lists(st.one_of(
    st.tuples(st.just("state"), st.just(KEYS.world_state), payloads("world_state", world_states())),
    st.tuples(st.just("cmd"), ID_CHUNKS.map(lambda c: f"{KEYS.ns}/robot/{c}/cmd"), payloads("cmd", cmd_messages())),
    st.tuples(st.just("event"), st.just(KEYS.events), payloads("event", event_messages())),
    st.tuples(st.just("goal"), ID_CHUNKS.map(lambda c: f"{KEYS.ns}/robot/{c}/goal"), payloads("goal", goal_messages())),
    st.tuples(st.just("alive"), ALIVE_KEYS, st.booleans()),
), min_size=1, max_size=8))
def test_monitor_view(messages):
    from zenform.monitor import SwarmView

    CASES["monitor SwarmView"] += 1
    bus = MemoryBus()
    view = SwarmView(bus, KEYS)
    for i in range(9):
        bus.put(KEYS.goal(i), GOAL.encode())
    bus.put(KEYS.world_state, _state(9))
    for what, key, payload in messages:
        if what == "alive":
            view._on_alive(key, payload)
            continue
        state, rejected = view.state, view.counts["rejected"]
        bus.put(key, payload)  # through the monitor's own subscriptions, decoded at the wire
        if what == "state" and is_bad("world_state", payload):
            assert view.state is state and view.counts["rejected"] == rejected + 1
        view.frame()  # what the user sees must draw whatever arrived
    assert all(isinstance(line, str) for line in view.frame())
    assert bus.errors == []


# --- zenform chaos: the events it acts on ---------------------------------------------------------

@fuzz_settings(200)
@given(payloads("event", event_messages()))
def test_chaos_event_receiver(payload):
    from zenform.host.chaos import ProcessActions

    CASES["chaos on_event"] += 1
    # A swarm name no process has: a fault it acts on finds no local process to signal.
    actions = ProcessActions(Keys("fuzz-none-" + "x" * 20), [], {0: {"kind": "freeze", "robots": [1]}})
    bus = MemoryBus()
    actions.listen(bus)
    bus.put(actions.keys.events, payload)
    if is_bad("event", payload):
        assert actions.log == [] and 0 in actions.pending
    assert bus.errors == []


# --- zenform replay: the control queryable and the puppet robots ---------------------------------

@fuzz_settings(200)
@given(st.text(max_size=80), st.none() | st.binary(max_size=200) | st.sampled_from([b"pause", b"step", b"\xff\xfe"]))
def test_replay_control_queryable(cmd, payload):
    from zenform.logs.replay import Control

    CASES["replay control queryable"] += 1
    control = Control(paused=False)
    answer = json.loads(control.answer(cmd, payload))
    assert set(answer) in ({"paused", "sent"}, {"error"})


@fuzz_settings(300)
@given(st.one_of(st.integers(0, 3).map(KEYS.sense), ID_CHUNKS.map(lambda c: f"{KEYS.ns}/robot/{c}/sense")),
       payloads("sense", sense_messages()))
def test_puppet_robots_sense_receiver(key, payload):
    from zenform.logs.replay import CommandsLeft, PuppetRobots

    CASES["replay PuppetRobots _on_sense"] += 1
    bus = MemoryBus()
    puppets = PuppetRobots.__new__(PuppetRobots)  # as loaded from a log of robots 0-3
    puppets.keys, puppets.robots, puppets.bus = KEYS, [0, 1, 2, 3], bus
    puppets.commands = {(rid, tick): (float(tick), float(rid)) for rid in range(4) for tick in range(0, 10_001, 7)}
    puppets.answered = puppets.unknown_ticks = 0
    puppets.incarnation = {rid: f"{rid}.0" for rid in range(4)}
    puppets._pubs = {rid: bus.publisher(KEYS.cmd(rid)) for rid in range(4)}
    puppets.progress = CommandsLeft({rid: [10_000] for rid in range(4)})
    # Every sense key to the puppets' receiver, so it sees near-miss ids too.
    bus.subscribe_typed(f"{KEYS.ns}/robot/*/sense", Sense.decode, puppets._on_sense, lambda key, err: None)
    bus.put(key, payload)
    assert bus.errors == []
    rk = KEYS.robot_of(key)
    if is_bad("sense", payload) or rk is None or rk[0] not in puppets._pubs:
        assert bus.log == [(key, payload)] and puppets.answered == 0
    else:
        assert puppets.answered + puppets.unknown_ticks == 1
        for _, p in bus.log[1:]:
            Cmd.decode(p)


# --- the decoders themselves: what "accepted" guarantees ------------------------------------------

@pytest.mark.parametrize(("kind", "valid"), [("sense", sense_messages()), ("cmd", cmd_messages()),
                                             ("goal", goal_messages()), ("event", event_messages())])
@fuzz_settings(150)
@given(data=st.data())
def test_accepted_messages_are_sane(kind, valid, data):
    from protocol import DECODERS
    from protocol.messages import MAX_BYTES

    CASES[f"decode {kind}"] += 1
    payload = data.draw(payloads(kind, valid))
    try:
        msg = DECODERS[kind](payload)
    except ProtocolError as err:
        assert "\n" not in str(err) and str(err).startswith(kind)
        return
    assert len(payload) <= MAX_BYTES[kind]
    _finite_message(msg)
    for name in ("tick", "t_ns", "seq"):
        if hasattr(msg, name):
            assert 0 <= getattr(msg, name) < 1 << 63


# --- regressions: the cases the fuzzing found ----------------------------------------------------

@pytest.mark.parametrize("chunk", ["²", "9" * 5000, "03", "٣"])
def test_regression_robot_id_chunks_that_str_isdigit_accepts(chunk):
    # "²".isdigit() is True and int("²") raises; int("9" * 5000) raises (Python's digit limit);
    # "03" and "٣" read as robot 3 from a key robot 3 never uses. All are no robot.
    bus, w = _world()
    w.on_cmd(f"{KEYS.ns}/robot/{chunk}/cmd", Cmd(5, 0, (1.0, 1.0), "3.0").encode())
    assert w.events.rejected == 1 and w.inbox.received == {}
    w.on_liveliness(f"{KEYS.ns}/alive/robot/{chunk}", False)
    assert w.slots.alive.all()


def test_regression_absurd_but_finite_command_is_refused():
    # 1e308 m/s from the slot's own process: finite, so it passed; the world's next square was inf.
    bus, w = _world()
    w.on_cmd(KEYS.cmd(3), msgpack.packb({"v": 1, "tick": 5, "t_ns": 0, "u": [1e308, 0.0], "inc": "3.0"}))
    assert w.events.rejected == 1 and w.inbox.received == {}
    _step_world(w)


@pytest.mark.parametrize("plan", [
    [[[[[[[[]]]]]]]],  # nested (as a JSON plan's RecursionError once): refused at decode
    [{"kind": "drop", "probability": 0.5, "start_s": 2**64 - 1}],  # a huge number as a time
    [{"kind": "drop", "probability": 0.5, "robots": "0-99999999999"}],  # expanded the range: out of memory
    [{"kind": "delay", "delay_ms": 10, "jitter_ms": 1e308}],  # normal(0, 1e308) = inf: round() raised in the tick loop
])
def test_regression_fault_plans_that_escaped(plan):
    bus, w = _world()
    answer = w.on_fault_query(f"{KEYS.ns}/world/faults", "", msgpack.packb({"v": 1, "faults": plan}))
    assert isinstance(answer, ErrorReply) and Refusal.decode(answer.payload).reason
    assert w.schedule.pending == []


def test_regression_chaos_event_with_a_list_as_fault_index():
    from zenform.host.chaos import ProcessActions

    actions = ProcessActions(Keys("fuzz-none"), [], {0: {"kind": "freeze", "robots": [1]}})
    bus = MemoryBus()
    actions.listen(bus)
    bus.put(actions.keys.events, Event(0, "fault_start", "world", None, "", {"fault": [0]}).encode())
    assert 0 in actions.pending and bus.errors == []


def test_regression_monitor_goals_for_robots_beyond_the_state():
    from zenform.monitor import SwarmView

    bus = MemoryBus()
    view = SwarmView(bus, KEYS)
    for i in (0, 1, 50):
        bus.put(KEYS.goal(i), GOAL.encode())
    bus.put(KEYS.world_state, _state(3))
    assert view.frame() and bus.errors == []


def test_regression_replay_control_payload_not_utf8():
    from zenform.logs.replay import Control

    assert "error" in json.loads(Control(False).answer("", b"\xff\xfe"))
    assert json.loads(Control(False).answer("", b"pause")) == {"paused": True, "sent": 0}


def test_event_log_flood_is_bounded(monkeypatch):
    # 10k rejections in one second: 20 announcements and a count, not 10k events.
    clock = [0.0]
    monkeypatch.setattr("protocol.bus.time.monotonic", lambda: clock[0])
    bus = MemoryBus()
    log = EventLog(bus, KEYS, "world")
    for i in range(10_000):
        clock[0] = i * 1e-4
        log.reject("k", "bad")
    log.flush_rejections()
    events = [Event.decode(p) for _, p in bus.log]
    assert log.rejected == 10_000 and len(events) == 21
    assert sum(e.data["count"] for e in events) == 10_000




# --- the sensing relay (the world's slot and sensing queryables: test_control_receivers.py) --------

@fuzz_settings(200)
@given(payloads("world_state", world_states()))
def test_relay_state_receiver(payload):
    from world.node.relay import Relay, SensingLedger

    CASES["relay _on_state"] += 1
    bus = MemoryBus()
    relay = Relay(bus, KEYS, [0, 1], "fuzz")
    bus.serve(KEYS.world_scenario, lambda key, params: json.dumps(SCENARIO.to_dict()).encode())
    ledger = SensingLedger(N)
    bus.serve(KEYS.world_sensing, lambda key, params, payload: ledger.request(SensingRequest.decode(payload)).encode(),
              with_payload=True)
    assert relay.fetch_scenario()
    relay.start()
    assert relay.reconcile()  # robots 0 and 1 are the relay's from tick 0
    mark = len(bus.log)
    bus.put(KEYS.world_state, payload)
    published = [(k, p) for k, p in _new_entries(bus, mark) if k.endswith("/sense")]
    if is_bad("world_state", payload) or WorldState.decode(payload).pos.shape[0] != N:
        assert not published and relay.events.rejected == 1
    else:
        for key, p in published:  # whatever it relays is a sensing message the robot will take
            assert key in (KEYS.sense(0), KEYS.sense(1))
            _finite_message(Sense.decode(p))
    # A good state after it is relayed.
    from world.model.transition import Model

    good = WorldState(0, 0, Model(SCENARIO).initial().pos, np.zeros((N, 2)), np.ones(N, bool), (0.0, 0.0, 0.0, 0.0))
    mark = len(bus.log)
    bus.put(KEYS.world_state, good.encode())
    assert relay.reconcile()  # after a state out of turn the relay holds its robots' sensing until the world answers
    assert {k for k, _ in _new_entries(bus, mark) if k.endswith("/sense")} == {KEYS.sense(0), KEYS.sense(1)}
    assert bus.errors == []
