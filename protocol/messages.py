"""Message types on the bus: frozen dataclasses with msgpack codecs, validated at decode.

Every payload is a msgpack map with a version field `v`. Decoding either returns a
fully checked message or raises one `ProtocolError` naming the field; nothing past
this boundary re-checks. Vectors are relative ("other minus me") and in SI units.
Per-robot arrays in `WorldState` travel as little-endian float64 bytes: exact,
compact and cheap for thousands of robots.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from typing import Any, TypeVar

import msgpack

from . import fields
from .errors import ProtocolError
from .events import EventPayload, decode_data
from .fields import MAX_MAGNITUDE, VERSION, unpack  # unpack: a global, once per decode

FEEDFORWARD_MODES = ("known", "dob", "none")
# Robot models (world.scenario.specs): what a body is, what `Cmd.u` means, what a Sense adds of the robot's own state.
ROBOT_MODELS = ("point", "unicycle", "double_integrator")
# The goal fields each model's parameters take (all > 0), encoded only for that model.
MODEL_GOAL_FIELDS = {"point": (), "unicycle": ("offset_m", "model_max_speed_mps", "max_turn_rate_rad_s"),
                     "double_integrator": ("max_accel_mps2", "inner_gain_per_s")}

# Accepted payload sizes: a cap at the wire so a flood of huge payloads costs nothing.
MAX_BYTES = {
    "sense": 1024,
    "cmd": 512,
    "goal": 2048,
    "event": 256 * 1024,
    "world_state": 64 * 1024 * 1024,
}


Vec2 = tuple[float, float]
Vec4 = tuple[float, float, float, float]


def _fast_vec(value: Any, n: int) -> bool:
    """True only if `value` is a list of n floats within ±MAX_MAGNITUDE (NaN fails the comparison).
    False sends the message down the full check, which has the last word and names the field."""
    if type(value) is not list or len(value) != n:
        return False
    for x in value:
        if type(x) is not float or not -MAX_MAGNITUDE <= x <= MAX_MAGNITUDE:
            return False
    return True


def _fast_count(value: Any) -> bool:
    return type(value) is int and 0 <= value < 1 << 63


_SENSE_FIELDS = frozenset(("v", "tick", "t_ns", "target", "next", "prev", "target_vel"))
_SENSE_OWN_FIELDS = (_SENSE_FIELDS | {"heading"}, _SENSE_FIELDS | {"vel"})  # a unicycle's, a double integrator's
_CMD_FIELDS = frozenset(("v", "tick", "t_ns", "u", "inc"))


@dataclass(frozen=True, slots=True)
class Sense:
    """What robot i perceives at one tick (world -> robot).

    `target`, `next`, `prev` are (dx, dy, dvx, dvy) of the target / the next CCW robot /
    the previous one, relative to robot i ("other minus me"). A neighbour is None when
    it is not sensed. `target_vel` is the target's broadcast velocity, used only by
    the `known` feed-forward.

    The robot's own state, for the models that need it and absent for a point (whose
    sense bytes are unchanged): `heading`, a unicycle's own heading θ (rad, its
    compass or odometry), and `vel`, a double integrator's own velocity (m/s, its
    odometry or IMU), both absolute and noise-free.
    """

    tick: int
    t_ns: int
    target: Vec4
    next: Vec4 | None = None
    prev: Vec4 | None = None
    target_vel: Vec2 | None = None
    heading: float | None = None
    vel: Vec2 | None = None

    # The fields `decode` requires and the ones it also accepts (besides `v`); the log's schemas too.
    REQUIRED = ("tick", "t_ns", "target")
    OPTIONAL = ("next", "prev", "target_vel", "heading", "vel")

    def encode(self) -> bytes:
        """The msgpack bytes of this sense, as `decode` reads them back (`heading`, `vel` only when set)."""
        obj: dict[str, Any] = {"v": VERSION, "tick": self.tick, "t_ns": self.t_ns, "target": list(self.target),
                               "next": None if self.next is None else list(self.next),
                               "prev": None if self.prev is None else list(self.prev),
                               "target_vel": None if self.target_vel is None else list(self.target_vel)}
        if self.heading is not None:
            obj["heading"] = float(self.heading)
        if self.vel is not None:
            obj["vel"] = [float(self.vel[0]), float(self.vel[1])]
        return fields.pack(obj)

    @classmethod
    def decode(cls, payload: bytes) -> Sense:
        """A sense from the wire: a world's own map in one pass, anything else checked field by field; ProtocolError if bad."""
        k = "sense"
        o = unpack(k, payload, MAX_BYTES[k])
        # The hot path: what the world sends, checked in one pass; anything else takes the full check.
        keys = o.keys()
        if keys == _SENSE_FIELDS and _fast_count(o["tick"]) and _fast_count(o["t_ns"]):
            target, nxt, prv, tv = o["target"], o["next"], o["prev"], o["target_vel"]
            if (_fast_vec(target, 4) and (nxt is None or _fast_vec(nxt, 4)) and (prv is None or _fast_vec(prv, 4))
                    and (tv is None or _fast_vec(tv, 2))):
                return cls(o["tick"], o["t_ns"], tuple(target), None if nxt is None else tuple(nxt),
                           None if prv is None else tuple(prv), None if tv is None else tuple(tv))
        elif o.keys() in _SENSE_OWN_FIELDS and _fast_count(o["tick"]) and _fast_count(o["t_ns"]):
            target, nxt, prv, tv = o["target"], o["next"], o["prev"], o["target_vel"]
            heading, vel = o.get("heading"), o.get("vel")
            if (_fast_vec(target, 4) and (nxt is None or _fast_vec(nxt, 4)) and (prv is None or _fast_vec(prv, 4))
                    and (tv is None or _fast_vec(tv, 2)) and (heading is None or _fast_vec([heading], 1))
                    and (vel is None or _fast_vec(vel, 2))):
                return cls(o["tick"], o["t_ns"], tuple(target), None if nxt is None else tuple(nxt),
                           None if prv is None else tuple(prv), None if tv is None else tuple(tv),
                           heading, None if vel is None else (vel[0], vel[1]))
        fields.check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        heading = o.get("heading")
        return cls(
            tick=fields.integer(k, "tick", o["tick"]),
            t_ns=fields.integer(k, "t_ns", o["t_ns"]),
            target=fields.vector(k, "target", o["target"], 4),  # type: ignore[arg-type]
            next=fields.optional_vector(k, "next", o.get("next"), 4),  # type: ignore[arg-type]
            prev=fields.optional_vector(k, "prev", o.get("prev"), 4),  # type: ignore[arg-type]
            target_vel=fields.optional_vector(k, "target_vel", o.get("target_vel"), 2),  # type: ignore[arg-type]
            heading=None if heading is None else fields.number(k, "heading", heading),
            vel=fields.optional_vector(k, "vel", o.get("vel"), 2),  # type: ignore[arg-type]
        )


