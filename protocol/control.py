"""The control plane as typed messages: frozen dataclasses with msgpack codecs, validated at
decode like `protocol.messages` (a msgpack map with a version field `v`; decoding returns a
checked message or raises one `ProtocolError` naming the field).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import msgpack

from .errors import ProtocolError
from .messages import VERSION, _check_keys, _int, _str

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
MAX_CONTROL_BYTES = 64 * 1024  # one announcement names at most a few thousand robots
MAX_ROBOTS_NAMED = 8192


def _control_unpack(kind: str, payload: bytes) -> dict[str, Any]:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise ProtocolError(kind, "", "payload is not bytes")
    if len(payload) > MAX_CONTROL_BYTES:
        raise ProtocolError(kind, "", f"payload of {len(payload)} bytes exceeds {MAX_CONTROL_BYTES}")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises a zoo of types on garbage
        raise ProtocolError(kind, "", f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(obj, dict):
        raise ProtocolError(kind, "", f"expected a map, got {type(obj).__name__}")
    v = obj.get("v")
    if v != VERSION or isinstance(v, bool):
        raise ProtocolError(kind, "v", f"unknown version {v!r} (this build speaks {VERSION})")
    return obj


def _ids(kind: str, name: str, value: Any) -> tuple[int, ...]:
    if not isinstance(value, list) or len(value) > MAX_ROBOTS_NAMED:
        raise ProtocolError(kind, name, f"expected a list of at most {MAX_ROBOTS_NAMED} integers")
    return tuple(_int(kind, f"{name}[{i}]", x) for i, x in enumerate(value))


def _one_of(kind: str, name: str, value: Any, allowed: tuple[str, ...]) -> str:
    if value not in allowed or not isinstance(value, str):
        raise ProtocolError(kind, name, f"expected one of {', '.join(allowed)}, got {value!r}"[:200])
    return value


def _bool(kind: str, name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ProtocolError(kind, name, f"expected true or false, got {type(value).__name__}")
    return value


def _pack(obj: dict[str, Any]) -> bytes:
    return msgpack.packb({"v": VERSION, **obj}, use_bin_type=True)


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
        return _pack({"t_ns": self.t_ns, "fault": self.fault, "fault_kind": self.fault_kind, "phase": self.phase,
                      "robots": list(self.robots), "detail": self.detail})

    @classmethod
    def decode(cls, payload: bytes) -> FaultAnnouncement:
        """A checked announcement, or ProtocolError naming the field."""
        k = cls.KIND
        o = _control_unpack(k, payload)
        _check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(t_ns=_int(k, "t_ns", o["t_ns"]), fault=_int(k, "fault", o["fault"]),
                   fault_kind=_one_of(k, "fault_kind", o["fault_kind"], PROCESS_FAULT_KINDS),
                   phase=_one_of(k, "phase", o["phase"], FAULT_PHASES), robots=_ids(k, "robots", o["robots"]),
                   detail=_str(k, "detail", o.get("detail", ""), 1024))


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
        return _pack({"fault": self.fault, "fault_kind": self.fault_kind, "phase": self.phase, "robot": self.robot,
                      "action": self.action, "by": self.by, "host": self.host, "pids": list(self.pids)})

    @classmethod
    def decode(cls, payload: bytes) -> FaultAck:
        """A checked acknowledgement, or ProtocolError naming the field."""
        k = cls.KIND
        o = _control_unpack(k, payload)
        _check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(fault=_int(k, "fault", o["fault"]),
                   fault_kind=_one_of(k, "fault_kind", o["fault_kind"], PROCESS_FAULT_KINDS),
                   phase=_one_of(k, "phase", o["phase"], FAULT_PHASES), robot=_int(k, "robot", o["robot"]),
                   action=_str(k, "action", o["action"], 128), by=_str(k, "by", o["by"], 128),
                   host=_str(k, "host", o["host"], 256), pids=_ids(k, "pids", o.get("pids", [])))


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
        return _pack({"robot": self.robot, "pid": self.pid, "host": self.host, "inc": self.inc,
                      "supervised": self.supervised})

    @classmethod
    def decode(cls, payload: bytes) -> RobotReport:
        """A checked report, or ProtocolError naming the field."""
        k = cls.KIND
        o = _control_unpack(k, payload)
        _check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(robot=_int(k, "robot", o["robot"]), pid=_int(k, "pid", o["pid"], 1),
                   host=_str(k, "host", o["host"], 256), inc=_str(k, "inc", o["inc"], 64),
                   supervised=_bool(k, "supervised", o["supervised"]))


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
        return _pack({"robot": self.robot, "pid": self.pid, "sent": self.sent})

    @classmethod
    def decode(cls, payload: bytes) -> BabbleReport:
        """A checked report, or ProtocolError naming the field."""
        k = cls.KIND
        o = _control_unpack(k, payload)
        _check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(robot=_int(k, "robot", o["robot"]), pid=_int(k, "pid", o["pid"], 1),
                   sent=_int(k, "sent", o["sent"]))


FAULT_MESSAGES: dict[str, type[FaultAnnouncement | FaultAck | RobotReport | BabbleReport]] = {
    cls.KIND: cls for cls in (FaultAnnouncement, FaultAck, RobotReport, BabbleReport)}
FAULT_DECODERS = {kind: cls.decode for kind, cls in FAULT_MESSAGES.items()}
