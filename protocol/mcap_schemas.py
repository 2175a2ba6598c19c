"""MCAP channel and schema registry: how each message type is described in a log.

Payloads are recorded unchanged with message encoding `msgpack`; each type's schema
is a JSON Schema of the decoded map (msgpack's data model is JSON's plus bytes).
"""

from __future__ import annotations

import json

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
PROFILE = "zenform"

_num = {"type": "number"}
_int = {"type": "integer", "minimum": 0}
_vec4 = {"type": "array", "items": _num, "minItems": 4, "maxItems": 4}
_opt_vec4 = {"oneOf": [_vec4, {"type": "null"}]}
_f8_bytes = {"type": "string", "contentEncoding": "binary", "description": "little-endian float64, (N, 2) row-major"}


def _schema(title: str, props: dict, required: list[str]) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": {"v": {"const": 1}, **props}, "required": ["v", *required],
            "additionalProperties": False}


SCHEMAS: dict[str, tuple[str, dict]] = {
    "sense": ("zenform.Sense", _schema("Sense", {
        "tick": _int, "t_ns": _int, "target": _vec4, "next": _opt_vec4, "prev": _opt_vec4,
        "target_vel": {"oneOf": [{"type": "array", "items": _num, "minItems": 2, "maxItems": 2}, {"type": "null"}]},
    }, ["tick", "t_ns", "target"])),
    "goal": ("zenform.Goal", _schema("Goal", {
        "seq": _int, "t_ns": _int, "radius_m": _num, "gap_next_rad": _num, "gap_prev_rad": _num,
        "k_r": _num, "k_theta": _num, "k_w": _num, "omega0_rad_s": _num,
        "feedforward": {"enum": ["known", "dob", "none"]}, "dob_tau_s": _num, "max_speed_mps": _num,
        "eps_rho_m": _num, "holder": {"type": "string"},
    }, ["seq", "t_ns", "radius_m", "gap_next_rad", "gap_prev_rad"])),
    "cmd": ("zenform.Cmd", _schema("Cmd", {
        "tick": _int, "t_ns": _int, "u": {"type": "array", "items": _num, "minItems": 2, "maxItems": 2},
        "inc": {"type": "string", "description": "the robot process's incarnation"},
    }, ["tick", "t_ns", "u"])),
    "world_state": ("zenform.WorldState", _schema("WorldState", {
        "tick": _int, "t_ns": _int, "pos": _f8_bytes, "vel": _f8_bytes,
        "alive": {"type": "string", "contentEncoding": "binary", "description": "uint8 per robot: process up"},
        "present": {"type": "string", "contentEncoding": "binary", "description": "uint8 per robot: body on the plane"},
        "target": _vec4,
    }, ["tick", "t_ns", "pos", "vel", "alive", "target"])),
    "event": ("zenform.Event", _schema("Event", {
        "t_ns": _int, "kind": {"type": "string"}, "source": {"type": "string"},
        "robot": {"oneOf": [_int, {"type": "null"}]}, "detail": {"type": "string"}, "data": {"type": "object"},
    }, ["t_ns", "kind", "source"])),
    "unknown": ("zenform.Unknown", {"title": "bytes on a zenform key that carries no known type"}),
}


def schema_for(message_type: str | None) -> tuple[str, bytes]:
    name, schema = SCHEMAS.get(message_type or "unknown", SCHEMAS["unknown"])
    return name, json.dumps(schema, sort_keys=True).encode()
