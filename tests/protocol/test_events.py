"""Event kinds and typed payloads: strings and members agree, every kind emitted is known,
each payload round-trips through the wire, and malformed data is one ProtocolError naming the field."""

from __future__ import annotations

import ast
import dataclasses
import threading
from pathlib import Path

import msgpack
import pytest

from protocol import Event, EventKind, Keys, ProtocolError, decode_event, typed
from protocol.bus import EventLog, MemoryBus
from protocol.events import (
    PAYLOADS,
    CommandsApplied,
    CommandsIgnored,
    DeadlineMiss,
    Divergence,
    FaultCarriedOut,
    FaultSkipped,
    FaultUnhandled,
    FaultWindow,
    GoalsChanged,
    LawFailed,
    LawFailures,
    RecorderFailed,
    RejectedMessage,
    RelayExit,
    RelayMissedTicks,
    RelayReady,
    RobotExit,
    RobotLiveness,
    RobotReady,
    RobotResumed,
    RunEnd,
    RunStart,
    SafetyViolation,
    SensingHandover,
    TickAbandoned,
    UnrecordedMessages,
    decode_data,
    fields_of,
)

ROOT = Path(__file__).resolve().parents[2]
KEYS = Keys("events")


def test_members_and_plain_strings_are_interchangeable():
    k = EventKind.ROBOT_LOST
    assert k == "robot_lost" and "robot_lost" == k and hash(k) == hash("robot_lost")
    assert {"robot_lost": 1}[k] == 1 and {k: 1}["robot_lost"] == 1 and "robot_lost" in {k}
    assert str(k) == f"{k}" == "robot_lost" and f"{k:<12}|" == "robot_lost  |"
    assert msgpack.packb(k) == msgpack.packb("robot_lost")
    assert Event.decode(Event(0, k, "world").encode()) == Event(0, "robot_lost", "world")
    assert EventKind.of("robot_lost") is k and EventKind.of("no_such_kind") is None


EXAMPLES = {
    EventKind.RUN_START: RunStart('{"name": "x"}'),
    EventKind.RUN_END: RunEnd({"ticks": 3, "convergence_time_s": None}, {"sense": 9, "event": 2}),
    EventKind.ROBOT_READY: RobotReady("3.1"),
    EventKind.ROBOT_ALIVE: RobotLiveness(reason="partition"),
    EventKind.ROBOT_LOST: RobotLiveness(policy="hold"),
    EventKind.ROBOT_RESUMED: RobotResumed(40, (3,)),
    EventKind.GOALS_CHANGED: GoalsChanged((2, 4), (0, 1, 2, 4)),
    EventKind.SENSING_HANDOVER: SensingHandover((0, 3), "host-b", 12),
    EventKind.COMMANDS_APPLIED: CommandsApplied(7, (0, 1, 3)),
    EventKind.COMMANDS_IGNORED: CommandsIgnored(((3, 40), (4, 41))),
    EventKind.DEADLINE_MISS: DeadlineMiss(5, (1, 2), 2, (1, 3)),
    EventKind.TICK_ABANDONED: TickAbandoned(5, (2,)),
    EventKind.FAULT_START: FaultWindow(0, "delay", (1, 2)),
    EventKind.FAULT_END: FaultWindow(0, "delay", (1, 2)),
    EventKind.FAULT_SKIPPED: FaultSkipped(1),
    EventKind.FAULT_UNHANDLED: FaultUnhandled(2, "kill", "start", (3,), 3.0),
    EventKind.FAULT_CARRIED_OUT: FaultCarriedOut(2, "freeze", "start", "SIGSTOP", "host-c", "zenform robots pid 9",
                                                 (4242,)),
    EventKind.SAFETY_VIOLATION: SafetyViolation(0.25),
    EventKind.DIVERGENCE: Divergence(1.5, 0.2),
    EventKind.REJECTED_MESSAGE: RejectedMessage(3, "zenform/x/robot/1/cmd"),
    EventKind.ROBOT_EXIT: RobotExit({"cmd": 1000}, 2, {"raised": 5}),
    EventKind.LAW_FAILED: LawFailed("mylaw:make", "raised", {"raised": 1}),
    EventKind.LAW_FAILURES: LawFailures("mylaw:make", {"raised": 40, "too_slow": 2}),
    EventKind.RELAY_READY: RelayReady((0, 1)),
    EventKind.RELAY_MISSED_TICKS: RelayMissedTicks(12),
    EventKind.RELAY_EXIT: RelayExit({"sense": 900}, (0, 1), 0),
    EventKind.UNRECORDED_MESSAGES: UnrecordedMessages(5, {"zenform/x/robot/1/cmd": 5}),
    EventKind.RECORDER_FAILED: RecorderFailed("disk full", "runs/x.mcap", 1200, "No space left on device", "ab12"),
}