def encode_senses(tick: int, t_ns: int, target: Any, next: Any, prev: Any, target_vel: Vec2) -> list[bytes]:
    """`Sense(tick, t_ns, target[i], next[i], prev[i], target_vel).encode()` for every row i at once, byte
    for byte: (N, 4) float arrays in, one payload per robot out, with no Python object per field.
    Rows with a non-finite value (a neighbour not sensed) go through `Sense.encode`."""
    import numpy as np

    target, next, prev = (np.asarray(a, dtype=float) for a in (target, next, prev))
    n = target.shape[0]
    if n == 0:  # no rows: a strided view into an empty buffer is refused
        return []
    # The msgpack bytes of Sense.encode's map, fields in its order; every float is 0xcb + big-endian f8.
    head = b"\x87\xa1v" + fields.pack(VERSION) + b"\xa4tick" + fields.pack(tick) + b"\xa4t_ns" + fields.pack(t_ns)
    tail = b"\xaatarget_vel\x92" + b"".join(b"\xcb" + _f8(float(x)) for x in target_vel)
    template, groups = _sense_layout(head, tail)
    width = len(template)
    buf = np.empty((n, width), dtype=np.uint8)
    buf[:] = np.frombuffer(template, dtype=np.uint8)  # every row the template, broadcast
    for offset, values in zip(groups, (target, next, prev), strict=True):
        # The row's 4 floats of one vector, 9 bytes apart (0xcb + 8): written as big-endian
        # float64 straight into the row bytes, one strided copy a vector (not one a float).
        np.ndarray((n, 4), dtype=">f8", buffer=buf, offset=offset, strides=(width, 9))[:] = values
    out = list(_rows(n, width).unpack(buf))  # one bytes object a row, cut in C
    if not (np.isfinite(target).all() and np.isfinite(next).all() and np.isfinite(prev).all()):
        bad = ~(np.isfinite(target).all(axis=1) & np.isfinite(next).all(axis=1) & np.isfinite(prev).all(axis=1))
        for i in np.flatnonzero(bad).tolist():
            rn, rp = next[i].tolist(), prev[i].tolist()
            out[i] = Sense(tick, t_ns, tuple(target[i].tolist()), None if math.isnan(rn[0]) else tuple(rn),
                           None if math.isnan(rp[0]) else tuple(rp), target_vel).encode()
    return out


