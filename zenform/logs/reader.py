"""Reading zenform MCAP logs: whole or truncated, with one-line errors for anything else.

`read_messages` yields every complete message of a file, including the ones a
crashed recorder left without a footer; `read_metadata` gives its metadata records
(what the recorder says the file is); `load_run` rebuilds what a run was (its
scenario, goals, world states, commands and events) from the log alone. Several
files of one run (a split recording, a recorder restarted mid-run, a world resumed)
are read as one by `zenform.logs.multi.load_runs`, which builds the same `RunLog`.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel as McapChannel
from mcap.records import Message as McapMessage
from mcap.records import Metadata as McapMetadata
from mcap.stream_reader import StreamReader

from protocol import (
    Cmd,
    Event,
    EventKind,
    Goal,
    ProtocolError,
    WorldState,
    decode_event,
    payload_as,
)
from protocol.errors import BadInput
from protocol.events import LawFailed, LawFailures, RobotExit, RunStart
from protocol.keys import message_type_of_topic

MAGIC = b"\x89MCAP0\r\n"


class LogError(BadInput):
    """A file that is missing, not MCAP, or holds no zenform run."""


@dataclass(frozen=True)
class Message:
    """One MCAP message: its topic, the recorder's receive time, the sender's time, its bytes."""
    topic: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def check_file(path: Path) -> None:
    """Refuse, in one line, a path that is missing, a directory, unreadable or not MCAP."""
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if path.is_dir():
        raise LogError(f"{path}: is a directory, not an MCAP file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({exc.strerror})") from None
    if head != MAGIC:
        raise LogError(f"{path}: not an MCAP file")


def is_complete(path: str | Path) -> bool:
    """True if the file ends with a summary section (closed cleanly)."""
    path = Path(path)
    check_file(path)
    try:
        with open(path, "rb") as f:
            return make_reader(f).get_summary() is not None
    except (McapError, OSError, ValueError, EOFError):
        return False
    except Exception:
        return False


def message_count(path: str | Path) -> int | None:
    """How many messages a complete file holds, from its summary's statistics (None without)."""
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - truncated or corrupt: no count
        return None
    stats = summary.statistics if summary is not None else None
    return None if stats is None else int(stats.message_count)


@dataclass(frozen=True)
class Metadata:
    """One MCAP metadata record: its name and its string map."""
    name: str
    data: dict[str, str]


