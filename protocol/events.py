"""Event kinds and their typed data: what every `<ns>/events` message may say.

`EventKind` names every kind a zenform process emits. It is a `str` enum, so a kind
given as a plain string (`emit("robot_lost", ...)`) and its member compare and hash
equal, and a member is encoded on the wire as its plain string.

An event's `data` is a free map on the wire (`Event.decode` checks only that it is
JSON-like). For the kinds whose data readers use, a frozen dataclass here says what
the map holds; `typed(event)` (in protocol.messages, beside `Event`) turns the map into
it, once, or raises one `ProtocolError` naming the field. Which fields are required, and each field's type,
come from the dataclass itself: a field without a default is required, and its
annotation is checked (`int`: a non-negative integer, `float`: a finite number,
`str`, `tuple[int, ...]`: a list of non-negative integers, `tuple[tuple[int, int],
...]`: a list of pairs of them, `dict[str, int]`: a map of non-negative integers,
`dict[str, Any]`: any map). Fields a payload does not name are ignored: an event
may carry more than its readers need, and a newer build may add some.

A kind this build does not know, or one whose data no reader uses, has no typed
payload: `typed` returns None for it, and readers treat its data as opaque.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
from dataclasses import dataclass
from typing import Any, get_type_hints

from .errors import ProtocolError


class EventKind(str, enum.Enum):
    """Every kind of event zenform's processes emit (the value is what travels on the wire)."""

    # the world: the run
    RUN_START = "run_start"
    RUN_END = "run_end"
    # the world: robots and their slots
    ROBOT_READY = "robot_ready"
    ROBOT_ALIVE = "robot_alive"
    ROBOT_LOST = "robot_lost"
    ROBOT_RESUMED = "robot_resumed"
    GOALS_CHANGED = "goals_changed"
    SENSING_HANDOVER = "sensing_handover"  # robots' sensing from a relay, or from the world again, from a tick
    # the world: commands, each tick
    COMMANDS_APPLIED = "commands_applied"
    COMMANDS_IGNORED = "commands_ignored"
    DEADLINE_MISS = "deadline_miss"
    TICK_ABANDONED = "tick_abandoned"
    # the world: faults
    FAULT_START = "fault_start"
    FAULT_END = "fault_end"
    FAULT_SKIPPED = "fault_skipped"
    FAULT_UNHANDLED = "fault_unhandled"
    # whoever carries out a process fault: a supervisor (zenform robots, zenform run), an
    # unsupervised robot (kill), zenform chaos (its host's unsupervised robots)
    FAULT_CARRIED_OUT = "fault_carried_out"
    # the world: monitors
    ORDER_VIOLATION = "order_violation"
    SAFETY_VIOLATION = "safety_violation"
    DIVERGENCE = "divergence"
    # every process that receives (world, robot, relay)
    REJECTED_MESSAGE = "rejected_message"
    # a robot
    ROBOT_EXIT = "robot_exit"
    LAW_FAILED = "law_failed"  # its plug-in law failed: announced once per kind of failure
    LAW_FAILURES = "law_failures"  # its law's failures so far: at most once a second while they grow
    # a sensing relay
    RELAY_READY = "relay_ready"
    RELAY_ERROR = "relay_error"
    RELAY_MISSED_TICKS = "relay_missed_ticks"
    RELAY_EXIT = "relay_exit"
    # the recorder
    UNRECORDED_MESSAGES = "unrecorded_messages"
    RECORDER_FAILED = "recorder_failed"

    # A str enum hashes by name unless told otherwise: by value, a member finds the plain
    # string's dict entries and set members, and the plain string finds the member's.
    __hash__ = str.__hash__

    def __str__(self) -> str:  # f"{kind}" and print(kind) give the wire string, on every Python
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

    @classmethod
    def of(cls, kind: str) -> EventKind | None:
        """The member for a wire string, or None for a kind this build does not know."""
        return cls._value2member_map_.get(kind)  # type: ignore[return-value]


