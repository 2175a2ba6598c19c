"""The checks every protocol message makes of its fields at decode, shared by the data plane's
messages (protocol.messages) and the control plane's (protocol.control).

A payload is a msgpack map with a version field `v`. Each check takes the message's kind and
the field's name, returns the value as the message holds it, or raises one `ProtocolError`
naming both: nothing past the decoder re-checks.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack

from .errors import ProtocolError

VERSION = 1

# The largest magnitude of any number a sense, goal or command carries (m, m/s, rad, gains).
# Finite is not enough: a command of 1e308 m/s overflows the world's first square to inf and
# poisons every robot's sensing after it. Any product of a few numbers up to 1e12 is finite.
MAX_MAGNITUDE = 1e12


def pack(obj: Any) -> bytes:
    """The msgpack bytes of a message map (or of one value of it)."""
    return msgpack.packb(obj, use_bin_type=True)


def unpack(kind: str, payload: Any, max_bytes: int) -> dict[str, Any]:
    """The map a payload of at most `max_bytes` holds, of this build's version."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise ProtocolError(kind, "", "payload is not bytes")
    if len(payload) > max_bytes:
        raise ProtocolError(kind, "", f"payload of {len(payload)} bytes exceeds {max_bytes}")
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


def check_keys(kind: str, obj: dict[str, Any], required: tuple[str, ...], optional: tuple[str, ...] = ()) -> None:
    """Every required field is there, and no field but these and `v`."""
    for name in required:
        if name not in obj:
            raise ProtocolError(kind, name, "missing")
    allowed = {"v", *required, *optional}
    for name in obj:
        if name not in allowed:
            raise ProtocolError(kind, str(name), "unknown field")


def integer(kind: str, name: str, value: Any, minimum: int = 0) -> int:
    """An integer in [minimum, 2**63) (a boolean is not one)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError(kind, name, f"expected an integer, got {type(value).__name__}")
    if value < minimum or value >= 1 << 63:
        raise ProtocolError(kind, name, f"out of range ({value})")
    return value


def number(kind: str, name: str, value: Any) -> float:
    """A number within ±MAX_MAGNITUDE, as a float (NaN and infinities are refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(kind, name, f"expected a number, got {type(value).__name__}")
    value = float(value)
    if not -MAX_MAGNITUDE <= value <= MAX_MAGNITUDE:  # NaN fails this too
        raise ProtocolError(kind, name, "not finite" if not math.isfinite(value) else
                            f"magnitude {abs(value):.3g} exceeds {MAX_MAGNITUDE:.0e}")
    return value


def vector(kind: str, name: str, value: Any, n: int) -> tuple[float, ...]:
    """A list of n numbers, as a tuple of floats."""
    if not isinstance(value, list) or len(value) != n:
        raise ProtocolError(kind, name, f"expected a list of {n} numbers")
    return tuple(number(kind, f"{name}[{i}]", x) for i, x in enumerate(value))


def optional_vector(kind: str, name: str, value: Any, n: int) -> tuple[float, ...] | None:
    """None, or a `vector` of n numbers."""
    return None if value is None else vector(kind, name, value, n)


def string(kind: str, name: str, value: Any, max_len: int = 256) -> str:
    """A string of at most `max_len` characters."""
    if not isinstance(value, str):
        raise ProtocolError(kind, name, f"expected a string, got {type(value).__name__}")
    if len(value) > max_len:
        raise ProtocolError(kind, name, f"longer than {max_len} characters")
    return value


def boolean(kind: str, name: str, value: Any) -> bool:
    """A boolean (msgpack true or false)."""
    if not isinstance(value, bool):
        raise ProtocolError(kind, name, f"expected true or false, got {type(value).__name__}")
    return value


def one_of(kind: str, name: str, value: Any, allowed: tuple[str, ...]) -> str:
    """One of the strings `allowed`."""
    if value not in allowed or not isinstance(value, str):
        raise ProtocolError(kind, name, f"expected one of {', '.join(allowed)}, got {value!r}"[:200])
    return value


def integers(kind: str, name: str, value: Any, max_items: int, what: str = "integers") -> tuple[int, ...]:
    """A list of at most `max_items` `integer`s (`what` names them in the error)."""
    if not isinstance(value, list) or len(value) > max_items:
        raise ProtocolError(kind, name, f"expected a list of at most {max_items} {what}")
    return tuple(integer(kind, f"{name}[{i}]", x) for i, x in enumerate(value))


def plain(kind: str, name: str, value: Any, depth: int = 0) -> None:
    """JSON-like values only (maps with string keys, lists, finite numbers, strings, booleans,
    null), nested at most 4 deep."""
    if depth > 4:
        raise ProtocolError(kind, name, "nested too deep")
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise ProtocolError(kind, name, "keys must be strings")
            plain(kind, name, item, depth + 1)
    elif isinstance(value, list):
        for item in value:
            plain(kind, name, item, depth + 1)
    elif isinstance(value, float) and not math.isfinite(value):
        raise ProtocolError(kind, name, "not finite")
    elif value is not None and not isinstance(value, (bool, int, float, str)):
        raise ProtocolError(kind, name, f"unsupported value of type {type(value).__name__}")
