"""The fault plan: what goes wrong, when, to whom, as validated `Fault`s.

Owns the fault kinds, `Fault` (with `describe` and `plain`), the parsing of a
scenario's `[[faults]]` and of a `zenform chaos` plan, and the delay-margin warning.
Emulating the faults is elsewhere: link and sensor faults in `world.model.links`, process
faults (kill, freeze, restart, babble) by whoever launched the processes.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from .toml_reader import REQUIRED, Table

__all__ = ["INSTANT_KINDS", "KEYS", "KINDS", "LINK_KINDS", "MAX_DELAY_MS", "PROCESS_KINDS", "SENSOR_KINDS",
           "Fault", "delay_margin_warnings", "parse_chaos_plan", "parse_fault", "parse_robot_set"]

LINK_KINDS = ("delay", "drop", "burst", "duplicate", "reorder")
SENSOR_KINDS = ("noise", "bias", "occlude")
PROCESS_KINDS = ("kill", "freeze", "restart", "babble")
KINDS = (*LINK_KINDS, *SENSOR_KINDS, "partition", *PROCESS_KINDS)
INSTANT_KINDS = ("kill", "restart")  # happen at start_s; no end


@dataclass(frozen=True)
class Fault:
    """One fault window. Only the fields of its kind are meaningful (see `KEYS`)."""

    kind: str
    start_s: float
    end_s: float | None = None
    robots: tuple[int, ...] = ()
    link: str = "sense"  # link faults: "sense" (world -> robot) or "cmd" (robot -> world)
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    probability: float = 0.0
    burst_ticks: float = 5.0  # mean burst length of a burst loss
    std_m: float = 0.0
    std_mps: float = 0.0
    bias_m: tuple[float, float] = (0.0, 0.0)
    bias_mps: tuple[float, float] = (0.0, 0.0)
    side: str = "next"  # occlude: "next", "prev" or "both"

    def active(self, t_s: float) -> bool:
        """Whether the window covers time t_s (start inclusive, end exclusive)."""
        return self.start_s <= t_s and (self.end_s is None or t_s < self.end_s)

    def plain(self) -> dict[str, Any]:
        """The fields of this kind only, so `parse_fault(plain())` gives the fault back."""
        keep = {"kind", "start_s", "robots", *KEYS[self.kind]}
        if self.end_s is not None:
            keep.add("end_s")
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name in keep:
                v = getattr(self, f.name)
                out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def describe(self) -> str:
        """The fault in one line (kind, its parameters, its robots and window), as events and chaos replies print it."""
        who = "all robots" if not self.robots else f"robots {_ranges(self.robots)}"
        extra = {k: getattr(self, k) for k in KEYS[self.kind]}
        args = ", ".join(f"{k}={list(v) if isinstance(v, tuple) else v}" for k, v in extra.items())
        until = "" if self.end_s is None else f" until {self.end_s:g} s"
        return f"{self.kind}({args}) on {who} from {self.start_s:g} s{until}"


KEYS: dict[str, tuple[str, ...]] = {
    "delay": ("link", "delay_ms", "jitter_ms"),
    "drop": ("link", "probability"),
    "burst": ("link", "probability", "burst_ticks"),
    "duplicate": ("link", "probability"),
    "reorder": ("link", "probability"),
    "noise": ("std_m", "std_mps"),
    "bias": ("bias_m", "bias_mps"),
    "occlude": ("side",),
    "partition": (),
    "kill": (),
    "freeze": (),
    "restart": (),
    "babble": (),
}


def _ranges(ids: tuple[int, ...]) -> str:
    ordered = sorted(ids)
    if not ordered:
        return ""
    out: list[str] = []
    start = prev = ordered[0]
    for i in ordered[1:]:
        if i == prev + 1:
            prev = i
        else:
            out.append(f"{start}-{prev}" if prev != start else f"{start}")
            start = prev = i
    out.append(f"{start}-{prev}" if prev != start else f"{start}")
    return ",".join(out)


# Delays and jitters beyond a day are refused: a jitter of 1e308 ms drew an infinite delay
# (normal(0, 1e308) overflows) and round() raised inside the world's tick loop.
MAX_DELAY_MS = 86_400_000.0


def parse_robot_set(value: Any, count: int) -> tuple[int, ...] | str:
    """`[0, 3]`, `"0-4"`, `"1,3,5-7"` or `"all"` -> sorted ids; a string result is the error."""
    if isinstance(value, str):
        if value.strip() == "all":
            return tuple(range(count))
        ids: set[int] = set()
        for part in value.split(","):
            part = part.strip()
            lo, _, hi = part.partition("-")
            # ASCII digits only: "¹".isdigit() is True, and int("¹") raised out of the parser.
            if not (lo.isascii() and lo.isdigit()) or (hi and not (hi.isascii() and hi.isdigit())):
                return f"expected ids like [0, 3], \"0-4\" or \"all\", got {value!r}"
            a, b = int(lo), int(hi) if hi else int(lo)
            if b < a:
                return f"range {part!r} runs backwards"
            if b >= count:  # checked before expanding: "0-99999999999" must not fill the memory
                return f"robot {b} does not exist (robots.count = {count}: ids 0-{count - 1})"
            ids.update(range(a, b + 1))
        value = sorted(ids)
    if not isinstance(value, list) or not value:
        return "expected a non-empty list of robot ids, a range string like \"0-4\", or \"all\""
    for i in value:
        if isinstance(i, bool) or not isinstance(i, int):
            return f"expected integer robot ids, got {i!r}"
        if not 0 <= i < count:
            return f"robot {i} does not exist (robots.count = {count}: ids 0-{count - 1})"
    return tuple(sorted(set(value)))


def parse_fault(t: Table, count: int, duration_s: float) -> Fault:
    """Validate one `[[faults]]` table into a Fault; a refusal names the table's field."""
    kind = t.kind(REQUIRED, KINDS)
    start = t.number("start_s", 0.0, ge=0.0)
    if start >= duration_s:
        t.fail("start_s", f"must be before the end of the run ({duration_s:g} s), got {start:g}")
    end: float | None = None
    if kind in INSTANT_KINDS:
        pass
    elif "end_s" in t.data:
        end = t.number("end_s")
        if end <= start:
            t.fail("end_s", f"must be after start_s ({start:g}), got {end:g}")
    robots_raw = t.raw("robots", "all")
    robots = parse_robot_set(robots_raw, count)
    if isinstance(robots, str):
        t.fail("robots", robots)
    values: dict[str, Any] = {}
    for key in KEYS[kind]:
        if key == "link":
            values[key] = t.string("link", "sense", ("sense", "cmd"))
        elif key in ("delay_ms",):
            values[key] = t.number(key, ge=0.0, le=MAX_DELAY_MS)
        elif key == "jitter_ms":
            values[key] = t.number(key, 0.0, ge=0.0, le=MAX_DELAY_MS)
        elif key in ("std_m", "std_mps"):
            values[key] = t.number(key, 0.0, ge=0.0)
        elif key == "probability":
            values[key] = t.number(key, ge=0.0, le=1.0)
        elif key == "burst_ticks":
            values[key] = t.number(key, 5.0, ge=1.0)
        elif key in ("bias_m", "bias_mps"):
            values[key] = t.vec2(key, (0.0, 0.0))
        elif key == "side":
            values[key] = t.string("side", "next", ("next", "prev", "both"))
    t.finish()
    return Fault(kind=kind, start_s=start, end_s=end, robots=robots, **values)