def test_every_payload_kind_has_an_example():
    assert set(EXAMPLES) == set(PAYLOADS)
    assert set(EventKind) - set(PAYLOADS) == {EventKind.ORDER_VIOLATION, EventKind.RELAY_ERROR}


@pytest.mark.parametrize("kind", sorted(PAYLOADS))
def test_payloads_round_trip_through_the_wire(kind):
    payload = EXAMPLES[kind]
    ev = decode_event(Event(1, kind, "world", None, "", payload.to_data()).encode())
    assert ev.payload == payload and typed(ev) is ev.payload
    assert set(payload.to_data()) == set(fields_of(kind))


@pytest.mark.parametrize("kind", sorted(PAYLOADS))
def test_each_required_field_missing_is_named(kind):
    data = EXAMPLES[kind].to_data()
    for name, required in fields_of(kind).items():
        rest = {k: v for k, v in data.items() if k != name}
        if required:
            with pytest.raises(ProtocolError, match=rf"^event\.data\.{name}: missing \(a {kind} event\)$"):
                decode_event(Event(0, kind, "world", None, "", rest).encode())
        else:
            f = next(f for f in dataclasses.fields(PAYLOADS[kind]) if f.name == name)
            default = f.default_factory() if f.default is dataclasses.MISSING else f.default  # type: ignore[misc]
            assert getattr(decode_data(kind, rest), name) == default


@pytest.mark.parametrize(("kind", "data", "field", "problem"), [
    ("deadline_miss", {"tick": "4"}, "tick", "expected an integer, got str"),
    ("deadline_miss", {"tick": True}, "tick", "expected an integer, got bool"),
    ("deadline_miss", {"tick": -1}, "tick", "out of range"),
    ("deadline_miss", {"tick": 1, "robots": [1, "2"]}, "robots", "item 1: expected an integer"),
    ("deadline_miss", {"tick": 1, "robots": 3}, "robots", "expected a list, got int"),
    ("commands_ignored", {"commands": [[1, 2], [3]]}, "commands", "item 1: expected a pair"),
    ("fault_start", {"fault": [0], "fault_kind": "kill"}, "fault", "expected an integer, got list"),
    ("robot_exit", {"published": {"cmd": -3}, "rejected": 0}, "published", "'cmd': out of range"),
    ("run_end", {"summary": [], "published": {}}, "summary", "expected a map, got list"),
    ("safety_violation", {"distance_m": "near"}, "distance_m", "expected a number, got str"),
    ("robot_ready", {"inc": 3}, "inc", "expected a string, got int"),
])
def test_malformed_data_is_one_protocol_error_naming_the_field(kind, data, field, problem):
    payload = Event(0, kind, "world", None, "", data).encode()
    assert Event.decode(payload).data == data  # the wire itself takes it, as before
    with pytest.raises(ProtocolError) as err:
        decode_event(payload)
    assert err.value.message_type == "event" and err.value.field == f"data.{field}"
    assert problem in err.value.problem and kind in err.value.problem


