"""The study file: a base scenario, fixed changes, axes, a stopping rule and figures.

`load_study` reads and checks a study TOML file and expands every point into a validated
`Scenario` before anything runs, so a bad study is refused in one line (`StudyError`,
exit code 2): an axis naming a field the scenario does not have, an empty axis, a value
the scenario validator refuses (the line names the point). The format is in
docs/studies.md.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.errors import BadInput
from world.scenario.file import ScenarioError, load_scenario, parse_scenario
from world.scenario.specs import Scenario
from world.scenario.toml_reader import tomllib

from .limits import exact_unsupported, fast_unsupported

__all__ = ["ALIASES", "EXECUTORS", "FIGURE_KINDS", "METRICS", "Axis", "FigureSpec", "Point", "StopRule",
           "Study", "StudyError", "load_study"]

EXECUTORS = ("exact", "fast", "processes")
FIGURE_KINDS = ("line", "heatmap")
# Every metric a point reports, whatever the executor (docs/studies.md says what each is).
METRICS = ("radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m", "initial_min_pair_distance_m",
           "order_violations", "convergence_time_s", "sim_time_s", "stopped", "first_order_violation_s",
           "radial_error_tail_max_m", "spacing_error_tail_max_rad", "tail_ratio", "diverged")
ALIASES = {"robots": "robots.count", "seeds": "seed", "duration": "duration_s"}
STOP_UNTIL = ("end", "converged")
OVERLAYS = ("radial_closed_form", "delay_margin", "order_boundary", "n_squared")
MAX_POINTS = 100_000
_RANGE = re.compile(r"\s*(-?\d+)\s*\.\.\s*(-?\d+)\s*$")
_SPEC_KEYS = {"values", "from", "to", "num", "log", "fields"}
_PATH_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


class StudyError(BadInput):
    """A refused study: `<file>: <what was wrong>` on one line (exit code 2)."""


@dataclass(frozen=True)
class Axis:
    """One axis: its name (a column of the results), the scenario fields it sets, its values."""

    name: str
    fields: tuple[str, ...]
    values: tuple[Any, ...]


@dataclass(frozen=True)
class StopRule:
    """When a point ends: at `max_s`, or once converged (for `hold_s`), or once diverged.

    `diverged` bounds the formation error max(radial error / mean R, spacing error);
    `tail_s` is the window of the tail metrics (the last `tail_s` of the run, and the
    `tail_s` before it for `tail_ratio`).
    """

    max_s: float | None = None
    until: str = "end"
    hold_s: float = 0.0
    diverged: float | None = None
    tail_s: float = 1.0


@dataclass(frozen=True)
class FigureSpec:
    """One figure of the study (docs/studies.md): a line plot or a heat map of a metric."""

    kind: str
    x: str
    y: str
    file: str
    series: str | None = None  # line: one line per value of this axis
    facet: str | None = None  # heatmap: one panel per value of this axis
    value: str | None = None  # heatmap: the metric coloured
    logx: bool = False
    logy: bool = False
    logc: bool = False
    fit: str | None = None  # line: "power" fits y = a x^b and prints b
    overlay: str | None = None  # a theory curve (docs/studies.md: radial_closed_form, delay_margin)
    title: str = ""
    xlabel: str = ""
    ylabel: str = ""


@dataclass(frozen=True)
class Point:
    """One point of a study: its index, its axis values and the scenario it runs."""

    index: int
    values: dict[str, Any]
    scenario: Scenario

    @property
    def key(self) -> str:
        """The point's identity in the results file (its axis values as JSON)."""
        return json.dumps(self.values, sort_keys=False)

    def describe(self) -> str:
        """The axis values as `name=value, ...` for a one-line message."""
        return ", ".join(f"{k}={v}" for k, v in self.values.items())


@dataclass
class Study:
    """A checked study: where it came from, its points and how to run and draw them."""

    path: Path
    name: str
    description: str
    scenario_path: Path
    executor: str
    axes: list[Axis]
    stop: StopRule
    figures: list[FigureSpec]
    points: list[Point] = field(default_factory=list)
    digest: str = ""  # what the results file was made from: resuming checks it

    @property
    def axis_names(self) -> list[str]:
        """The axes' names, in file order (the results' leading columns)."""
        return [a.name for a in self.axes]


def _fail(path: Path, what: str) -> StudyError:
    return StudyError(f"{path}: {what}")


def _flatten(table: dict[str, Any], prefix: str, is_leaf) -> list[tuple[str, Any]]:
    """TOML's dotted keys (`control.k_w = 1`) nest tables: back to dotted names."""
    out: list[tuple[str, Any]] = []
    for key, value in table.items():
        name = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict) and not is_leaf(value):
            out += _flatten(value, name, is_leaf)
        else:
            out.append((name, value))
    return out


