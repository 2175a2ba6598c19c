"""Reading TOML data: typed getters whose every refusal is one `ScenarioError` line.

Owns `ScenarioError` and `Table`, the checked view of one (sub-)table that names the
dotted field on failure and refuses unknown keys. What the tables of a scenario or a
fault plan must contain is in `world.scenario.file` and `world.scenario.faultplan`; this module
imports no other part of the world.
"""

from __future__ import annotations

import math
import sys
from typing import Any, NoReturn

from protocol.errors import BadInput
from protocol.messages import MAX_MAGNITUDE

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as the tomli package (a dependency there only)
    import tomli as tomllib

# `tomllib` is the one place the project picks its TOML parser: everything that reads TOML
# imports it from here.
__all__ = ["REQUIRED", "ScenarioError", "Table", "tomllib", "type_name"]


class ScenarioError(BadInput):
    """A refused scenario: `<file>: <dotted.field>: <what was expected>` on one line."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        super().__init__(f"{source}: {field}: {problem}" if field else f"{source}: {problem}")


REQUIRED: Any = object()  # the default of a getter whose key must be present


def type_name(value: Any) -> str:
    """What a TOML value is, in words for an error line ("an integer", "a table")."""
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


class Table:
    """One TOML table being read: typed getters that name the dotted field on failure,
    and `finish()`, which refuses any key that no getter asked for."""

    def __init__(self, data: Any, path: str, source: str) -> None:
        self.path, self.source = path, source
        if not isinstance(data, dict):
            self._fail_at(path, f"expected a table, got {type_name(data)}")
        self.data: dict[str, Any] = data
        self.used: list[str] = []

    def field(self, key: str) -> str:
        """The dotted name of `key` in this table, as error lines print it."""
        return f"{self.path}.{key}" if self.path else key

    def _fail_at(self, field: str, problem: str) -> NoReturn:
        raise ScenarioError(self.source, field, problem)

    def fail(self, key: str, problem: str) -> NoReturn:
        """Refuse `key` of this table: raise its one-line ScenarioError."""
        self._fail_at(self.field(key), problem)

    def raw(self, key: str, default: Any = REQUIRED) -> Any:
        """The value as written, unchecked; the key counts as read (see `finish`)."""
        self.used.append(key)
        if key in self.data:
            return self.data[key]
        if default is REQUIRED:
            self.fail(key, "missing (required)")
        return default

    def number(self, key: str, default: Any = REQUIRED, *, gt: float | None = None,
               ge: float | None = None, le: float | None = None) -> float:
        """A finite number (an integer or a float, not a boolean) within the given bounds."""
        value = self.raw(key, default)
        if key not in self.data:
            return value
        return _check_number(value, self.field(key), self.source, gt=gt, ge=ge, le=le)

    def integer(self, key: str, default: Any = REQUIRED, *, ge: int | None = None,
                le: int | None = None) -> int:
        """An integer (not a boolean) within the given bounds."""
        value = self.raw(key, default)
        if key not in self.data:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"expected an integer, got {type_name(value)}")
        if ge is not None and value < ge:
            self.fail(key, f"must be >= {ge}, got {value}")
        if le is not None and value > le:
            self.fail(key, f"must be <= {le}, got {value}")
        return value

    def string(self, key: str, default: Any = REQUIRED, choices: tuple[str, ...] | None = None,
               what: str = "one of") -> str:
        """A string, one of `choices` if given."""
        value = self.raw(key, default)
        if not isinstance(value, str):
            self.fail(key, f"expected a string, got {type_name(value)}")
        if choices is not None and value not in choices:
            self.fail(key, f"{what} {value!r} (expected one of {', '.join(choices)})")
        return value

    def kind(self, default: Any, choices: tuple[str, ...]) -> str:
        """The table's `kind`, one of `choices`."""
        return self.string("kind", default, choices, what="unknown kind")

    def boolean(self, key: str, default: Any = REQUIRED) -> bool:
        """A boolean: `true` or `false`, nothing that merely reads as one."""
        value = self.raw(key, default)
        if not isinstance(value, bool):
            self.fail(key, f"expected true or false, got {type_name(value)}")
        return value

    def numbers(self, key: str, *, length: int | None = None, gt: float | None = None) -> tuple[float, ...]:
        """A required array of numbers, `length` of them if given."""
        value = self.raw(key)
        if not isinstance(value, list):
            self.fail(key, f"expected an array of numbers, got {type_name(value)}")
        if length is not None and len(value) != length:
            self.fail(key, f"expected {length} entries (one per robot, robots.count = {length}), got {len(value)}")
        return tuple(_check_number(x, f"{self.field(key)}[{i}]", self.source, gt=gt) for i, x in enumerate(value))

    def vec2(self, key: str, default: Any = REQUIRED) -> tuple[float, float]:
        """[x, y], two finite numbers."""
        value = self.raw(key, default)
        if key not in self.data:
            return value
        return _check_vec2(value, self.field(key), self.source)

    def points(self, key: str, *, length: int | None = None) -> tuple[tuple[float, float], ...]:
        """A required non-empty array of [x, y] pairs, `length` of them if given."""
        value = self.raw(key)
        if not isinstance(value, list) or not value:
            self.fail(key, f"expected a non-empty array of [x, y] pairs, got {type_name(value)}")
        if length is not None and len(value) != length:
            self.fail(key, f"expected {length} points (one per robot, robots.count = {length}), got {len(value)}")
        return tuple(_check_vec2(p, f"{self.field(key)}[{i}]", self.source) for i, p in enumerate(value))

    def table(self, key: str) -> Table:
        """A sub-table (or inline table); an absent one reads as empty, so defaults apply."""
        return Table(self.raw(key, {}), self.field(key), self.source)

    def tables(self, key: str) -> list[Table]:
        """An array of tables (`[[key]]`), each named `key[i]`."""
        value = self.raw(key, [])
        if not isinstance(value, list):
            self.fail(key, f"expected an array of tables, got {type_name(value)}")
        return [Table(item, f"{self.field(key)}[{i}]", self.source) for i, item in enumerate(value)]

    def finish(self) -> None:
        """Refuse the first key that no getter read (a typo, or a field of another kind)."""
        for key in self.data:
            if key not in self.used:
                expected = ", ".join(sorted(set(self.used))) or "no keys"
                self.fail(key, f"unknown key (expected one of {expected})")