def test_unknown_kinds_and_extra_fields():
    assert decode_event(Event(0, "partition_start", "faults", None, "", {"fault": 7}).encode()).payload is None
    assert decode_event(Event(0, "order_violation", "world").encode()).payload is None
    ev = decode_event(Event(0, "robot_resumed", "world", 3, "", {"tick": 4, "robots": [3], "new": 1}).encode())
    assert ev.payload == RobotResumed(4, (3,))


def _emitted_kinds() -> set[str]:
    """Every kind given as a string literal to emit(...) or Event(...) in the packages."""
    kinds = set()
    for package in ("protocol", "agents", "world", "zenform"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if not isinstance(node, ast.Call):
                    continue
                name = getattr(node.func, "attr", getattr(node.func, "id", ""))
                args = node.args[:1] if name == "emit" else node.args[1:2] if name == "Event" else []
                for arg in args:
                    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                        kinds.add(arg.value)
                    elif isinstance(arg, ast.IfExp):  # "robot_alive" if alive else "robot_lost"
                        kinds |= {a.value for a in (arg.body, arg.orelse) if isinstance(a, ast.Constant)}
    return kinds


def test_every_kind_the_processes_emit_is_an_event_kind():
    emitted = _emitted_kinds()
    assert emitted <= set(EventKind), emitted - set(EventKind)
    # Kinds built at run time: the fault phases, and the monitors' events.
    assert {"fault_start", "fault_end"} <= set(EventKind)
    from world.model.monitors import Monitors

    m = Monitors(safety_distance_m=1.0, window_s=0.1)
    out = m.update(0.0, 0.0, 0.0, 0.5)
    for t, err in ((0.1, 1.0), (0.2, 2.0), (0.3, 4.0), (0.4, 8.0), (0.5, 16.0)):
        out += m.update(t, err, 0.0, 5.0)
    assert [kind for kind, _d, _data in out] == ["safety_violation", "divergence"]
    for kind, _detail, data in out:
        assert decode_data(kind, data) is not None


def test_what_the_event_log_emits_decodes():
    bus = MemoryBus()
    log = EventLog(bus, KEYS, "robot-1")
    log.reject(KEYS.cmd(1), "bad", 1)
    log.flush_rejections()
    for _ in range(30):
        log.reject(KEYS.cmd(1), "bad")
    log.flush_rejections()
    events = [decode_event(p) for k, p in bus.log]
    assert all(e.kind == EventKind.REJECTED_MESSAGE for e in events)
    assert sum(e.payload.count for e in events) == 31
    assert events[0].payload == RejectedMessage(1, KEYS.cmd(1)) and events[-1].payload.key == ""


def test_a_world_run_over_the_memory_bus_emits_only_well_formed_events():
    """The world's and robots' events, as they are emitted today, fit their typed payloads."""
    from agents.robot import RobotNode
    from tests.conftest import SCENARIOS
    from world.node.process import WorldNode
    from world.scenario.file import load_scenario

    bus = MemoryBus()
    events: list[Event] = []
    bus.subscribe_typed(KEYS.events, decode_event, lambda k, e: events.append(e),
                        lambda k, err: pytest.fail(f"{k}: {err}"))
    scenario = load_scenario(SCENARIOS / "uniform_circle.toml", robots=3, duration_s=0.05)
    world = WorldNode(bus, KEYS, scenario, start_timeout_s=5.0)
    robots = [RobotNode(bus, KEYS, i) for i in range(3)]
    assert all(r.fetch_goal() for r in robots)
    summary = world.run(threading.Event())
    for r in robots:
        r.close()
    assert bus.errors == []
    kinds = [e.kind for e in events]
    assert kinds[0] == "run_start" and kinds.count("robot_ready") == 3 and kinds.count("robot_exit") == 3
    end = next(e for e in events if e.kind == EventKind.RUN_END)
    assert end.payload.summary == summary and end.payload.published["world_state"] == summary["ticks"] + 1