def _parse_path(path: str) -> list[str | int] | None:
    """`faults[0].delay_ms` -> ["faults", 0, "delay_ms"]; None if it is not a field path."""
    parts: list[str | int] = []
    for piece in path.split("."):
        m = _PATH_PART.match(piece)
        if not m:
            return None
        parts.append(m.group(1))
        parts += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    return parts


def _exists(doc: Any, parts: list[str | int]) -> bool:
    for p in parts:
        if isinstance(p, int):
            if not isinstance(doc, list) or p >= len(doc):
                return False
        elif not isinstance(doc, dict) or p not in doc:
            return False
        doc = doc[p]
    return True


def _assign(doc: Any, parts: list[str | int], value: Any) -> None:
    for p in parts[:-1]:
        doc = doc[p]
    doc[parts[-1]] = copy.deepcopy(value)


def _check_field(path: Path, where: str, name: str, base: dict[str, Any]) -> list[str | int]:
    """The parsed path of a scenario field, or StudyError naming `where` (e.g. `axes.k`)."""
    parts = _parse_path(name)
    if parts is None:
        raise _fail(path, f"{where}: {name!r} is not a scenario field path (e.g. control.k_theta, faults[0].delay_ms)")
    if not _exists(base, parts):
        raise _fail(path, f"{where}: the scenario has no field {name!r}")
    return parts


def _axis_values(path: Path, name: str, raw: Any) -> tuple[tuple[str, ...] | None, tuple[Any, ...]]:
    """(fields or None for the axis's own name, values) from a list, "a..b" or a range table."""
    where = f"axes.{name}"
    fields_: tuple[str, ...] | None = None
    if isinstance(raw, dict):
        unknown = set(raw) - _SPEC_KEYS
        if unknown:
            raise _fail(path, f"{where}: unknown key {sorted(unknown)[0]!r} (expected values, or from/to/num/log; "
                        "and fields)")
        if "fields" in raw:
            f = raw["fields"]
            if not isinstance(f, list) or not f or not all(isinstance(x, str) for x in f):
                raise _fail(path, f"{where}.fields: expected a non-empty array of field names")
            fields_ = tuple(ALIASES.get(str(x), str(x)) for x in f)
        if "values" in raw:
            if set(raw) - {"values", "fields"}:
                raise _fail(path, f"{where}: give values, or from/to/num, not both")
            raw = raw["values"]
        else:
            missing = [k for k in ("from", "to", "num") if k not in raw]
            if missing:
                raise _fail(path, f"{where}: missing {missing[0]!r} (a range is from, to, num and optional log)")
            lo, hi, num, log = raw["from"], raw["to"], raw["num"], raw.get("log", False)
            for key, v in (("from", lo), ("to", hi)):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise _fail(path, f"{where}.{key}: expected a finite number, got {v!r}")
            if isinstance(num, bool) or not isinstance(num, int) or num < 1:
                raise _fail(path, f"{where}.num: expected an integer >= 1, got {num!r}")
            if not isinstance(log, bool):
                raise _fail(path, f"{where}.log: expected true or false")
            if log and (lo <= 0 or hi <= 0):
                raise _fail(path, f"{where}: a log range needs from and to > 0")
            if num == 1:
                return fields_, (float(lo),)
            if log:
                a, b = math.log(lo), math.log(hi)
                vals = [math.exp(a + (b - a) * i / (num - 1)) for i in range(num)]
            else:
                vals = [lo + (hi - lo) * i / (num - 1) for i in range(num)]
            return fields_, tuple(float(f"{v:.12g}") for v in vals)
    if isinstance(raw, str):
        m = _RANGE.match(raw)
        if not m:
            raise _fail(path, f"{where}: expected an array, \"a..b\" (integers, both included) or a range table, "
                        f"got {raw!r}")
        a, b = int(m.group(1)), int(m.group(2))
        if b < a:
            raise _fail(path, f"{where}: the range {raw!r} is empty (it runs backwards)")
        if b - a >= MAX_POINTS:
            raise _fail(path, f"{where}: the range {raw!r} has more than {MAX_POINTS} values")
        return fields_, tuple(range(a, b + 1))
    if not isinstance(raw, list):
        raise _fail(path, f"{where}: expected an array of values, got {type(raw).__name__}")
    if not raw:
        raise _fail(path, f"{where}: the axis is empty")
    if len({json.dumps(v) for v in raw}) != len(raw):
        raise _fail(path, f"{where}: a value is repeated")
    return fields_, tuple(raw)


def _boolean(path: Path, t: dict[str, Any], key: str, where: str) -> bool:
    v = t.get(key, False)
    if not isinstance(v, bool):
        raise _fail(path, f"{where}.{key}: expected true or false")
    return v


