"""The soak's plan: its constants, the seeded chaos (`chaos_plan`), and the scenario made
realtime (`realtime_scenario`)."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any

from protocol.errors import ZenformError

KINDS = ("kill", "freeze", "restart", "babble", "delay", "drop", "router")
PROCESS_STEPS = ("kill", "freeze", "restart", "babble")
WARMUP_S = 5.0  # no fault before: the start sample is taken on a swarm that is up and ticking
TAIL_FRACTION, TAIL_MIN_S = 0.15, 10.0  # no fault in the last part: the swarm re-converges
SETTLE_S = 3.0  # a robot hit by a process fault gets no other until this long after its end
ROUTER_CLEAR_S = 4.0  # no fault edge from a router restart until this long after it is back
RECOVERY_LIMIT_S = 10.0  # every robot answers again within this long of a fault's end
SAMPLE_EVERY_S = 5.0  # RSS and descriptors of the world, the recorder and the router (memory.py)
RECONNECT_S = 5.0  # the clients are back on a restarted router within this long of its start
START_TIMEOUT_S = 120.0
FREEZE_MARGIN_TICKS = 50  # around a freeze window: what the frozen process had in hand
OUTAGE_MARGIN_TICKS = 500  # around a router outage: how late a loaded robot may answer


# --- the plan --------------------------------------------------------------------------------

@dataclass(frozen=True)
class ChaosStep:
    """One step of the chaos: `at_s` after the run's start, `kind` (one of KINDS), the robots
    it hits, how long its window lasts (kill: until the slot's restart; router: time down),
    and the `zenform chaos` plan it sends the world (none for a router restart)."""

    at_s: float
    kind: str
    robots: tuple[int, ...] = ()
    duration_s: float = 0.0
    plan: tuple[dict, ...] = ()

    def describe(self) -> str:
        """The step in a few words, as the report lists it."""
        who = f" robot{'s' if len(self.robots) > 1 else ''} {','.join(map(str, self.robots))}" if self.robots else ""
        extra = ""
        if self.kind in ("delay", "drop"):
            f = self.plan[0]
            extra = (f" {f['link']} {f['delay_ms']:.0f}±{f['jitter_ms']:.0f} ms" if self.kind == "delay"
                     else f" {f['link']} p={f['probability']:.2f}")
        length = {"kill": f", restarted after {self.duration_s:.1f} s", "restart": "",
                  "router": f", a new one started {self.duration_s:.1f} s later"}.get(self.kind, f" for {self.duration_s:.1f} s")
        return f"{self.kind}{who}{extra}{length}"


def tail_s(duration_s: float) -> float:
    """The quiet end of a soak of `duration_s`: no fault there."""
    return max(TAIL_MIN_S, TAIL_FRACTION * duration_s)


def chaos_plan(rng, robots: int, duration_s: float, every_s: float, max_gain: float = 1.0) -> list[ChaosStep]:
    """The soak's chaos, drawn from `rng` (a numpy Generator): one step at a random time in each
    slot of `every_s` from WARMUP_S on, every window over before the quiet tail. A robot is hit
    by one process fault at a time; a router restart waits until every window has closed, and
    the next step waits until the clients are surely back. Delays stay inside the margin
    k·delay < 0.36 of docs/theory.md for the largest gain `max_gain`."""
    end = duration_s - tail_s(duration_s)
    steps: list[ChaosStep] = []
    busy = [0.0] * robots  # a robot is free for process faults from this time on
    clear = 0.0  # every window so far is over (and its robots settled) by this time
    not_before = 0.0
    bag: list[str] = []
    slot = 0
    max_delay_ms = min(120.0, 250.0 / max(max_gain, 1e-9))
    while True:
        at = round(max(WARMUP_S + slot * every_s + float(rng.uniform(0.0, 0.5 * every_s)), not_before), 3)
        slot += 1
        if at >= end:
            break
        if not bag:
            bag = [str(k) for k in rng.permutation(KINDS)]
        kind = bag.pop()
        if kind == "router":
            at = round(max(at, clear + 1.0), 3)
            down = round(float(rng.uniform(0.5, 1.5)), 3)
            if at + down + ROUTER_CLEAR_S > end:
                continue
            steps.append(ChaosStep(at, kind, (), down))
            not_before = clear = at + down + ROUTER_CLEAR_S
            continue
        if kind in PROCESS_STEPS:
            free = [r for r in range(robots) if busy[r] <= at]
            if not free:
                bag.insert(0, kind)
                continue
            rid = int(free[int(rng.integers(len(free)))])
            span = round(float(rng.uniform(1.5, 3.5)) if kind != "babble" else float(rng.uniform(2.0, 4.0)), 3)
            if kind == "restart":
                span = 0.0
            if at + span + SETTLE_S > end:
                continue
            step_plan: tuple[dict, ...]
            if kind == "kill":
                step_plan = ({"kind": "kill", "robots": [rid], "start_s": 0.0},
                             {"kind": "restart", "robots": [rid], "start_s": span})
            elif kind == "restart":
                step_plan = ({"kind": "restart", "robots": [rid], "start_s": 0.0},)
            else:
                step_plan = ({"kind": kind, "robots": [rid], "start_s": 0.0, "end_s": span},)
            busy[rid] = at + span + SETTLE_S
            clear = max(clear, busy[rid])
            steps.append(ChaosStep(at, kind, (rid,), span, step_plan))
            continue
        span = round(float(rng.uniform(1.0, 4.0)), 3)
        if at + span > end:
            continue
        count = int(rng.integers(1, max(1, robots // 3) + 1))
        ids = sorted(int(i) for i in rng.choice(robots, size=count, replace=False))
        link = "sense" if rng.uniform() < 0.5 else "cmd"
        fault: dict[str, Any] = {"kind": kind, "link": link, "robots": ids, "start_s": 0.0, "end_s": span}
        if kind == "delay":
            fault["delay_ms"] = round(float(rng.uniform(20.0, max_delay_ms)), 1)
            fault["jitter_ms"] = round(float(rng.uniform(0.0, fault["delay_ms"] / 6.0)), 1)
        else:
            fault["probability"] = round(float(rng.uniform(0.1, 0.5)), 3)
        clear = max(clear, at + span + 0.5)
        steps.append(ChaosStep(at, kind, tuple(ids), span, (fault,)))
    return steps


# --- the scenario, made realtime ----------------------------------------------------------------

def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_string(key)


def _toml_string(text: str) -> str:
    # JSON's escapes are TOML's; TOML also wants DEL escaped, and no surrogates (ensure_ascii off).
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_value(value: Any) -> str:
    """Plain data (`Scenario.to_dict()`) as a TOML value: tables inline, None left out."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {toml_value(v)}" for k, v in value.items() if v is not None) + "}"
    raise TypeError(f"no TOML for {type(value).__name__}")


def realtime_scenario(path: str, robots: int | None, duration_s: float, seed: int | None):
    """The scenario at `path` with the soak's overrides and mode = "realtime": (Scenario, TOML
    text that reads back as exactly it)."""
    from world.scenario.file import load_scenario, parse_scenario
    from world.scenario.toml_reader import tomllib

    base = load_scenario(path, robots=robots, duration_s=duration_s, seed=seed)
    data = {**base.to_dict(), "mode": "realtime"}
    text = "# written by zenform soak from " + path.replace("\n", " ") + "\n" + "".join(
        f"{_toml_key(k)} = {toml_value(v)}\n" for k, v in data.items() if v is not None)
    scenario = parse_scenario(tomllib.loads(text), path)
    if scenario.to_dict() != data:  # never run something other than what was asked for
        raise ZenformError(f"{path}: the realtime copy of the scenario does not read back as the scenario")
    return scenario, text
