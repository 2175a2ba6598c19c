"""`zenform world --resume LOG`: the last state a crashed world's log holds, checked.

The log is what the recorder has on disk: closed, or still open (the recorder is still
recording it, as it does when only the world died, or was killed and left it truncated).
An open file is read by a linear scan up to its last complete record
(`zenform.logs.reader`), once it has gone quiet: the recorder hands its open chunk to the
OS at most `RECORDER_FLUSH_S` after the first message not yet on disk, so the world states
a world published before it died are all in the file `SETTLE_S` after it died, which is
at the latest `SETTLE_S` after this world started (`wait_quiet`). Without that wait the
resumed tick could be up to a flush interval of ticks older than the last one the robots
answered. A file that never goes quiet is scanned twice: world states still coming in
mean a world still runs, and the log is refused.

The log must be of the same swarm and the same scenario, and of a run that had not
ended. What the new world takes from it (`world.model.resume_point.ResumePoint`): the last world
state (tick, positions, velocities, who was alive and present), each robot's last goal,
and which process held each slot (the last `robot_ready` per slot).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from protocol import EventKind, Goal, ProtocolError, WorldState, decode_event, payload_as
from protocol.events import RobotReady, RunStart
from protocol.keys import message_type_of_topic
from world.model.resume_point import ResumePoint
from world.scenario.specs import Scenario

from .reader import LogError, check_file, is_complete, read_messages

# The recorder's flush interval (`zenform.logs.recorder.Recorder`, flush_interval_s, which no
# CLI changes): an open chunk reaches the file at most this long after its first message.
RECORDER_FLUSH_S = 0.5
# How long an open file must have gone unwritten (and this world have waited) before it is read:
# a flush interval, and as much again for the recorder's queue and the write itself.
SETTLE_S = 2 * RECORDER_FLUSH_S
# How long to wait for an open file to go quiet before scanning it anyway (twice, see above).
MAX_SETTLE_WAIT_S = 10.0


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


def wait_quiet(path: Path, settle_s: float = SETTLE_S, max_wait_s: float = MAX_SETTLE_WAIT_S) -> bool:
    """Wait until `path` has not been written for `settle_s`, counted from now at the earliest (the
    crashed world may have died just before this one started); False if it still was after
    `max_wait_s` (something still publishes into it)."""
    start = time.time()
    deadline = time.monotonic() + max_wait_s
    while True:
        try:
            written = path.stat().st_mtime
        except OSError:
            return True  # gone: the scan that follows says so in one line
        quiet_since = max(written, start)
        if time.time() - quiet_since >= settle_s:
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(min(0.1, settle_s))


def read_resume_point(path: str | Path, scenario: Scenario, swarm: str, *, settle_s: float = SETTLE_S,
                      max_wait_s: float = MAX_SETTLE_WAIT_S) -> ResumePoint:
    """The state to resume `scenario` on `swarm` from, closed or open (see the module's doc);
    LogError (one line, exit code 2) if the log cannot be resumed: not MCAP, another swarm or
    scenario, a run that ended, no world state, world states still being recorded."""
    path = Path(path)
    check_file(path)
    if is_complete(path):
        return _resume_point(path, scenario, swarm)
    if wait_quiet(path, settle_s, max_wait_s):
        return _resume_point(path, scenario, swarm)
    first = _resume_point(path, scenario, swarm)
    time.sleep(settle_s)
    again = _resume_point(path, scenario, swarm)
    if again.tick != first.tick:
        raise LogError(f"{path}: world states are still being recorded into it (tick {first.tick}, then "
                       f"{again.tick}): its world still runs; stop it before resuming")
    return again


def _resume_point(path: Path, scenario: Scenario, swarm: str) -> ResumePoint:
    """One scan of the log: its last world state, goals and slot holders, checked."""
    last_state: bytes | None = None
    last_state_ns = 0
    goals: dict[int, Goal] = {}
    holders: dict[int, str] = {}
    scenario_json: str | None = None
    log_swarm: str | None = None
    ended = None
    for msg in read_messages(path):
        kind = message_type_of_topic(msg.topic)
        if kind is None:
            continue
        if log_swarm is None:
            log_swarm = msg.topic.split("/")[1]
        try:
            if kind == "world_state":
                last_state = msg.data  # decoded once, at the end: only the last one counts
                last_state_ns = msg.log_time_ns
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
        log=str(path), log_end_unix_ns=last_state_ns)
