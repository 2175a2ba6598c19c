"""`zenform world --resume LOG`: the last state a crashed world's log holds, checked.

The log must be whole (a recorder that was killed leaves a file `zenform recover`
completes first), of the same swarm and the same scenario, and of a run that had not
ended. What the new world takes from it (`world.resume.ResumePoint`): the last world
state (tick, positions, velocities, who was alive and present), each robot's last goal,
and which process held each slot (the last `robot_ready` per slot).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from protocol import EventKind, Goal, ProtocolError, WorldState, decode_event
from protocol.events import RobotReady, RunStart, payload_as
from protocol.keys import message_type_of_topic
from world.resume import ResumePoint
from world.specs import Scenario

from .reader import LogError, check_file, is_complete, read_messages


def first_difference(a: Any, b: Any, path: str = "") -> str | None:
    """The first place two plain JSON values differ, as 'path: A there, B here' (None if equal)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            where = f"{path}.{key}" if path else str(key)
            if key not in a or key not in b:
                return f"{where}: {'absent' if key not in a else json.dumps(a[key])} there, " \
                       f"{'absent' if key not in b else json.dumps(b[key])} here"
            found = first_difference(a[key], b[key], where)
            if found:
                return found
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            found = first_difference(x, y, f"{path}[{i}]")
            if found:
                return found
        return None
    return None if a == b else f"{path or 'scenario'}: {json.dumps(a)[:60]} there, {json.dumps(b)[:60]} here"


def read_resume_point(path: str | Path, scenario: Scenario, swarm: str) -> ResumePoint:
    """The state to resume `scenario` on `swarm` from; LogError (one line, exit code 2) if the log
    cannot be resumed: truncated, another swarm or scenario, a run that ended, no world state."""
    path = Path(path)
    check_file(path)
    if not is_complete(path):
        raise LogError(f"{path}: truncated (its recorder did not close it): run `zenform recover {path}` first, "
                       "then resume from the recovered file")
    last_state: bytes | None = None
    last_log_ns = 0
    goals: dict[int, Goal] = {}
    holders: dict[int, str] = {}
    scenario_json: str | None = None
    log_swarm: str | None = None
    ended = None
    for msg in read_messages(path):
        kind = message_type_of_topic(msg.topic)
        last_log_ns = max(last_log_ns, msg.log_time_ns)
        if kind is None:
            continue
        if log_swarm is None:
            log_swarm = msg.topic.split("/")[1]
        try:
            if kind == "world_state":
                last_state = msg.data  # decoded once, at the end: only the last one counts
            elif kind == "goal":
                goals[int(msg.topic.split("/")[3])] = Goal.decode(msg.data)
            elif kind == "event":
                ev = decode_event(msg.data)
                if ev.kind == EventKind.RUN_START:
                    scenario_json = payload_as(ev, RunStart).scenario_json
                elif ev.kind == EventKind.ROBOT_READY and ev.robot is not None:
                    holders[ev.robot] = payload_as(ev, RobotReady).inc
                elif ev.kind == EventKind.RUN_END:
                    ended = ev
        except (ProtocolError, ValueError):
            continue  # recorded garbage: not part of the run
    if log_swarm is None:
        raise LogError(f"{path}: no zenform channels in this MCAP file")
    if log_swarm != swarm:
        raise LogError(f"{path}: a run of swarm {log_swarm!r}, not of {swarm!r} (give --swarm {log_swarm})")
    if scenario_json is None:
        raise LogError(f"{path}: no run_start event: the log does not say which scenario ran")
    diff = first_difference(json.loads(scenario_json), json.loads(json.dumps(scenario.to_dict(), sort_keys=True)))
    if diff:
        raise LogError(f"{path}: a run of another scenario ({diff})")
    if ended is not None:
        raise LogError(f"{path}: its run ended (run_end at t = {ended.t_ns * 1e-9:.2f} s): nothing to resume")
    if last_state is None:
        raise LogError(f"{path}: no world state: the world died before its first tick; start it afresh")
    state = WorldState.decode(last_state)
    n = scenario.count
    if state.pos.shape[0] != n:
        raise LogError(f"{path}: world states of {state.pos.shape[0]} robots, the scenario has {n}")
    base = scenario.goals()
    return ResumePoint.of_state(
        state, tuple(goals.get(i, base[i]) for i in range(n)), holders=holders,
        log=str(path), log_end_unix_ns=last_log_ns)
