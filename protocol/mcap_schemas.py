"""MCAP channel and schema registry: how each message type is described in a log.

Payloads are recorded unchanged with message encoding `msgpack`; each type's schema
is a JSON Schema of the decoded map (msgpack's data model is JSON's plus bytes).

The schemas are generated from the message definitions, so they cannot drift from
what the decoders take: the properties are `v` plus the fields each decoder requires
and accepts (`REQUIRED`, `OPTIONAL` in protocol/messages.py), `required` is `v` plus
`REQUIRED`, and each property's type comes from the dataclass field's annotation
(or, where an annotation says too little, such as a numpy array or an enumerated
string, from `_DESCRIBED` below). The control plane's messages (protocol/control.py) have
schemas made the same way; they travel on queries, not on recorded keys. A schema is informational for readers: zenform
reads a log by its topics and its own decoders, whatever schema bytes it holds.
"""

from __future__ import annotations

import json
from typing import Any

from .control import FAULT_MESSAGES, FAULT_PHASES, PROCESS_FAULT_KINDS, REPLY_CLASSES
from .messages import FEEDFORWARD_MODES, ROBOT_MODELS, VERSION, Cmd, Event, Goal, Sense, WorldState

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
PROFILE = "zenform"

_num = {"type": "number"}
_int = {"type": "integer", "minimum": 0}
_null = {"type": "null"}
_vec2 = {"type": "array", "items": _num, "minItems": 2, "maxItems": 2}
_vec4 = {"type": "array", "items": _num, "minItems": 4, "maxItems": 4}
_ids = {"type": "array", "items": _int}
_f8_bytes = {"type": "string", "contentEncoding": "binary", "description": "little-endian float64, (N, 2) row-major"}

# A field's schema from its dataclass annotation (a string: the messages module defers them).
_BY_ANNOTATION: dict[str, dict[str, Any]] = {
    "int": _int,
    "float": _num,
    "str": {"type": "string"},
    "int | None": {"oneOf": [_int, _null]},
    "tuple[int, ...]": _ids,
    "tuple[str, ...]": {"type": "array", "items": {"type": "string"}},
    "Vec2": _vec2,
    "Vec2 | None": {"oneOf": [_vec2, _null]},
    "Vec4": _vec4,
    "Vec4 | None": {"oneOf": [_vec4, _null]},
    "dict[str, Any]": {"type": "object"},
    "bool": {"type": "boolean"},
}

# Fields whose annotation does not say what travels (numpy arrays as bytes, an enumerated string).
_DESCRIBED: dict[str, dict[str, dict[str, Any]]] = {
    "goal": {"feedforward": {"enum": list(FEEDFORWARD_MODES)},
             "model": {"enum": list(ROBOT_MODELS), "description": "what the body is; absent: point"},
             "law": {"type": "string", "description": "a plug-in law's import path; absent: the paper's law"},
             "law_params": {"type": "string", "description": "the plug-in law's params, a JSON object as text"},
             "law_deadline_s": {"type": "number", "description": "how long the plug-in law may take per sense, s"}},
    "sense": {
        "heading": {"oneOf": [_num, _null], "description": "unicycle only: the robot's own heading, rad"},
        "vel": {"oneOf": [_vec2, _null], "description": "double integrator only: the robot's own velocity, m/s"},
    },
    "cmd": {"inc": {"type": "string", "description": "the robot process's incarnation"},
            "u": {**_vec2, "description": "the model's input: point (vx, vy) m/s, unicycle (v m/s, omega rad/s), "
                                          "double integrator (ax, ay) m/s^2"}},
    "world_state": {
        "pos": {**_f8_bytes, "description": "little-endian float64, (N, 2) row-major: each robot's reference point, m"},
        "vel": {**_f8_bytes, "description": "little-endian float64, (N, 2) row-major: the reference point's velocity, m/s"},
        "alive": {"type": "string", "contentEncoding": "binary", "description": "uint8 per robot: process up"},
        "present": {"type": "string", "contentEncoding": "binary", "description": "uint8 per robot: body on the plane"},
        "heading": {"type": "string", "contentEncoding": "binary",
                    "description": "little-endian float64 per robot: heading, rad (models with one)"},
    },
    "fault_announcement": {"fault_kind": {"enum": list(PROCESS_FAULT_KINDS)}, "phase": {"enum": list(FAULT_PHASES)}},
    "fault_ack": {"fault_kind": {"enum": list(PROCESS_FAULT_KINDS)}, "phase": {"enum": list(FAULT_PHASES)}},
}


def _pairs(items: dict[str, Any], what: str) -> dict[str, Any]:
    """A map robot id -> value, as it travels: a list of [robot, value] pairs (`items`: what either
    of a pair may be; the subset of JSON Schema used here has no per-position items)."""
    pair = {"type": "array", "items": items, "minItems": 2, "maxItems": 2}
    return {"type": "array", "items": pair, "description": f"[robot, {what}] pairs"}


_DESCRIBED.update({
    "sensing_answer": {"take": _pairs(_int, "the tick it is the relay's from"),
                       "give": _pairs({"oneOf": [_int, _null]}, "the tick it is the world's from, or null"),
                       "refused": _pairs({"oneOf": [_int, {"type": "string"}]}, "why it was not handed over")},
    "fault_plan": {"faults": {"type": "array", "items": {"type": "object"},
                              "description": "fault tables as a scenario's [[faults]], times from the world's now"}},
})

MESSAGE_CLASSES: dict[str, Any] = {"sense": Sense, "goal": Goal, "cmd": Cmd, "world_state": WorldState,
                                    "event": Event, **FAULT_MESSAGES, **REPLY_CLASSES}


def message_schema(message_type: str) -> dict[str, Any]:
    """The JSON Schema of one message type's decoded map, generated from its class (see above)."""
    cls = MESSAGE_CLASSES[message_type]
    described = _DESCRIBED.get(message_type, {})
    annotations = cls.__annotations__
    props: dict[str, Any] = {"v": {"const": VERSION}}
    for name in (*cls.REQUIRED, *cls.OPTIONAL):
        if name in described:
            props[name] = described[name]
        elif annotations.get(name) in _BY_ANNOTATION:
            props[name] = _BY_ANNOTATION[annotations[name]]
        else:
            raise TypeError(f"{cls.__name__}.{name}: annotation {annotations.get(name)!r} has no schema; "
                            "describe the field in protocol/mcap_schemas.py")
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": cls.__name__, "type": "object",
            "properties": props, "required": ["v", *cls.REQUIRED], "additionalProperties": False}


SCHEMAS: dict[str, tuple[str, dict]] = {
    **{kind: (f"zenform.{cls.__name__}", message_schema(kind)) for kind, cls in MESSAGE_CLASSES.items()},
    "unknown": ("zenform.Unknown", {"title": "bytes on a zenform key that carries no known type"}),
}


def schema_for(message_type: str | None) -> tuple[str, bytes]:
    """The schema name and bytes the recorder registers for a message type (None: unknown)."""
    name, schema = SCHEMAS.get(message_type or "unknown", SCHEMAS["unknown"])
    return name, json.dumps(schema, sort_keys=True).encode()