def _check_number(value: Any, field: str, source: str, *, gt: float | None = None,
                  ge: float | None = None, le: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(source, field, f"expected a number, got {type_name(value)}")
    try:
        x = float(value)
    except OverflowError:  # a TOML integer beyond any float
        raise ScenarioError(source, field, f"must be finite, got an integer of {len(str(abs(value)))} digits") from None
    if not math.isfinite(x):
        raise ScenarioError(source, field, f"must be finite, got {x}")
    if abs(x) > MAX_MAGNITUDE:  # what a message may carry; beyond it areas and ranges overflow
        raise ScenarioError(source, field, f"magnitude {abs(x):.3g} exceeds {MAX_MAGNITUDE:.0e}")
    if gt is not None and not x > gt:
        raise ScenarioError(source, field, f"must be > {gt:g}, got {x:g}")
    if ge is not None and not x >= ge:
        raise ScenarioError(source, field, f"must be >= {ge:g}, got {x:g}")
    if le is not None and not x <= le:
        raise ScenarioError(source, field, f"must be <= {le:g}, got {x:g}")
    return x


def _check_vec2(value: Any, field: str, source: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise ScenarioError(source, field, "expected [x, y], two numbers")
    return (_check_number(value[0], f"{field}[0]", source), _check_number(value[1], f"{field}[1]", source))
