"""A plug-in control law: the contract, loading one by its import path, and running it guarded.

A scenario names its law as `[control] law = "package.module:factory"` (default: the paper's
law, `agents.law`). The factory takes the law's parameters (the scenario's `[control.params]`
table, a plain dict; it validates them and raises ValueError or TypeError naming what is
wrong) and returns a `Law`: an object with

- `initial_state()`: the state before the first sense, and
- `step(sense, goal, state) -> (u, state)`: pure, one sense in, the velocity command to hold
  until the next sense out (m/s, world axes, of the robot's reference point);

and optionally `applied(state, u_applied) -> state`: the state once a robot model's actuator
limits applied `u_applied` instead of the law's command (anti-windup; without it the state
is kept as the law left it). `FunctionLaw` is the simplest such object.

`load` imports and checks a law (`LawError` naming what is wrong: the module, the attribute,
the factory's or the step's signature, the parameters); `Guard` runs one robot's law so that
whatever it does (raise, return NaN or not a pair, take too long) the robot holds its last
command and counts the failure instead of crashing.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import json
import math
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from protocol.messages import MAX_MAGNITUDE, Goal, Sense

from . import law as paper

__all__ = ["FAILURE_KINDS", "PAPER", "FunctionLaw", "Guard", "Law", "LawError", "identity", "load",
           "load_for_goal", "positive_params"]

Vec2 = tuple[float, float]
Step = Callable[[Sense, Goal, Any], tuple[Vec2, Any]]

# `module.sub:attr.sub`: a dotted module, a colon, a dotted attribute of it.
_PATH = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
MAX_PATH_CHARS = 200
# What `Guard` counts: the law raised, returned a non-finite or out-of-range command, returned
# something that is not (u, state) with u a pair of numbers, took longer than the deadline (or
# was still busy with an earlier sense), or could not be loaded in this process at all.
FAILURE_KINDS = ("raised", "not_finite", "bad_output", "too_slow", "not_loaded")


class LawError(Exception):
    """A law that cannot be used, in one line: `field` (control.law or control.params) and why."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(message)
        self.field = field_name
        self.message = message


@runtime_checkable
class Law(Protocol):
    """The contract of a control law (see the module docstring)."""

    def initial_state(self) -> Any:
        """The state before the first sense."""

    def step(self, sense: Sense, goal: Goal, state: Any) -> tuple[Vec2, Any]:
        """One sense in, (the command u, the new state) out."""


@dataclass(frozen=True)
class FunctionLaw:
    """A `Law` made of functions: what a factory may simply return."""

    initial_state: Callable[[], Any]
    step: Step
    applied: Callable[[Any, Vec2], Any] | None = None


# The paper's law (the default), as a Law.
PAPER = FunctionLaw(paper.initial_state, paper.step, paper.applied)


def positive_params(params: dict[str, Any], defaults: dict[str, float]) -> tuple[float, ...]:
    """A factory's `[control.params]` as finite numbers > 0, in the order of `defaults` (each one's
    value when the scenario leaves it out); ValueError, which the scenario reports in one line, for
    an unknown name or a value that is not such a number."""
    unknown = sorted(set(params) - set(defaults))
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r} (expected {', '.join(defaults)})")
    out = []
    for name, default in defaults.items():
        value = params.get(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < value < math.inf:
            raise ValueError(f"{name} must be a number > 0, got {value!r}")
        out.append(float(value))
    return tuple(out)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:300]


def _accepts(fn: Any, count: int) -> bool:
    """Whether `fn` can be called with `count` positional arguments (True if it cannot be inspected)."""
    try:
        inspect.signature(fn).bind(*range(count))
    except TypeError:
        return False
    except ValueError:  # a builtin without a signature: let the call tell
        return True
    return True