def _sense_layout(head: bytes, tail: bytes) -> tuple[bytes, tuple[int, int, int]]:
    """A Sense row with zeros for its 12 floats, and where each vector's first float starts
    (after its 0xcb)."""
    template, groups = bytearray(), []
    for key in (head + b"\xa6target\x94", b"\xa4next\x94", b"\xa4prev\x94"):
        template += key
        groups.append(len(template) + 1)
        template += (b"\xcb" + bytes(8)) * 4
    template += tail
    return bytes(template), (groups[0], groups[1], groups[2])


@functools.lru_cache(maxsize=8)
def _rows(n: int, width: int) -> Any:
    """A struct that cuts n rows of `width` bytes into n bytes objects at once (a slice a row in a
    Python loop took 2.2 ms at 10,000 robots, this 1.4 ms). A run meets few (n, width): the width
    changes only when the tick or the time needs a wider msgpack integer."""
    import struct

    return struct.Struct(f"{width}s" * n)


def _f8(x: float) -> bytes:
    import struct

    return struct.pack(">d", x)


@dataclass(frozen=True, slots=True)
class Goal:
    """Robot i's own goal and gains (world -> robot); `seq` grows when it changes.

    `model` is what the robot's body is (`ROBOT_MODELS`), with that model's parameters
    (`MODEL_GOAL_FIELDS`: a unicycle's offset of its reference point ahead of the axle,
    forward speed and turn rate limits; a double integrator's acceleration limit and
    velocity-loop gain). None of them is on the wire for a point, whose goal bytes are
    unchanged; the others are 0 when they do not belong to the model.
    """

    seq: int
    t_ns: int
    radius_m: float
    gap_next_rad: float  # a*_i: desired CCW angle from me to the next robot
    gap_prev_rad: float  # a*_{i-}: desired CCW angle from the previous robot to me
    k_r: float = 1.0
    k_theta: float = 1.0
    k_w: float = 0.0
    omega0_rad_s: float = 0.0
    feedforward: str = "known"
    dob_tau_s: float = 0.1
    max_speed_mps: float = 0.0  # 0 = unlimited
    eps_rho_m: float = 1e-6
    holder: str = ""  # in a reply to a robot's request: the incarnation its commands must carry
    model: str = "point"
    offset_m: float = 0.0  # unicycle: its reference point, this far ahead of the axle
    model_max_speed_mps: float = 0.0  # unicycle: |v|
    max_turn_rate_rad_s: float = 0.0  # unicycle: |ω|
    max_accel_mps2: float = 0.0  # double integrator: |a|
    inner_gain_per_s: float = 0.0  # double integrator: k_v of a = k_v (u - v)
    # A plug-in law (agents.plugin), absent for the paper's: its import path, its params as JSON
    # text (the scenario's [control.params]) and the time it may take per sense, s.
    law: str = ""
    law_params: str = ""
    law_deadline_s: float = 0.0

    _FLOATS = ("radius_m", "gap_next_rad", "gap_prev_rad", "k_r", "k_theta", "k_w",
               "omega0_rad_s", "dob_tau_s", "max_speed_mps", "eps_rho_m")
    _MODEL_FLOATS = ("offset_m", "model_max_speed_mps", "max_turn_rate_rad_s", "max_accel_mps2", "inner_gain_per_s")
    REQUIRED = ("seq", "t_ns", *_FLOATS, "feedforward")
    OPTIONAL = ("holder", "model", *_MODEL_FLOATS, "law", "law_params", "law_deadline_s")
    MAX_LAW_PARAMS_CHARS = 65536

    def encode(self) -> bytes:
        """The msgpack bytes of this goal (every gain as a float; `holder` and a plug-in law only when set)."""
        obj: dict[str, Any] = {"v": VERSION, "seq": self.seq, "t_ns": self.t_ns}
        for name in self._FLOATS:
            obj[name] = float(getattr(self, name))
        obj["feedforward"] = self.feedforward
        if self.holder:
            obj["holder"] = self.holder
        if self.model != "point":
            obj["model"] = self.model
            for name in MODEL_GOAL_FIELDS.get(self.model, ()):
                obj[name] = float(getattr(self, name))
        if self.law:
            obj["law"], obj["law_params"] = self.law, self.law_params
            obj["law_deadline_s"] = float(self.law_deadline_s)
        return fields.pack(obj)

    @classmethod
    def decode(cls, payload: bytes) -> Goal:
        """A goal from the wire, each field checked (gains > 0, a known feed-forward); ProtocolError if bad."""
        k = "goal"
        o = unpack(k, payload, MAX_BYTES[k])
        fields.check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        values = {name: fields.number(k, name, o[name]) for name in cls._FLOATS}
        for name in ("radius_m", "gap_next_rad", "gap_prev_rad", "k_r", "k_theta", "dob_tau_s", "eps_rho_m"):
            if values[name] <= 0:
                raise ProtocolError(k, name, "must be > 0")
        for name in ("k_w", "max_speed_mps"):
            if values[name] < 0:
                raise ProtocolError(k, name, "must be >= 0")
        ff = fields.string(k, "feedforward", o["feedforward"])
        if ff not in FEEDFORWARD_MODES:
            raise ProtocolError(k, "feedforward", f"expected one of {', '.join(FEEDFORWARD_MODES)}")
        model = fields.string(k, "model", o.get("model", "point"))
        if model not in ROBOT_MODELS:
            raise ProtocolError(k, "model", f"expected one of {', '.join(ROBOT_MODELS)}")
        wanted = MODEL_GOAL_FIELDS[model]
        for name in cls._MODEL_FLOATS:
            if name in wanted:
                if name not in o:
                    raise ProtocolError(k, name, f"missing (required for model {model})")
                values[name] = fields.number(k, name, o[name])
                if values[name] <= 0:
                    raise ProtocolError(k, name, "must be > 0")
            elif name in o:
                raise ProtocolError(k, name, f"not a parameter of model {model}")
        law = fields.string(k, "law", o.get("law", ""), 200)
        params = fields.string(k, "law_params", o.get("law_params", ""), cls.MAX_LAW_PARAMS_CHARS)
        deadline = 0.0
        if law:
            try:
                if not isinstance(json.loads(params or "{}"), dict):
                    raise ValueError("not an object")
            except ValueError as exc:
                raise ProtocolError(k, "law_params", f"not a JSON object ({str(exc)[:80]})") from None
            deadline = fields.number(k, "law_deadline_s", o.get("law_deadline_s", 1.0))
            if deadline <= 0:
                raise ProtocolError(k, "law_deadline_s", "must be > 0")
        elif params or "law_deadline_s" in o:
            raise ProtocolError(k, "law_params" if params else "law_deadline_s", "given without a law")
        return cls(seq=fields.integer(k, "seq", o["seq"]), t_ns=fields.integer(k, "t_ns", o["t_ns"]), feedforward=ff,
                   holder=fields.string(k, "holder", o.get("holder", ""), 64), model=model, law=law, law_params=params,
                   law_deadline_s=deadline, **values)


