"""A tiny JSON Schema validator for the subset protocol/mcap_schemas.py uses.

It refuses a schema keyword it does not know, so a schema cannot pass a test by
using something this validator would silently skip. msgpack values: bytes are a
`string` only where the schema says `contentEncoding: binary`; a float is never an
`integer` (the decoders do not take 1.0 for a count either).
"""

from __future__ import annotations

from typing import Any

KEYWORDS = {"$schema", "title", "description", "type", "properties", "required", "additionalProperties",
            "items", "minItems", "maxItems", "minimum", "const", "enum", "oneOf", "contentEncoding"}


def _is(value: Any, type_name: str, binary: bool) -> bool:
    if type_name == "object":
        return isinstance(value, dict)
    if type_name == "array":
        return isinstance(value, list)
    if type_name == "string":
        return isinstance(value, str) or (binary and isinstance(value, bytes))
    if type_name == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if type_name == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if type_name == "null":
        return value is None
    if type_name == "boolean":
        return isinstance(value, bool)
    raise ValueError(f"unknown type {type_name!r}")


def errors(schema: dict[str, Any], value: Any, path: str = "$") -> list[str]:
    """Every way `value` fails `schema` (empty: valid), each as 'path: problem'."""
    unknown = set(schema) - KEYWORDS
    if unknown:
        raise ValueError(f"{path}: schema keywords this validator does not know: {sorted(unknown)}")
    out: list[str] = []
    if "type" in schema and not _is(value, schema["type"], schema.get("contentEncoding") == "binary"):
        return [f"{path}: expected {schema['type']}, got {type(value).__name__}"]
    if "const" in schema and not (value == schema["const"] and type(value) is not bool):
        out.append(f"{path}: expected {schema['const']!r}")
    if "enum" in schema and value not in schema["enum"]:
        out.append(f"{path}: expected one of {schema['enum']}")
    if "minimum" in schema and isinstance(value, (int, float)) and value < schema["minimum"]:
        out.append(f"{path}: below {schema['minimum']}")
    if "oneOf" in schema:
        passing = [s for s in schema["oneOf"] if not errors(s, value, path)]
        if len(passing) != 1:
            out.append(f"{path}: matches {len(passing)} of oneOf, not exactly 1")
    if isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            out.append(f"{path}: fewer than {schema['minItems']} items")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            out.append(f"{path}: more than {schema['maxItems']} items")
        if "items" in schema:
            for i, item in enumerate(value):
                out += errors(schema["items"], item, f"{path}[{i}]")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        out += [f"{path}: {name!r} missing" for name in schema.get("required", []) if name not in value]
        for name, item in value.items():
            if name in props:
                out += errors(props[name], item, f"{path}.{name}")
            elif schema.get("additionalProperties") is False:
                out.append(f"{path}: {name!r} not allowed")
    return out