def delay_margin_warnings(faults: tuple[Fault, ...], k_r: float, k_theta: float) -> list[str]:
    """docs/theory.md ("Where it breaks"): stable for roughly k·delay < 0.36 (angular) and < 0.65 (radial)."""
    out = []
    for f in faults:
        if f.kind != "delay":
            continue
        worst = (f.delay_ms + 2.0 * f.jitter_ms) * 1e-3
        if k_theta * worst >= 0.36 or k_r * worst >= 0.65:
            out.append(f"{f.link} delay {f.delay_ms:g} ms (+{f.jitter_ms:g} ms jitter) with k_theta = "
                       f"{k_theta:g}, k_r = {k_r:g}: k·delay = {max(k_theta, k_r) * worst:.2f}, outside the "
                       f"margin k·delay < 0.36 of docs/theory.md; expect the formation to diverge")
    return out


def parse_chaos_plan(plan: object, robots: int, duration_s: float, now_s: float) -> list[Fault]:
    """A `zenform chaos` plan (decoded JSON) as Faults for a run already at `now_s`.

    The plan is a list of fault tables whose `start_s`/`end_s` count from now: they are
    shifted by `now_s`, then each is checked like a scenario's `[[faults]]` entry, named
    `chaos[i]` (source "chaos"). Raises ScenarioError for a refused field and ValueError
    for a plan of the wrong shape or a time that is not a number.
    """
    if not isinstance(plan, list):
        raise ValueError("expected a list of faults")
    faults = []
    for i, raw in enumerate(plan):
        if not isinstance(raw, dict):
            raise ValueError(f"fault {i} is not a table")
        raw = dict(raw)
        try:
            raw["start_s"] = now_s + float(raw.get("start_s", 0.0))
            if raw.get("end_s") is not None:
                raw["end_s"] = now_s + float(raw["end_s"])
        except (TypeError, ArithmeticError) as exc:  # float() of a table, or of a huge integer
            raise ValueError(str(exc)) from None
        faults.append(parse_fault(Table(raw, f"chaos[{i}]", "chaos"), robots, duration_s))
    return faults