@dataclass(frozen=True, slots=True)
class Cmd:
    """Robot i's velocity command answering sensing tick `tick` (robot -> world).

    `inc` names the robot process holding the slot (its incarnation, granted by the
    world in reply to the robot's goal request, "<id>.<n>" for the n-th process to
    take the slot): the world applies commands on slot i only from that process, so
    a babbling or stale process cannot overwrite another robot's command.
    """

    tick: int
    t_ns: int
    u: Vec2
    inc: str = ""

    REQUIRED = ("tick", "t_ns", "u")
    OPTIONAL = ("inc",)

    def encode(self) -> bytes:
        """The msgpack bytes of this command."""
        return fields.pack({"v": VERSION, "tick": self.tick, "t_ns": self.t_ns, "u": [self.u[0], self.u[1]],
                      "inc": self.inc})

    @classmethod
    def decode(cls, payload: bytes) -> Cmd:
        """A command from the wire: a robot's own map in one pass, anything else checked field by field; ProtocolError if bad."""
        k = "cmd"
        o = unpack(k, payload, MAX_BYTES[k])
        if o.keys() == _CMD_FIELDS and _fast_count(o["tick"]) and _fast_count(o["t_ns"]) and _fast_vec(o["u"], 2):
            inc = o["inc"]
            if type(inc) is str and len(inc) <= 64:
                u = o["u"]
                return cls(o["tick"], o["t_ns"], (u[0], u[1]), inc)
        fields.check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        return cls(tick=fields.integer(k, "tick", o["tick"]), t_ns=fields.integer(k, "t_ns", o["t_ns"]),
                   u=fields.vector(k, "u", o["u"], 2), inc=fields.string(k, "inc", o.get("inc", ""), 64))  # type: ignore[arg-type]