def scan_records(path: Path, complete: bool, validate_crcs: bool, log_time_order: bool) -> Iterator[Message | Metadata]:
    """The messages and metadata records of a file, in one pass: a clean file through its index
    (its metadata first), a truncated one record by record in file order, up to the first
    incomplete or corrupt record (the torn tail of a crashed recording)."""
    with open(path, "rb") as f:
        if complete:
            reader = make_reader(f, validate_crcs=validate_crcs)
            try:
                metadata = [Metadata(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
                it = reader.iter_messages(log_time_order=log_time_order)
            except Exception as exc:  # noqa: BLE001 - any reader error on a file that claims to be whole
                raise LogError(f"{path}: corrupt MCAP data ({type(exc).__name__}: {exc})") from None
            yield from metadata
            while True:
                try:
                    _schema, channel, message = next(it)
                except StopIteration:
                    return
                except Exception as exc:  # noqa: BLE001 - a decompressor's own error types too
                    raise LogError(f"{path}: corrupt MCAP data ({type(exc).__name__}: {exc})") from None
                yield Message(channel.topic, message.log_time, message.publish_time, message.data)
        records = StreamReader(f, validate_crcs=validate_crcs, record_size_limit=1 << 30).records
        topics: dict[int, str] = {}
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception:  # noqa: BLE001 - the truncated tail (EndOfFile, a torn chunk, a bad CRC)
                return
            if isinstance(record, McapMessage):
                topic = topics.get(record.channel_id)
                if topic is not None:
                    yield Message(topic, record.log_time, record.publish_time, record.data)
            elif isinstance(record, McapChannel):
                topics[record.id] = record.topic
            elif isinstance(record, McapMetadata):
                yield Metadata(record.name, dict(record.metadata))


def read_messages(path: str | Path, validate_crcs: bool = True, log_time_order: bool = False) -> Iterator[Message]:
    """Every complete message, in file order (or log-time order). A clean file is read through its
    index; a truncated one by a linear scan that stops at the first incomplete record (what a
    SIGKILL leaves), in file order."""
    path = Path(path)
    complete = is_complete(path)
    for item in scan_records(path, complete, validate_crcs, log_time_order and complete):
        if isinstance(item, Message):
            yield item


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """A file's metadata records by name (the last of a name wins): `zenform` (swarm, recording
    id, start), `zenform_scenario`, `zenform_recorder_end` (see `zenform.logs.recorder`)."""
    path = Path(path)
    complete = is_complete(path)
    return {m.name: m.data for m in scan_records(path, complete, True, False) if isinstance(m, Metadata)}


@dataclass
class RunLog:
    """A run as its log tells it."""

    path: Path
    complete: bool
    swarm: str | None = None
    counts: Counter = field(default_factory=Counter)
    first_log_ns: dict[str, int] = field(default_factory=dict)
    last_log_ns: dict[str, int] = field(default_factory=dict)
    scenario_dict: dict | None = None
    goals: dict[int, Goal] = field(default_factory=dict)
    states: list[WorldState] = field(default_factory=list)
    state_log_ns: list[int] = field(default_factory=list)
    cmds: dict[int, list[Cmd]] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    undecodable: int = 0
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    # Read from several files (zenform.logs.multi): each file's facts and the seams between them.
    files: list = field(default_factory=list)
    seams: list = field(default_factory=list)

    @property
    def robots(self) -> int:
        """How many robots the run had: from the first world state, else from the goals seen, else
        from the scenario (a split part that holds only the run's last events has neither)."""
        if self.states:
            return int(self.states[0].pos.shape[0])
        if self.goals:
            return len(self.goals)
        robots = (self.scenario_dict or {}).get("robots")
        count = robots.get("count") if isinstance(robots, dict) else None
        return count if isinstance(count, int) and not isinstance(count, bool) and count >= 0 else 0

    @property
    def topics(self) -> list[str]:
        """The topics the log has messages on, sorted."""
        return sorted(self.counts)

    def events_of(self, kind: EventKind | str) -> list[Event]:
        """The run's events of one kind, in log order (each one's `payload` already checked)."""
        return [e for e in self.events if e.kind == kind]

    def scenario(self, check_law: bool = False):
        """The validated Scenario the world ran, from its run_start event. A plug-in law is
        imported and made only with `check_law` (`zenform resim`); `info` and `plot` need only its name."""
        from world.scenario.file import parse_scenario

        if self.scenario_dict is None:
            raise LogError(f"{self.path}: no run_start event: the log does not say which scenario ran")
        return parse_scenario(self.scenario_dict, source=f"{self.path} (run_start scenario)", check_law=check_law)

    def law(self) -> dict[str, str] | None:
        """The plug-in law the run used (None: the paper's law): its path, and its distribution
        and version where the world knew them (the run_start event's `law`)."""
        for ev in self.events_of(EventKind.RUN_START):
            named = payload_as(ev, RunStart).law
            if named.get("law"):
                return {k: str(v) for k, v in named.items()}
        control = (self.scenario_dict or {}).get("control")
        if isinstance(control, dict) and control.get("law"):
            return {"law": str(control["law"])}
        return None

    def law_failures(self) -> dict[str, int]:
        """A plug-in law's failures, by kind, summed over the robots' processes (law_failure_tally)."""
        return self.law_failure_tally()[0]

    def law_failure_tally(self) -> tuple[dict[str, int], int]:
        """(a plug-in law's failures by kind, how many robot processes ended without robot_exit).

        A process's robot_exit has its final counts. One that has none (SIGKILLed) adds the
        counts it last announced (law_failed, law_failures). A slot's next process starts from
        zero, so counts that fall mark a new process of the slot."""
        out: dict[str, int] = {}

        def add(counts: dict[str, int]) -> None:
            for kind, count in counts.items():
                out[kind] = out.get(kind, 0) + count

        unexited: dict[int | None, dict[str, int]] = {}  # by slot: the counts of a process still without robot_exit
        lost = 0
        kinds = (EventKind.ROBOT_EXIT, EventKind.LAW_FAILED, EventKind.LAW_FAILURES)
        for ev in (e for e in self.events if e.kind in kinds):
            if ev.kind == EventKind.ROBOT_EXIT:
                counts = payload_as(ev, RobotExit).law_failures
            else:
                announced = ev.payload
                if not isinstance(announced, (LawFailed, LawFailures)):
                    continue
                counts = announced.counts
            last = unexited.pop(ev.robot, None)
            if last is not None and any(counts.get(k, 0) < v for k, v in last.items()):
                add(last)  # an earlier process of this slot ended without a robot_exit
                lost += 1
            if ev.kind == EventKind.ROBOT_EXIT:
                add(counts)
            else:
                unexited[ev.robot] = counts
        for last in unexited.values():
            add(last)
        return out, lost + len(unexited)

    def positions(self) -> np.ndarray:
        """(ticks + 1, N, 2) positions from the world states."""
        return np.stack([s.pos for s in self.states]) if self.states else np.empty((0, 0, 2))

    def targets(self) -> np.ndarray:
        """(ticks + 1, 4) the target's x, y, vx, vy from the world states."""
        return np.array([s.target for s in self.states]) if self.states else np.empty((0, 4))

    def times_s(self) -> np.ndarray:
        """(ticks + 1,) the world states' sim times, s."""
        return np.array([s.t_ns for s in self.states], dtype=float) * 1e-9


class RunBuilder:
    """Builds a RunLog message by message (what `load_run` does for one file, and
    `zenform.logs.multi.load_runs` for the merged messages of several)."""

    def __init__(self, run: RunLog, *, states: bool = True, cmds: bool = False) -> None:
        self.run, self.states, self.cmds = run, states, cmds

    def metadata(self, item: Metadata) -> None:
        """Keep a metadata record (the last of a name wins)."""
        self.run.metadata[item.name] = item.data

    def add(self, msg: Message) -> None:
        """Take one message into the run."""
        run = self.run
        kind = message_type_of_topic(msg.topic)
        run.counts[msg.topic] += 1
        run.first_log_ns.setdefault(msg.topic, msg.log_time_ns)
        run.last_log_ns[msg.topic] = msg.log_time_ns
        if kind is None:
            return
        if run.swarm is None:
            run.swarm = msg.topic.split("/")[1]
        try:
            if kind == "world_state":
                if self.states:
                    run.states.append(WorldState.decode(msg.data))
                    run.state_log_ns.append(msg.log_time_ns)
            elif kind == "event":
                ev = decode_event(msg.data)  # a known kind with malformed data is garbage too
                run.events.append(ev)
                if ev.kind == EventKind.RUN_START:
                    run.scenario_dict = json.loads(payload_as(ev, RunStart).scenario_json)
            elif kind == "goal":
                rid = int(msg.topic.split("/")[3])
                run.goals[rid] = Goal.decode(msg.data)
            elif kind == "cmd" and self.cmds:
                rid = int(msg.topic.split("/")[3])
                run.cmds.setdefault(rid, []).append(Cmd.decode(msg.data))
        except (ProtocolError, ValueError):
            run.undecodable += 1  # recorded garbage (the recorder keeps everything): not part of the run

    def finish(self) -> RunLog:
        """The run, once every message is in: refused if nothing in it is zenform's; a log with no
        run_start (a recorder started mid-run) takes its scenario from the recorder's metadata."""
        run = self.run
        if run.swarm is None:
            raise LogError(f"{run.path}: no zenform channels in this MCAP file")
        if run.scenario_dict is None:
            asked = run.metadata.get("zenform_scenario", {}).get("scenario_json")
            if asked is not None:
                try:
                    scenario = json.loads(asked)
                    if isinstance(scenario, dict):
                        run.scenario_dict = scenario
                except ValueError:
                    pass
        return run


def load_run(path: str | Path, *, states: bool = True, cmds: bool = False) -> RunLog:
    """Read a zenform log; `states`/`cmds` decode those (large) channels too."""
    path = Path(path)
    run = RunLog(path, complete=is_complete(path))
    builder = RunBuilder(run, states=states, cmds=cmds)
    for item in scan_records(path, run.complete, True, False):
        if isinstance(item, Message):
            builder.add(item)
        else:
            builder.metadata(item)
    return builder.finish()
