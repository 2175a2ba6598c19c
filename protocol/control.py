"""The control plane as typed messages: frozen dataclasses with msgpack codecs, validated at
decode like `protocol.messages` (a msgpack map with a version field `v`; decoding returns a
checked message or raises one `ProtocolError` naming the field).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import msgpack

from .errors import ProtocolError
from .messages import VERSION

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


def _fault_unpack(kind: str, payload: bytes) -> dict[str, Any]:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise ProtocolError(kind, "", "payload is not bytes")
    if len(payload) > MAX_FAULT_MESSAGE_BYTES:
        raise ProtocolError(kind, "", f"payload of {len(payload)} bytes exceeds {MAX_FAULT_MESSAGE_BYTES}")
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


def _fault_fields(kind: str, obj: dict[str, Any], required: tuple[str, ...], optional: tuple[str, ...]) -> None:
    for name in required:
        if name not in obj:
            raise ProtocolError(kind, name, "missing")
    for name in obj:
        if name != "v" and name not in required and name not in optional:
            raise ProtocolError(kind, str(name), "unknown field")


def _fault_int(kind: str, name: str, value: Any, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError(kind, name, f"expected an integer, got {type(value).__name__}")
    if value < minimum or value >= 1 << 63:
        raise ProtocolError(kind, name, f"out of range ({value})")
    return value


def _fault_str(kind: str, name: str, value: Any, max_len: int) -> str:
    if not isinstance(value, str):
        raise ProtocolError(kind, name, f"expected a string, got {type(value).__name__}")
    if len(value) > max_len:
        raise ProtocolError(kind, name, f"longer than {max_len} characters")
    return value


def _fault_ids(kind: str, name: str, value: Any) -> tuple[int, ...]:
    if not isinstance(value, list) or len(value) > MAX_FAULT_ROBOTS:
        raise ProtocolError(kind, name, f"expected a list of at most {MAX_FAULT_ROBOTS} integers")
    return tuple(_fault_int(kind, f"{name}[{i}]", x) for i, x in enumerate(value))


def _fault_one_of(kind: str, name: str, value: Any, allowed: tuple[str, ...]) -> str:
    if value not in allowed or not isinstance(value, str):
        raise ProtocolError(kind, name, f"expected one of {', '.join(allowed)}, got {value!r}"[:200])
    return value


def _fault_bool(kind: str, name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ProtocolError(kind, name, f"expected true or false, got {type(value).__name__}")
    return value


def _fault_pack(obj: dict[str, Any]) -> bytes:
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
        return _fault_pack({"t_ns": self.t_ns, "fault": self.fault, "fault_kind": self.fault_kind, "phase": self.phase,
                      "robots": list(self.robots), "detail": self.detail})

    @classmethod
    def decode(cls, payload: bytes) -> FaultAnnouncement:
        """A checked announcement, or ProtocolError naming the field."""
        k = cls.KIND
        o = _fault_unpack(k, payload)
        _fault_fields(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(t_ns=_fault_int(k, "t_ns", o["t_ns"]), fault=_fault_int(k, "fault", o["fault"]),
                   fault_kind=_fault_one_of(k, "fault_kind", o["fault_kind"], PROCESS_FAULT_KINDS),
                   phase=_fault_one_of(k, "phase", o["phase"], FAULT_PHASES), robots=_fault_ids(k, "robots", o["robots"]),
                   detail=_fault_str(k, "detail", o.get("detail", ""), 1024))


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
        return _fault_pack({"fault": self.fault, "fault_kind": self.fault_kind, "phase": self.phase, "robot": self.robot,
                      "action": self.action, "by": self.by, "host": self.host, "pids": list(self.pids)})

    @classmethod
    def decode(cls, payload: bytes) -> FaultAck:
        """A checked acknowledgement, or ProtocolError naming the field."""
        k = cls.KIND
        o = _fault_unpack(k, payload)
        _fault_fields(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(fault=_fault_int(k, "fault", o["fault"]),
                   fault_kind=_fault_one_of(k, "fault_kind", o["fault_kind"], PROCESS_FAULT_KINDS),
                   phase=_fault_one_of(k, "phase", o["phase"], FAULT_PHASES), robot=_fault_int(k, "robot", o["robot"]),
                   action=_fault_str(k, "action", o["action"], 128), by=_fault_str(k, "by", o["by"], 128),
                   host=_fault_str(k, "host", o["host"], 256), pids=_fault_ids(k, "pids", o.get("pids", [])))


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
        return _fault_pack({"robot": self.robot, "pid": self.pid, "host": self.host, "inc": self.inc,
                      "supervised": self.supervised})

    @classmethod
    def decode(cls, payload: bytes) -> RobotReport:
        """A checked report, or ProtocolError naming the field."""
        k = cls.KIND
        o = _fault_unpack(k, payload)
        _fault_fields(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(robot=_fault_int(k, "robot", o["robot"]), pid=_fault_int(k, "pid", o["pid"], 1),
                   host=_fault_str(k, "host", o["host"], 256), inc=_fault_str(k, "inc", o["inc"], 64),
                   supervised=_fault_bool(k, "supervised", o["supervised"]))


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
        return _fault_pack({"robot": self.robot, "pid": self.pid, "sent": self.sent})

    @classmethod
    def decode(cls, payload: bytes) -> BabbleReport:
        """A checked report, or ProtocolError naming the field."""
        k = cls.KIND
        o = _fault_unpack(k, payload)
        _fault_fields(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(robot=_fault_int(k, "robot", o["robot"]), pid=_fault_int(k, "pid", o["pid"], 1),
                   sent=_fault_int(k, "sent", o["sent"]))


FAULT_MESSAGES: dict[str, type[FaultAnnouncement | FaultAck | RobotReport | BabbleReport]] = {
    cls.KIND: cls for cls in (FaultAnnouncement, FaultAck, RobotReport, BabbleReport)}
FAULT_DECODERS = {kind: cls.decode for kind, cls in FAULT_MESSAGES.items()}