def _array(kind: str, name: str, value: Any, dtype: str, n_items: int | None, width: int) -> Any:
    import numpy as np  # imported here so a robot process never pays for numpy

    if not isinstance(value, bytes):
        raise ProtocolError(kind, name, "expected bytes")
    itemsize = np.dtype(dtype).itemsize * width
    if len(value) % itemsize:
        raise ProtocolError(kind, name, f"length {len(value)} is not a multiple of {itemsize}")
    arr = np.frombuffer(value, dtype=dtype)
    if width > 1:
        arr = arr.reshape(-1, width)
    if n_items is not None and arr.shape[0] != n_items:
        raise ProtocolError(kind, name, f"expected {n_items} robots, got {arr.shape[0]}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise ProtocolError(kind, name, "not finite")
    return arr


@dataclass(frozen=True)
class WorldState:
    """The world's truth at one tick (world -> all): positions, velocities, liveness, target.

    `alive`: the robot's process is up; `present`: its body is on the plane (a lost
    robot under policy "hold" is present but not alive). Absent `present` means all.
    `heading`: each body's heading in rad, for robot models that have one (a unicycle's);
    None (and absent on the wire) for kinematic points. `pos` and `vel` are always those
    of each robot's reference point, the point it senses from and is sensed at.
    """

    tick: int
    t_ns: int
    pos: Any  # numpy (N, 2) m
    vel: Any  # numpy (N, 2) m/s
    alive: Any  # numpy (N,) bool
    target: Vec4  # x, y, vx, vy
    present: Any = None  # numpy (N,) bool
    heading: Any = None  # numpy (N,) rad, or None: a model without a heading

    REQUIRED = ("tick", "t_ns", "pos", "vel", "alive", "target")
    OPTIONAL = ("present", "heading")

    def encode(self) -> bytes:
        """The msgpack bytes of this state, arrays as raw little-endian bytes (`present` all True if None;
        `heading` only when set, so a point model's state is the same bytes as before headings)."""
        import numpy as np

        obj = {"v": VERSION, "tick": self.tick, "t_ns": self.t_ns,
               "pos": np.ascontiguousarray(self.pos, dtype="<f8").tobytes(),
               "vel": np.ascontiguousarray(self.vel, dtype="<f8").tobytes(),
               "alive": np.ascontiguousarray(self.alive, dtype="u1").tobytes(),
               "present": np.ascontiguousarray(
                   np.ones(len(self.alive), bool) if self.present is None else self.present,
                   dtype="u1").tobytes(),
               "target": [float(x) for x in self.target]}
        if self.heading is not None:
            obj["heading"] = np.ascontiguousarray(self.heading, dtype="<f8").tobytes()
        return fields.pack(obj)

    @classmethod
    def decode(cls, payload: bytes) -> WorldState:
        """A world state from the wire, arrays checked for shape and finiteness; ProtocolError if bad."""
        k = "world_state"
        o = unpack(k, payload, MAX_BYTES[k])
        fields.check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        pos = _array(k, "pos", o["pos"], "<f8", None, 2)
        n = pos.shape[0]
        vel = _array(k, "vel", o["vel"], "<f8", n, 2)

        def flags(name: str) -> Any:
            arr = _array(k, name, o[name], "u1", n, 1)
            if (arr > 1).any():
                raise ProtocolError(k, name, "expected 0 or 1")
            return arr.astype(bool)

        alive = flags("alive")  # required: _check_keys has seen it
        present = flags("present") if "present" in o else alive | True
        heading = _array(k, "heading", o["heading"], "<f8", n, 1) if o.get("heading") is not None else None
        return cls(tick=fields.integer(k, "tick", o["tick"]), t_ns=fields.integer(k, "t_ns", o["t_ns"]), pos=pos, vel=vel,
                   alive=alive, target=fields.vector(k, "target", o["target"], 4),  # type: ignore[arg-type]
                   present=present, heading=heading)


def _check_data(kind: str, value: Any, depth: int = 0) -> Any:
    if depth > 4:
        raise ProtocolError(kind, "data", "nested too deep")
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise ProtocolError(kind, "data", "keys must be strings")
            _check_data(kind, item, depth + 1)
    elif isinstance(value, list):
        for item in value:
            _check_data(kind, item, depth + 1)
    elif isinstance(value, float) and not math.isfinite(value):
        raise ProtocolError(kind, "data", "not finite")
    elif value is not None and not isinstance(value, (bool, int, float, str)):
        raise ProtocolError(kind, "data", f"unsupported value of type {type(value).__name__}")
    return value


@dataclass(frozen=True)
class Event:
    """Something that happened: a fault, a join or loss, a deadline miss, a rejection.

    `kind` is an `EventKind` value (or a kind this build does not know); `payload` is
    `data` as the kind's typed payload (see protocol.events).
    """

    t_ns: int
    kind: str
    source: str
    robot: int | None = None
    detail: str = ""
    data: dict[str, Any] = field(default_factory=dict)

    REQUIRED = ("t_ns", "kind", "source")
    OPTIONAL = ("robot", "detail", "data")

    @functools.cached_property
    def payload(self) -> EventPayload | None:
        """`data` as this kind's typed payload, decoded once (None if the kind has none).

        Raises ProtocolError naming the field if a known kind's data does not fit; an event
        read with `decode_event` has been checked already."""
        return decode_data(self.kind, self.data)

    def encode(self) -> bytes:
        """The msgpack bytes of this event (`data` as given: `Event.decode` checks it on the way in)."""
        return fields.pack({"v": VERSION, "t_ns": self.t_ns, "kind": self.kind, "source": self.source,
                      "robot": self.robot, "detail": self.detail, "data": self.data})

    @classmethod
    def decode(cls, payload: bytes) -> Event:
        """An event from the wire with its `data` checked JSON-like; `payload` is decoded on first use."""
        k = "event"
        o = unpack(k, payload, MAX_BYTES[k])
        fields.check_keys(k, o, cls.REQUIRED, cls.OPTIONAL)
        robot = o.get("robot")
        data = o.get("data", {})
        if not isinstance(data, dict):
            raise ProtocolError(k, "data", "expected a map")
        return cls(t_ns=fields.integer(k, "t_ns", o["t_ns"]), kind=fields.string(k, "kind", o["kind"], 64),
                   source=fields.string(k, "source", o["source"], 64),
                   robot=None if robot is None else fields.integer(k, "robot", robot),
                   detail=fields.string(k, "detail", o.get("detail", ""), 4096), data=_check_data(k, data))


def typed(event: Event) -> EventPayload | None:
    """The event's data as its kind's typed payload (None if the kind has none); ProtocolError if malformed.

    Decoded once per event and kept: `event.payload` is the same thing."""
    return event.payload


P = TypeVar("P", bound=EventPayload)


def payload_as(event: Event, cls: type[P]) -> P:
    """`event.payload` as the `cls` its kind has: how a reader of one kind's events gets typed fields.

    TypeError if the kind's payload is not a `cls` (a reader asking for the wrong class);
    ProtocolError, as `event.payload`, if a known kind's data does not fit."""
    payload = event.payload
    if not isinstance(payload, cls):
        raise TypeError(f"a {event.kind} event's payload is {type(payload).__name__}, not {cls.__name__}")
    return payload


def decode_event(payload: bytes) -> Event:
    """`Event.decode`, refusing also a known kind whose data does not fit its typed payload.

    What readers of the events take from the wire: `event.payload` is then ready and cannot raise."""
    event = Event.decode(payload)
    event.payload  # noqa: B018 - decoded here, at the wire, and kept
    return event


DECODERS = {"sense": Sense.decode, "goal": Goal.decode, "cmd": Cmd.decode,
            "world_state": WorldState.decode, "event": Event.decode}


def peek_time_ns(payload: bytes) -> int | None:
    """The `t_ns` of any zenform payload without a full decode (for the recorder)."""
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
        t = obj.get("t_ns") if isinstance(obj, dict) else None
        return t if isinstance(t, int) and not isinstance(t, bool) and 0 <= t < 1 << 63 else None
    except Exception:
        return None
