"""The control plane as typed messages: frozen dataclasses with msgpack codecs, validated at
decode like `protocol.messages` (a msgpack map with a version field `v`; decoding returns a
checked message or raises one `ProtocolError` naming the field).

Replies to queries (slots, goals, the sensing ledger, fault plans) travel as a query's payload,
an ok reply, or a Zenoh reply error carrying a typed refusal; no log records them. docs/wire.md
says what each message means; their schemas are in protocol/mcap_schemas.py.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, ClassVar

from . import fields
from .errors import ProtocolError
from .fields import VERSION

# --- process faults: announcements, acknowledgements, supervisor reports ---
#
# One path for a process fault (kill, freeze, restart, babble of a robot process): the world puts
# a `FaultAnnouncement` once on `<ns>/world/announcements` and answers a query there with those
# still waiting for someone (a late joiner's history); whoever owns the robot (its supervisor,
# `zenform run`, `zenform chaos`, or an unsupervised robot itself) carries it out and puts a
# `FaultAck` per robot on `<ns>/world/acks`, which the world logs (a fault_carried_out event)
# and waits on. Robots say who they are in a `RobotReport` (slot, pid, host, incarnation), so
# supervisors and chaos find them without reading anyone's log or command line; a babbler says
# how many messages it sent in a `BabbleReport`.

PROCESS_FAULT_KINDS = ("kill", "freeze", "restart", "babble")
FAULT_PHASES = ("start", "end")
MAX_FAULT_MESSAGE_BYTES = 64 * 1024  # one announcement names at most a few thousand robots
MAX_FAULT_ROBOTS = 8192


@dataclass(frozen=True, slots=True)
class FaultAnnouncement:
    """A process fault's start or end as the world announces it: `fault` is its index in the run's
    plan, `t_ns` the sim time of the tick it lands at, `robots` the slots it names (in an answer
    to a late joiner's query: those nobody has acknowledged yet)."""

    t_ns: int
    fault: int
    fault_kind: str
    phase: str
    robots: tuple[int, ...]
    detail: str = ""

    KIND: ClassVar[str] = "fault_announcement"
    REQUIRED: ClassVar[tuple[str, ...]] = ("t_ns", "fault", "fault_kind", "phase", "robots")
    OPTIONAL: ClassVar[tuple[str, ...]] = ("detail",)

    @property
    def start(self) -> bool:
        """Whether this is the fault's start (else its end)."""
        return self.phase == "start"

    def encode(self) -> bytes:
        """The msgpack bytes on the wire."""
        return fields.pack({"v": VERSION, "t_ns": self.t_ns, "fault": self.fault, "fault_kind": self.fault_kind, "phase": self.phase,
                      "robots": list(self.robots), "detail": self.detail})

    @classmethod
    def decode(cls, payload: bytes) -> FaultAnnouncement:
        """A checked announcement, or ProtocolError naming the field."""
        k = cls.KIND
        o = fields.unpack(k, payload, MAX_FAULT_MESSAGE_BYTES)
        fields.check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(t_ns=fields.integer(k, "t_ns", o["t_ns"]), fault=fields.integer(k, "fault", o["fault"]),
                   fault_kind=fields.one_of(k, "fault_kind", o["fault_kind"], PROCESS_FAULT_KINDS),
                   phase=fields.one_of(k, "phase", o["phase"], FAULT_PHASES), robots=fields.integers(k, "robots", o["robots"], MAX_FAULT_ROBOTS),
                   detail=fields.string(k, "detail", o.get("detail", ""), 1024))


@dataclass(frozen=True, slots=True)
class FaultAck:
    """One robot's share of an announced process fault, carried out: `action` is what was done
    ("SIGKILL", "SIGSTOP", "SIGCONT", "killed and started anew", "babbler started", "killed itself",
    "no live process", ...), `by` who did it ("zenform robots pid 4242"), `host` where, `pids` the
    processes signalled."""

    fault: int
    fault_kind: str
    phase: str
    robot: int
    action: str
    by: str
    host: str
    pids: tuple[int, ...] = ()

    KIND: ClassVar[str] = "fault_ack"
    REQUIRED: ClassVar[tuple[str, ...]] = ("fault", "fault_kind", "phase", "robot", "action", "by", "host")
    OPTIONAL: ClassVar[tuple[str, ...]] = ("pids",)

    def encode(self) -> bytes:
        """The msgpack bytes on the wire."""
        return fields.pack({"v": VERSION, "fault": self.fault, "fault_kind": self.fault_kind, "phase": self.phase, "robot": self.robot,
                      "action": self.action, "by": self.by, "host": self.host, "pids": list(self.pids)})

    @classmethod
    def decode(cls, payload: bytes) -> FaultAck:
        """A checked acknowledgement, or ProtocolError naming the field."""
        k = cls.KIND
        o = fields.unpack(k, payload, MAX_FAULT_MESSAGE_BYTES)
        fields.check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(fault=fields.integer(k, "fault", o["fault"]),
                   fault_kind=fields.one_of(k, "fault_kind", o["fault_kind"], PROCESS_FAULT_KINDS),
                   phase=fields.one_of(k, "phase", o["phase"], FAULT_PHASES), robot=fields.integer(k, "robot", o["robot"]),
                   action=fields.string(k, "action", o["action"], 128), by=fields.string(k, "by", o["by"], 128),
                   host=fields.string(k, "host", o["host"], 256), pids=fields.integers(k, "pids", o.get("pids", []), MAX_FAULT_ROBOTS))


@dataclass(frozen=True, slots=True)
class RobotReport:
    """What a robot process says of itself once it holds a slot, for its supervisor and
    `zenform chaos`: the slot, its pid and host (`socket.gethostname()`), the incarnation the
    world granted, and whether a launcher supervises it (then its faults are the launcher's)."""

    robot: int
    pid: int
    host: str
    inc: str
    supervised: bool

    KIND: ClassVar[str] = "robot_report"
    REQUIRED: ClassVar[tuple[str, ...]] = ("robot", "pid", "host", "inc", "supervised")
    OPTIONAL: ClassVar[tuple[str, ...]] = ()

    def encode(self) -> bytes:
        """The msgpack bytes on the wire."""
        return fields.pack({"v": VERSION, "robot": self.robot, "pid": self.pid, "host": self.host, "inc": self.inc,
                      "supervised": self.supervised})

    @classmethod
    def decode(cls, payload: bytes) -> RobotReport:
        """A checked report, or ProtocolError naming the field."""
        k = cls.KIND
        o = fields.unpack(k, payload, MAX_FAULT_MESSAGE_BYTES)
        fields.check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(robot=fields.integer(k, "robot", o["robot"]), pid=fields.integer(k, "pid", o["pid"], 1),
                   host=fields.string(k, "host", o["host"], 256), inc=fields.string(k, "inc", o["inc"], 64),
                   supervised=fields.boolean(k, "supervised", o["supervised"]))


@dataclass(frozen=True, slots=True)
class BabbleReport:
    """A babbler's count of the messages it sent for slot `robot`, put as it exits."""

    robot: int
    pid: int
    sent: int

    KIND: ClassVar[str] = "babble_report"
    REQUIRED: ClassVar[tuple[str, ...]] = ("robot", "pid", "sent")
    OPTIONAL: ClassVar[tuple[str, ...]] = ()

    def encode(self) -> bytes:
        """The msgpack bytes on the wire."""
        return fields.pack({"v": VERSION, "robot": self.robot, "pid": self.pid, "sent": self.sent})

    @classmethod
    def decode(cls, payload: bytes) -> BabbleReport:
        """A checked report, or ProtocolError naming the field."""
        k = cls.KIND
        o = fields.unpack(k, payload, MAX_FAULT_MESSAGE_BYTES)
        fields.check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(robot=fields.integer(k, "robot", o["robot"]), pid=fields.integer(k, "pid", o["pid"], 1),
                   sent=fields.integer(k, "sent", o["sent"]))


FAULT_MESSAGES: dict[str, type[FaultAnnouncement | FaultAck | RobotReport | BabbleReport]] = {
    cls.KIND: cls for cls in (FaultAnnouncement, FaultAck, RobotReport, BabbleReport)}
FAULT_DECODERS = {kind: cls.decode for kind, cls in FAULT_MESSAGES.items()}


# --- replies: slots, goals, sensing ledger, fault plans ---

# Accepted payload sizes, by message type: checked before anything is decoded.
REPLY_MAX_BYTES = {
    "goal_refusal": 1024,
    "refusal": 1024,
    "slot_request": 256,
    "slot_grant": 256,
    "sensing_request": 64 * 1024,
    "sensing_answer": 256 * 1024,
    "fault_plan": 64 * 1024,
    "fault_plan_accepted": 256 * 1024,
}
MAX_REASON_CHARS = 300
MAX_IDS = 8192  # robot ids in one sensing request or answer
MAX_PLAN_FAULTS = 1024
_NONCE_RE = re.compile(r"[A-Za-z0-9]{8,64}")
_RELAY_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")


def _decoded(cls: Any, kind: str, payload: bytes) -> dict[str, Any]:
    obj = fields.unpack(kind, payload, REPLY_MAX_BYTES[kind])
    fields.check_keys(kind, obj, cls.REQUIRED, cls.OPTIONAL)
    return obj


def _matching(kind: str, name: str, value: Any, pattern: re.Pattern[str], what: str) -> str:
    text = fields.string(kind, name, value, 64)
    if not pattern.fullmatch(text):
        raise ProtocolError(kind, name, f"expected {what}")
    return text


def _pairs(kind: str, name: str, value: Any, second: Any) -> dict[int, Any]:
    """A map robot id -> value, which travels as a list of [id, value] pairs (msgpack map keys are strings)."""
    if not isinstance(value, list) or len(value) > MAX_IDS:
        raise ProtocolError(kind, name, f"expected a list of at most {MAX_IDS} [robot, value] pairs")
    out: dict[int, Any] = {}
    for i, pair in enumerate(value):
        if not isinstance(pair, list) or len(pair) != 2:
            raise ProtocolError(kind, f"{name}[{i}]", "expected a [robot, value] pair")
        robot = fields.integer(kind, f"{name}[{i}][0]", pair[0])
        if robot in out:
            raise ProtocolError(kind, f"{name}[{i}][0]", f"robot {robot} given twice")
        out[robot] = second(f"{name}[{i}][1]", pair[1])
    return out


def _reason(kind: str, value: Any) -> str:
    text = fields.string(kind, "reason", value, MAX_REASON_CHARS)
    if not text.strip() or "\n" in text:
        raise ProtocolError(kind, "reason", "expected one non-empty line")
    return text


def _one_line(text: str) -> str:
    return " ".join(str(text).split())[:MAX_REASON_CHARS] or "refused"


@dataclass(frozen=True, slots=True)
class GoalRefusal:
    """The world's reply error to a process asking for robot `robot`'s goal (and slot) that may
    not have it: a joined robot holds the slot. The asker exits with `reason` (code 2)."""

    robot: int
    reason: str

    REQUIRED = ("robot", "reason")
    OPTIONAL = ()

    @classmethod
    def of(cls, robot: int, reason: str) -> GoalRefusal:
        """A refusal with `reason` made one line of at most MAX_REASON_CHARS."""
        return cls(robot, _one_line(reason))

    def encode(self) -> bytes:
        """The msgpack bytes of this refusal."""
        return fields.pack({"v": VERSION, "robot": self.robot, "reason": self.reason})

    @classmethod
    def decode(cls, payload: bytes) -> GoalRefusal:
        """A goal refusal from the wire; ProtocolError if bad."""
        k = "goal_refusal"
        o = _decoded(cls, k, payload)
        return cls(robot=fields.integer(k, "robot", o["robot"]), reason=_reason(k, o["reason"]))


@dataclass(frozen=True, slots=True)
class Refusal:
    """A reply error that says why a request was not taken: a join with every slot held, a
    sensing request or a fault plan the world does not take. `reason` is one line."""

    reason: str

    REQUIRED = ("reason",)
    OPTIONAL = ()

    @classmethod
    def of(cls, reason: str) -> Refusal:
        """A refusal with `reason` made one line of at most MAX_REASON_CHARS."""
        return cls(_one_line(reason))

    def encode(self) -> bytes:
        """The msgpack bytes of this refusal."""
        return fields.pack({"v": VERSION, "reason": self.reason})

    @classmethod
    def decode(cls, payload: bytes) -> Refusal:
        """A refusal from the wire; ProtocolError if bad."""
        k = "refusal"
        o = _decoded(cls, k, payload)
        return cls(reason=_reason(k, o["reason"]))


@dataclass(frozen=True, slots=True)
class SlotRequest:
    """`zenform robot --join` asking the world for a free slot (the payload of a query on
    `<ns>/world/slots`); `nonce` names the asking process, so asking again gives the same slot."""

    nonce: str

    REQUIRED = ("nonce",)
    OPTIONAL = ()

    def encode(self) -> bytes:
        """The msgpack bytes of this request."""
        return fields.pack({"v": VERSION, "nonce": self.nonce})

    @classmethod
    def decode(cls, payload: bytes) -> SlotRequest:
        """A slot request from the wire (a nonce of 8-64 letters or digits); ProtocolError if bad."""
        k = "slot_request"
        o = _decoded(cls, k, payload)
        return cls(nonce=_matching(k, "nonce", o["nonce"], _NONCE_RE, "8-64 letters or digits"))


@dataclass(frozen=True, slots=True)
class SlotGrant:
    """The world's ok reply to a slot request: the asker is robot `slot` of `robots`."""

    slot: int
    robots: int

    REQUIRED = ("slot", "robots")
    OPTIONAL = ()

    def encode(self) -> bytes:
        """The msgpack bytes of this grant."""
        return fields.pack({"v": VERSION, "slot": self.slot, "robots": self.robots})

    @classmethod
    def decode(cls, payload: bytes) -> SlotGrant:
        """A slot grant from the wire (slot < robots); ProtocolError if bad."""
        k = "slot_grant"
        o = _decoded(cls, k, payload)
        slot, robots = fields.integer(k, "slot", o["slot"]), fields.integer(k, "robots", o["robots"], 1)
        if slot >= robots:
            raise ProtocolError(k, "slot", f"{slot} is not below robots ({robots})")
        return cls(slot=slot, robots=robots)


@dataclass(frozen=True, slots=True)
class SensingRequest:
    """A sensing relay asking the world's ledger (`<ns>/world/sensing`) to `take` robots' sensing
    and `give` robots back; `relay` is its name (one a host), `nonce` names its process."""

    relay: str
    nonce: str
    take: tuple[int, ...] = ()
    give: tuple[int, ...] = ()

    REQUIRED = ("relay", "nonce")
    OPTIONAL = ("take", "give")

    def encode(self) -> bytes:
        """The msgpack bytes of this request."""
        return fields.pack({"v": VERSION, "relay": self.relay, "nonce": self.nonce,
                      "take": list(self.take), "give": list(self.give)})

    @classmethod
    def decode(cls, payload: bytes) -> SensingRequest:
        """A sensing request from the wire; ProtocolError if bad (robot ids are checked
        against the run's robots by the ledger, which knows how many there are)."""
        k = "sensing_request"
        o = _decoded(cls, k, payload)
        return cls(relay=_matching(k, "relay", o["relay"], _RELAY_RE, "1-64 letters, digits, '_' or '-'"),
                   nonce=_matching(k, "nonce", o["nonce"], _NONCE_RE, "8-64 letters or digits"),
                   take=fields.integers(k, "take", o.get("take", []), MAX_IDS, "robot ids"), give=fields.integers(k, "give", o.get("give", []), MAX_IDS, "robot ids"))


@dataclass(frozen=True, slots=True)
class SensingAnswer:
    """The ledger's ok reply: each robot taken is the relay's from tick `take[id]` (the tick it
    first took it, if it asks again); each robot given back is the world's from `give[id]`
    (None: the relay held it at no tick); `refused[id]` says why a robot was not handed over.
    `tick` is the first tick a change asked for now takes effect at. On the wire each map is a
    list of [robot, value] pairs."""

    tick: int
    take: dict[int, int]
    give: dict[int, int | None]
    refused: dict[int, str]

    REQUIRED = ("tick", "take", "give", "refused")
    OPTIONAL = ()

    def encode(self) -> bytes:
        """The msgpack bytes of this answer (pairs sorted by robot)."""
        return fields.pack({"v": VERSION, "tick": self.tick, "take": [[i, t] for i, t in sorted(self.take.items())],
                      "give": [[i, t] for i, t in sorted(self.give.items())],
                      "refused": [[i, why] for i, why in sorted(self.refused.items())]})

    @classmethod
    def decode(cls, payload: bytes) -> SensingAnswer:
        """A sensing answer from the wire; ProtocolError if bad."""
        k = "sensing_answer"
        o = _decoded(cls, k, payload)
        return cls(tick=fields.integer(k, "tick", o["tick"]),
                   take=_pairs(k, "take", o["take"], lambda n, v: fields.integer(k, n, v)),
                   give=_pairs(k, "give", o["give"], lambda n, v: None if v is None else fields.integer(k, n, v)),
                   refused=_pairs(k, "refused", o["refused"], lambda n, v: fields.string(k, n, v, MAX_REASON_CHARS)))


@dataclass(frozen=True, slots=True)
class FaultPlan:
    """`zenform chaos`'s faults for a running swarm (the payload of a query on `<ns>/world/faults`):
    tables as a scenario's `[[faults]]`, their `start_s`/`end_s` counted from the world's now.
    Decoding checks the shape (a list of maps of plain values); the world checks each fault as it
    checks a scenario's, and refuses the plan with a `Refusal` naming the field."""

    faults: tuple[dict[str, Any], ...]

    REQUIRED = ("faults",)
    OPTIONAL = ()

    def encode(self) -> bytes:
        """The msgpack bytes of this plan."""
        return fields.pack({"v": VERSION, "faults": [dict(f) for f in self.faults]})

    @classmethod
    def decode(cls, payload: bytes) -> FaultPlan:
        """A fault plan from the wire; ProtocolError if bad."""
        k = "fault_plan"
        o = _decoded(cls, k, payload)
        faults = o["faults"]
        if not isinstance(faults, list) or len(faults) > MAX_PLAN_FAULTS:
            raise ProtocolError(k, "faults", f"expected a list of at most {MAX_PLAN_FAULTS} fault tables")
        for i, f in enumerate(faults):
            if not isinstance(f, dict):
                raise ProtocolError(k, f"faults[{i}]", f"expected a table, got {type(f).__name__}")
            fields.plain(k, f"faults[{i}]", f)
        return cls(faults=tuple(faults))


@dataclass(frozen=True, slots=True)
class FaultPlanAccepted:
    """The world's ok reply to a fault plan: the faults as they will run (`accepted`, one line
    each), their `indices` in the run, and `now_s`, the world's sim time they count from."""

    now_s: float
    indices: tuple[int, ...]
    accepted: tuple[str, ...]

    REQUIRED = ("now_s", "indices", "accepted")
    OPTIONAL = ()

    def encode(self) -> bytes:
        """The msgpack bytes of this answer."""
        return fields.pack({"v": VERSION, "now_s": float(self.now_s), "indices": list(self.indices),
                      "accepted": list(self.accepted)})

    @classmethod
    def decode(cls, payload: bytes) -> FaultPlanAccepted:
        """An accepted plan's answer from the wire (one description an index); ProtocolError if bad."""
        k = "fault_plan_accepted"
        o = _decoded(cls, k, payload)
        now_s = fields.number(k, "now_s", o["now_s"])
        if now_s < 0:
            raise ProtocolError(k, "now_s", "must be >= 0")
        indices = fields.integers(k, "indices", o["indices"], MAX_IDS, "robot ids")
        accepted = o["accepted"]
        if not isinstance(accepted, list) or len(accepted) != len(indices):
            raise ProtocolError(k, "accepted", f"expected a list of {len(indices)} descriptions, one an index")
        return cls(now_s=now_s, indices=indices,
                   accepted=tuple(fields.string(k, f"accepted[{i}]", a, 1024) for i, a in enumerate(accepted)))


REPLY_DECODERS = {"goal_refusal": GoalRefusal.decode, "refusal": Refusal.decode,
                  "slot_request": SlotRequest.decode, "slot_grant": SlotGrant.decode,
                  "sensing_request": SensingRequest.decode, "sensing_answer": SensingAnswer.decode,
                  "fault_plan": FaultPlan.decode, "fault_plan_accepted": FaultPlanAccepted.decode}
REPLY_CLASSES = {"goal_refusal": GoalRefusal, "refusal": Refusal, "slot_request": SlotRequest,
                 "slot_grant": SlotGrant, "sensing_request": SensingRequest, "sensing_answer": SensingAnswer,
                 "fault_plan": FaultPlan, "fault_plan_accepted": FaultPlanAccepted}