class EventPayload:
    """Base of the typed event payloads: frozen dataclasses of an event's `data`."""

    __slots__ = ()

    def to_data(self) -> dict[str, Any]:
        """The event's `data` map for this payload (what `EventLog.emit(kind, ..., **data)` takes)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}  # type: ignore[arg-type]


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


@dataclass(frozen=True, slots=True)
class RunStart(EventPayload):
    """The world starts the run: the whole scenario, as sorted-key JSON; a resumed world says
    where it took over (`resumed_from`: the crashed world's log, the tick, the gap in s); a
    plug-in law is named with its package's version (`law`)."""

    scenario_json: str
    resumed_from: dict[str, Any] = dataclasses.field(default_factory=dict)
    # A plug-in law's identity (agents.plugin.identity): its path, and its distribution and version if known.
    law: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class RunEnd(EventPayload):
    """The world's run summary, and how many messages of each type it published."""

    summary: dict[str, Any]
    published: dict[str, int]


@dataclass(frozen=True, slots=True)
class RobotReady(EventPayload):
    """A process holds the event's robot slot: its incarnation, which its commands carry."""

    inc: str


@dataclass(frozen=True, slots=True)
class RobotLiveness(EventPayload):
    """robot_alive / robot_lost: why (liveliness: the lost-robot policy; a partition: its reason)."""

    policy: str = ""
    reason: str = ""


@dataclass(frozen=True, slots=True)
class RobotResumed(EventPayload):
    """A robot back after a freeze or partition: its answer to `tick` was not applied."""

    tick: int
    robots: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class GoalsChanged(EventPayload):
    """Goals re-sent to `robots` after the formation changed; `present`: the bodies on the plane."""

    robots: tuple[int, ...]
    present: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class SensingHandover(EventPayload):
    """From `tick` on, `robots`' sensing comes from the relay called `relay` ("": from the world)."""

    robots: tuple[int, ...]
    relay: str
    tick: int


@dataclass(frozen=True, slots=True)
class CommandsApplied(EventPayload):
    """The robots whose command the world applied at `tick` (a tick without this event: none)."""

    tick: int
    robots: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class CommandsIgnored(EventPayload):
    """Robots' first answers the world did not apply, as (robot, tick) pairs."""

    commands: tuple[tuple[int, int], ...]


@dataclass(frozen=True, slots=True)
class DeadlineMiss(EventPayload):
    """Robots with no command in time at `tick`; `count` is how many misses the event stands for."""

    tick: int
    robots: tuple[int, ...] = ()
    count: int = 1
    streaks: tuple[int, ...] = ()


@dataclass(frozen=True, slots=True)
class TickAbandoned(EventPayload):
    """Robots lost while tick `tick` waited for them: their late answers were never applied."""

    tick: int
    robots: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class FaultWindow(EventPayload):
    """fault_start / fault_end: the fault's index in the run's plan, its kind and its robots."""

    fault: int
    fault_kind: str
    robots: tuple[int, ...] = ()


@dataclass(frozen=True, slots=True)
class FaultSkipped(EventPayload):
    """A process fault the world could not carry out (no launcher): it did not happen."""

    fault: int


@dataclass(frozen=True, slots=True)
class FaultCarriedOut(EventPayload):
    """One robot's share of a process fault, done by the process that emits the event.

    `phase`: "start" or "end" of the fault's window; `action`: what was done ("SIGKILL",
    "SIGSTOP", "SIGCONT", "restarted", "babbler started", "babbler stopped", "killed itself",
    or "no live process" when the slot is this supervisor's but nothing of it ran); `host`: the
    host name; `by`: who did it (e.g. "zenform robots pid 4242"); `pids`: the processes signalled."""

    fault: int
    fault_kind: str
    phase: str
    action: str
    host: str = ""
    by: str = ""
    pids: tuple[int, ...] = ()


@dataclass(frozen=True, slots=True)
class FaultUnhandled(EventPayload):
    """A process fault's `robots` that nobody reported carrying out within `waited_s` of the
    announcement (no supervisor has them, and no unsupervised robot or chaos could act)."""

    fault: int
    fault_kind: str
    phase: str
    robots: tuple[int, ...]
    waited_s: float


@dataclass(frozen=True, slots=True)
class SafetyViolation(EventPayload):
    """Two robots closer than the safety distance."""

    distance_m: float


@dataclass(frozen=True, slots=True)
class Divergence(EventPayload):
    """Errors growing window after window: the latest window's peaks."""

    radial_m: float
    spacing_rad: float


@dataclass(frozen=True, slots=True)
class RejectedMessage(EventPayload):
    """Messages refused on `key` since the last announcement (`count`; no key: a final tally)."""

    count: int = 1
    key: str = ""


@dataclass(frozen=True, slots=True)
class RobotExit(EventPayload):
    """A robot process stopping: what it published, how many messages it rejected and (a
    plug-in law) how many senses its law failed on, by kind (agents.plugin.FAILURE_KINDS)."""

    published: dict[str, int]
    rejected: int
    law_failures: dict[str, int] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class LawFailed(EventPayload):
    """A robot's plug-in law failed for the first time in one way (`failure`, one of
    agents.plugin.FAILURE_KINDS; the event's detail says how): the robot holds its last command.
    `counts`: its failures so far, by kind; the robot_exit event has the final counts."""

    law: str
    failure: str
    counts: dict[str, int]


@dataclass(frozen=True, slots=True)
class LawFailures(EventPayload):
    """A robot's plug-in law's failures so far, by kind: announced at most once a second while
    they grow, so that a robot killed before its robot_exit leaves its counts in the log."""

    law: str
    counts: dict[str, int]


@dataclass(frozen=True, slots=True)
class RelayReady(EventPayload):
    """A sensing relay serving `robots`."""

    robots: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class RelayMissedTicks(EventPayload):
    """A stateful relay got `tick` out of turn: its seeded sensing is no longer the world's."""

    tick: int


@dataclass(frozen=True, slots=True)
class RelayExit(EventPayload):
    """A sensing relay stopping: what it published, for whom, and the ticks it missed."""

    published: dict[str, int]
    robots: tuple[int, ...]
    missed_ticks: int


@dataclass(frozen=True, slots=True)
class UnrecordedMessages(EventPayload):
    """Invalid messages beyond the recorder's budget, left out of the log: in all and per key."""

    count: int
    keys: dict[str, int]


@dataclass(frozen=True, slots=True)
class RecorderFailed(EventPayload):
    """The recorder can no longer write its file: `reason` is "disk full", "log directory gone",
    "read-only" or another OS error's name; `written`: messages the file holds (what it keeps).

    The recorder stays up (it counts what it no longer writes); the world acts on the scenario's
    `recorder.on_failure` policy."""

    reason: str
    path: str
    written: int
    error: str = ""
    recording_id: str = ""


# The typed payload of each kind that has one (order_violation and relay_error carry no data).
K = EventKind
PAYLOADS: dict[EventKind, type[EventPayload]] = {
    K.RUN_START: RunStart, K.RUN_END: RunEnd,
    K.ROBOT_READY: RobotReady, K.ROBOT_ALIVE: RobotLiveness, K.ROBOT_LOST: RobotLiveness,
    K.ROBOT_RESUMED: RobotResumed, K.GOALS_CHANGED: GoalsChanged, K.SENSING_HANDOVER: SensingHandover,
    K.COMMANDS_APPLIED: CommandsApplied, K.COMMANDS_IGNORED: CommandsIgnored,
    K.DEADLINE_MISS: DeadlineMiss, K.TICK_ABANDONED: TickAbandoned,
    K.FAULT_START: FaultWindow, K.FAULT_END: FaultWindow, K.FAULT_SKIPPED: FaultSkipped,
    K.FAULT_UNHANDLED: FaultUnhandled, K.FAULT_CARRIED_OUT: FaultCarriedOut,
    K.SAFETY_VIOLATION: SafetyViolation, K.DIVERGENCE: Divergence,
    K.REJECTED_MESSAGE: RejectedMessage, K.ROBOT_EXIT: RobotExit, K.LAW_FAILED: LawFailed,
    K.LAW_FAILURES: LawFailures,
    K.RELAY_READY: RelayReady, K.RELAY_MISSED_TICKS: RelayMissedTicks, K.RELAY_EXIT: RelayExit,
    K.UNRECORDED_MESSAGES: UnrecordedMessages, K.RECORDER_FAILED: RecorderFailed,
}
del K


# --- decoding: one checker per annotation -------------------------------------------------------

class _Bad(Exception):
    """A field's problem, named by the caller (the field and the kind)."""


def _count(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _Bad(f"expected an integer, got {type(value).__name__}")
    if not 0 <= value < 1 << 63:
        raise _Bad(f"out of range ({value})")
    return value


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _Bad(f"expected a number, got {type(value).__name__}")
    return float(value)  # Event.decode has refused non-finite floats already


def _string(value: Any) -> str:
    if not isinstance(value, str):
        raise _Bad(f"expected a string, got {type(value).__name__}")
    return value


def _list(value: Any) -> list:
    if not isinstance(value, list):
        raise _Bad(f"expected a list, got {type(value).__name__}")
    return value


def _counts(value: Any) -> tuple[int, ...]:
    items = _list(value)
    for i, item in enumerate(items):
        try:
            _count(item)
        except _Bad as bad:
            raise _Bad(f"item {i}: {bad}") from None
    return tuple(items)


def _pairs(value: Any) -> tuple[tuple[int, int], ...]:
    out = []
    for i, item in enumerate(_list(value)):
        if not isinstance(item, list) or len(item) != 2:
            raise _Bad(f"item {i}: expected a pair of integers")
        try:
            out.append((_count(item[0]), _count(item[1])))
        except _Bad as bad:
            raise _Bad(f"item {i}: {bad}") from None
    return tuple(out)


def _map(value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _Bad(f"expected a map, got {type(value).__name__}")
    return value  # Event.decode has checked the keys are strings and the values JSON-like


def _count_map(value: Any) -> dict[str, int]:
    out = _map(value)
    for key, item in out.items():
        try:
            _count(item)
        except _Bad as bad:
            raise _Bad(f"{key!r}: {bad}") from None
    return out


_CHECKERS = {
    int: _count, float: _number, str: _string, tuple[int, ...]: _counts,
    tuple[tuple[int, int], ...]: _pairs, dict[str, int]: _count_map, dict[str, Any]: _map,
}


@functools.cache
def _spec(kind: EventKind) -> tuple[tuple[str, Any, bool], ...]:
    """(name, checker, required) for each field of a kind's payload class, from its annotations.

    Cached by kind, not by class: mypy does not see a `type[...]` as Hashable (python/mypy#11470)."""
    cls = PAYLOADS[kind]
    hints = get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        checker = _CHECKERS.get(hints[f.name])
        if checker is None:
            raise TypeError(f"{cls.__name__}.{f.name}: no checker for {hints[f.name]!r}")
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        out.append((f.name, checker, required))
    return tuple(out)


def fields_of(kind: EventKind) -> dict[str, bool]:
    """The data fields a kind's typed payload reads, each mapped to whether it is required."""
    return {name: required for name, _c, required in _spec(kind)} if kind in PAYLOADS else {}


def decode_data(kind: str, data: dict[str, Any]) -> EventPayload | None:
    """The typed payload of a `kind` event's `data` (None if the kind has none); ProtocolError if malformed."""
    member = EventKind.of(kind)
    if member is None or member not in PAYLOADS:
        return None
    values = {}
    for name, checker, required in _spec(member):
        if name not in data:
            if required:
                raise ProtocolError("event", f"data.{name}", f"missing (a {kind} event)")
            continue
        try:
            values[name] = checker(data[name])
        except _Bad as bad:
            raise ProtocolError("event", f"data.{name}", f"{bad} (a {kind} event)") from None
    return PAYLOADS[member](**values)