def _resolve(path: str) -> Callable[..., Any]:
    if len(path) > MAX_PATH_CHARS or not _PATH.fullmatch(path):
        raise LawError("control.law", f"{path[:80]!r} is not an import path \"package.module:factory\"")
    module_name, attr = path.split(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise LawError("control.law", f"law {path!r}: no module named {exc.name or module_name!r} "
                       "(is its package installed, or on PYTHONPATH?)") from None
    except Exception as exc:  # the module itself failed to import: its first line
        raise LawError("control.law", f"law {path!r}: importing {module_name} failed: "
                       f"{type(exc).__name__}: {_one_line(exc)}") from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise LawError("control.law", f"law {path!r}: module {module_name} has no attribute {attr!r}") from None
    if not callable(obj):
        raise LawError("control.law", f"law {path!r}: {attr} is not callable (a factory taking the params)")
    if not _accepts(obj, 1):
        raise LawError("control.law", f"law {path!r}: the factory must take one argument (the params dict); "
                       f"its signature is {attr}{inspect.signature(obj)}")
    return obj


def load(path: str, params: dict[str, Any]) -> Law:
    """The law at `path` made with `params`, checked (LawError in one line if it cannot be used)."""
    factory = _resolve(path)
    try:
        made = factory(dict(params))
    except (ValueError, TypeError, KeyError) as exc:
        raise LawError("control.params", f"law {path!r} refused its params: {_one_line(exc)}") from None
    except Exception as exc:
        raise LawError("control.params", f"law {path!r}: its factory failed: {type(exc).__name__}: "
                       f"{_one_line(exc)}") from None
    for name, count in (("initial_state", 0), ("step", 3)):
        fn = getattr(made, name, None)
        if not callable(fn):
            raise LawError("control.law", f"law {path!r}: the factory returned {type(made).__name__}, "
                           f"which has no {name}() (a Law: initial_state() and step(sense, goal, state))")
        if not _accepts(fn, count):
            raise LawError("control.law", f"law {path!r}: {name} must take {count} argument(s); "
                           f"its signature is {name}{inspect.signature(fn)}")
    applied = getattr(made, "applied", None)
    if applied is not None and not (callable(applied) and _accepts(applied, 2)):
        raise LawError("control.law", f"law {path!r}: applied, when given, must be applied(state, u_applied)")
    return made


_LOADED: dict[tuple[str, str], Law] = {}
_LOADED_LOCK = threading.Lock()


def load_for_goal(goal: Goal) -> Law:
    """The law a goal names (the paper's when it names none), loaded once per process and params."""
    if not goal.law:
        return PAPER
    key = (goal.law, goal.law_params)
    with _LOADED_LOCK:
        made = _LOADED.get(key)
        if made is None:
            made = _LOADED[key] = load(goal.law, json.loads(goal.law_params) if goal.law_params else {})
        return made


def identity(path: str) -> dict[str, str]:
    """What a log records of a law: its path, and its distribution's name and version where
    `importlib.metadata` knows the package the module comes from."""
    out = {"law": path}
    top = path.split(":")[0].split(".")[0]
    try:
        dists = importlib.metadata.packages_distributions().get(top, [])
    except Exception:  # a broken environment must not stop the run
        dists = []
    for name in dists[:1]:
        try:
            out["distribution"], out["version"] = name, importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def check_output(result: Any) -> tuple[str, Vec2 | None, Any]:
    """(failure kind or "", u, state) of what a step returned."""
    if not isinstance(result, tuple) or len(result) != 2:
        return "bad_output", None, None
    u, state = result
    try:
        ux, uy = u
        ux, uy = float(ux), float(uy)
    except (TypeError, ValueError):
        return "bad_output", None, None
    if not (math.isfinite(ux) and math.isfinite(uy)) or abs(ux) > MAX_MAGNITUDE or abs(uy) > MAX_MAGNITUDE:
        return "not_finite", None, None
    return "", (ux, uy), state


@dataclass
class Guard:
    """One robot's law, run so that nothing it does takes the robot down.

    `answer(sense, goal)` returns the command to publish: the law's, or the last good one held
    (zero before any) when the law raised, returned a bad or non-finite command, or took
    longer than `deadline_s`. With a deadline the step runs on a worker thread of its own; a
    step still running when the next sense comes is not started again (that sense is counted
    too_slow as well), and what it returns late is dropped (the state stays as it was).
    `on_first(kind, detail)` is called once per failure kind, to announce it; `counts` has them all.
    """

    step: Step | None  # None: the law could not be loaded here (every sense: not_loaded)
    state: Any
    deadline_s: float | None = None
    on_first: Callable[[str, str], None] | None = None
    held: Vec2 = (0.0, 0.0)
    counts: dict[str, int] = field(default_factory=dict)
    _job: tuple[Sense, Goal, Any] | None = None
    _result: tuple[str, Any] | None = None
    _wake: threading.Condition = field(default_factory=threading.Condition)
    _busy: bool = False
    _worker: threading.Thread | None = None
    answer_detail: str = ""  # why the law could not be loaded (announced with not_loaded)

    def _fail(self, kind: str, detail: str) -> Vec2:
        first = kind not in self.counts
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if first and self.on_first is not None:
            self.on_first(kind, detail)
        return self.held

    def _call(self, sense: Sense, goal: Goal, state: Any) -> tuple[str, Any]:
        assert self.step is not None
        try:
            return "", self.step(sense, goal, state)
        except Exception as exc:  # the law's own failure, whatever it is
            return "raised", f"{type(exc).__name__}: {_one_line(exc)}"

    def answer(self, sense: Sense, goal: Goal) -> Vec2:
        """The command for `sense` (see the class docstring)."""
        if self.step is None:
            return self._fail("not_loaded", "the law could not be loaded in this process")
        if self.deadline_s is None:
            return self._take(self._call(sense, goal, self.state))
        with self._wake:
            if self._busy:
                return self._fail("too_slow", "still computing an earlier sense")
            if self._worker is None:
                self._worker = threading.Thread(target=self._serve, name="law", daemon=True)
                self._worker.start()
            self._job, self._result, self._busy = (sense, goal, self.state), None, True
            self._wake.notify_all()
            done = self._wake.wait_for(lambda: self._result is not None, self.deadline_s)
            if not done:
                return self._fail("too_slow", f"no command within the deadline ({self.deadline_s * 1e3:g} ms)")
            outcome, self._result = self._result, None
        assert outcome is not None
        return self._take(outcome)

    def _take(self, outcome: tuple[str, Any]) -> Vec2:
        kind, value = outcome
        if kind:
            return self._fail(kind, str(value))
        kind, u, state = check_output(value)
        if kind:
            return self._fail(kind, f"step returned {_describe(value)}")
        assert u is not None
        self.held, self.state = u, state
        return u

    def _serve(self) -> None:
        while True:
            with self._wake:
                self._wake.wait_for(lambda: self._job is not None)
                job, self._job = self._job, None
            assert job is not None
            outcome = self._call(*job)
            with self._wake:
                self._busy = False
                self._result = outcome  # a late one is dropped: the next sense resets it
                self._wake.notify_all()


def _describe(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 120 else text[:117] + "..."