def _number(path: Path, t: dict[str, Any], key: str, where: str, *, gt: float | None = None,
            ge: float | None = None) -> float | None:
    if key not in t:
        return None
    v = t[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(path, f"{where}.{key}: expected a finite number, got {v!r}")
    if gt is not None and not v > gt:
        raise _fail(path, f"{where}.{key}: must be > {gt:g}, got {v:g}")
    if ge is not None and not v >= ge:
        raise _fail(path, f"{where}.{key}: must be >= {ge:g}, got {v:g}")
    return float(v)


def _string(path: Path, t: dict[str, Any], key: str, where: str, default: str | None = None,
            choices: tuple[str, ...] | None = None) -> str | None:
    if key not in t:
        return default
    v = t[key]
    if not isinstance(v, str):
        raise _fail(path, f"{where}.{key}: expected a string, got {type(v).__name__}")
    if choices is not None and v not in choices:
        raise _fail(path, f"{where}.{key}: {v!r} is not one of {', '.join(choices)}")
    return v


def _unknown(path: Path, t: dict[str, Any], allowed: set[str], where: str) -> None:
    for key in t:
        if key not in allowed:
            prefix = f"{where}." if where else ""
            raise _fail(path, f"{prefix}{key}: unknown key (expected one of {', '.join(sorted(allowed))})")


def _parse_stop(path: Path, t: Any) -> StopRule:
    if not isinstance(t, dict):
        raise _fail(path, "stop: expected a table")
    _unknown(path, t, {"max_s", "until", "hold_s", "diverged", "tail_s"}, "stop")
    return StopRule(max_s=_number(path, t, "max_s", "stop", gt=0.0),
                    until=_string(path, t, "until", "stop", "end", STOP_UNTIL) or "end",
                    hold_s=_number(path, t, "hold_s", "stop", ge=0.0) or 0.0,
                    diverged=_number(path, t, "diverged", "stop", gt=0.0),
                    tail_s=_number(path, t, "tail_s", "stop", gt=0.0) or 1.0)


def _parse_figure(path: Path, i: int, t: Any, axes: list[str]) -> FigureSpec:
    where = f"figures[{i}]"
    if not isinstance(t, dict):
        raise _fail(path, f"{where}: expected a table")
    _unknown(path, t, {"kind", "x", "y", "file", "series", "facet", "value", "logx", "logy", "logc", "fit",
                       "overlay", "title", "xlabel", "ylabel"}, where)
    kind = _string(path, t, "kind", where, "line", FIGURE_KINDS) or "line"
    for key in ("x", "y", "file"):
        if key not in t:
            raise _fail(path, f"{where}.{key}: missing (required)")
    x, y, file = (_string(path, t, k, where) or "" for k in ("x", "y", "file"))
    series, facet, value = (_string(path, t, k, where) for k in ("series", "facet", "value"))
    if kind == "line":
        if facet is not None or value is not None:
            raise _fail(path, f"{where}: a line figure takes series, not facet or value")
        named = [("x", x), ("series", series)]
        metrics = [("y", y)]
    else:
        if value is None:
            raise _fail(path, f"{where}.value: missing (a heat map colours a metric over the axes x and y)")
        if series is not None:
            raise _fail(path, f"{where}: a heat map takes facet, not series")
        named = [("x", x), ("y", y), ("facet", facet)]
        metrics = [("value", value)]
    for key, name in named:
        if name is not None and ALIASES.get(name, name) not in axes:
            raise _fail(path, f"{where}.{key}: {name!r} is not an axis of the study (axes: {', '.join(axes)})")
    for key, name in metrics:
        if name not in METRICS:
            raise _fail(path, f"{where}.{key}: {name!r} is not a metric (metrics: {', '.join(METRICS)})")
    if not re.fullmatch(r"[A-Za-z0-9_.-]+\.png", file):
        raise _fail(path, f"{where}.file: expected a file name ending in .png, got {file!r}")
    fit = _string(path, t, "fit", where, None, ("power",))
    overlay = _string(path, t, "overlay", where, None, OVERLAYS)
    return FigureSpec(kind=kind, x=ALIASES.get(x, x), y=ALIASES.get(y, y) if kind == "heatmap" else y, file=file,
                      series=None if series is None else ALIASES.get(series, series),
                      facet=None if facet is None else ALIASES.get(facet, facet), value=value,
                      logx=_boolean(path, t, "logx", where), logy=_boolean(path, t, "logy", where),
                      logc=_boolean(path, t, "logc", where), fit=fit, overlay=overlay,
                      title=_string(path, t, "title", where, "") or "",
                      xlabel=_string(path, t, "xlabel", where, "") or "",
                      ylabel=_string(path, t, "ylabel", where, "") or "")


def load_study(path: str | Path, executor: str | None = None) -> Study:
    """Read a study file, check it, and expand and validate every point (StudyError if anything is wrong)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise _fail(path, "no such file") from None
    except IsADirectoryError:
        raise _fail(path, "is a directory, not a study file") from None
    except UnicodeDecodeError as exc:
        raise _fail(path, f"not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise _fail(path, f"cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise _fail(path, f"invalid TOML: {exc}") from None
    _unknown(path, data, {"name", "description", "scenario", "executor", "set", "axes", "stop", "figures"}, "")
    name = _string(path, data, "name", "", path.stem) or path.stem
    if not name.strip():
        raise _fail(path, "name: must not be empty")
    description = _string(path, data, "description", "", "") or ""
    scen = _string(path, data, "scenario", "")
    if scen is None:
        raise _fail(path, "scenario: missing (the base scenario file, relative to the study file)")
    scenario_path = (path.parent / scen).resolve() if not Path(scen).is_absolute() else Path(scen)
    executor = executor or _string(path, data, "executor", "", "exact", EXECUTORS) or "exact"
    stop = _parse_stop(path, data.get("stop", {}))
    try:
        base = load_scenario(scenario_path)
    except ScenarioError as err:
        raise _fail(path, f"scenario: {err}") from None
    doc = base.to_dict()
    doc["control"].setdefault("law", "")  # a field a study may set or sweep ("": the paper's law)

    fixed = data.get("set", {})
    if not isinstance(fixed, dict):
        raise _fail(path, "set: expected a table of field = value")
    # A table with a `kind` (robots.initial, formation, target, ...) replaces the scenario's whole.
    for fname, value in _flatten(fixed, "", lambda v: "kind" in v):
        parts = _check_field(path, f"set.{fname}", ALIASES.get(fname, fname), doc)
        _assign(doc, parts, value)
    if stop.max_s is not None:
        doc["duration_s"] = stop.max_s

    raw_axes = data.get("axes", {})
    if not isinstance(raw_axes, dict):
        raise _fail(path, "axes: expected a table of axis = values")
    axes: list[Axis] = []
    for aname, raw in _flatten(raw_axes, "", lambda v: bool(set(v) & _SPEC_KEYS)):
        given, axis_values = _axis_values(path, aname, raw)
        canonical = ALIASES.get(aname, aname)
        if canonical in (a.name for a in axes):
            raise _fail(path, f"axes.{aname}: a second axis of that name")
        names = given or (canonical,)
        for f in names:
            _check_field(path, f"axes.{aname}", f, doc)
        axes.append(Axis(canonical, names, axis_values))
    taken = [f for a in axes for f in a.fields]
    if len(set(taken)) != len(taken):
        raise _fail(path, "axes: two axes set the same field")
    count = math.prod(len(a.values) for a in axes)
    if count > MAX_POINTS:
        raise _fail(path, f"axes: {count} points, more than {MAX_POINTS}")

    figures_raw = data.get("figures", [])
    if not isinstance(figures_raw, list):
        raise _fail(path, "figures: expected an array of tables ([[figures]])")
    figures = [_parse_figure(path, i, t, [a.name for a in axes]) for i, t in enumerate(figures_raw)]

    points: list[Point] = []
    parsed = [(a, [_check_field(path, f"axes.{a.name}", f, doc) for f in a.fields]) for a in axes]
    for index, combo in enumerate(itertools.product(*(a.values for a in axes))):
        point_doc = copy.deepcopy(doc)
        values: dict[str, Any] = {}
        for (axis, parts_list), value in zip(parsed, combo, strict=True):
            values[axis.name] = value
            for parts in parts_list:
                _assign(point_doc, parts, value)
        desc = ", ".join(f"{k}={v}" for k, v in values.items()) or "the base scenario"
        try:
            scenario = parse_scenario(point_doc, f"{path}: point {index} ({desc})")
        except ScenarioError as err:
            raise StudyError(str(err)) from None
        _check_executor(path, executor, index, desc, scenario)
        points.append(Point(index, values, scenario))
    digest_src = json.dumps({"points": [p.scenario.to_dict() for p in points], "stop": stop.__dict__},
                            sort_keys=True, default=str)
    digest = hashlib.sha256(digest_src.encode()).hexdigest()[:16]
    return Study(path=path, name=name, description=description, scenario_path=scenario_path, executor=executor,
                 axes=axes, stop=stop, figures=figures, points=points, digest=digest)


def _check_executor(path: Path, executor: str, index: int, desc: str, scenario: Scenario) -> None:
    """What an executor cannot run is refused before any point runs."""
    problem = None
    if executor == "exact":
        problem = exact_unsupported(scenario)
    elif executor == "fast":
        problem = fast_unsupported(scenario)
    if problem:
        raise StudyError(f"{path}: point {index} ({desc}): the {executor} executor {problem}")
