"""Several log files of one run, read as one: `load_runs(paths)`, with every seam reported.

A run can span several files:
- a **split** recording (`zenform record --split-size/--split-duration`): files of one
  recording (the same `recording_id` in their metadata), nothing doubled or lost at a seam;
- a **recorder restarted** mid-run (a second `zenform record` after the first was killed
  or stopped): its own file. Where both recorders ran at once the same messages are in
  both files (doubled); where neither ran they are in none (lost);
- a **world resumed** (`zenform world --resume LOG`): a later `run_start` event whose data
  carries `resumed_from = {"tick": k, "log": path, "gap_s": g}`.

`load_runs` orders the files by their contents (first log time; first world tick where
the recorders' clocks disagree with the ticks), merges their messages into one stream
(`RunFiles.messages`) in which each message is once, and builds the same `RunLog` that
`zenform.logs.reader.load_run` builds for one file, with `run.files` (a `LogFile` each)
and `run.seams` (a `Seam` each). A seam says where it is (the world ticks on each side,
in ticks and simulated seconds, and the wall-clock gap or overlap), how many messages
per key each side holds, how many were doubled (both files hold them: the merge keeps
one and counts the other) and how many were lost in the gap (per key whose messages
carry a tick: `world/state`, `sense`, `cmd`, the ticks missing on that key at the seam,
counted where the world's states are missing too, give or take `LAG_TICKS`). `reconcile(run)` sets what the publishers say they sent (the world's
`run_end`, each robot's `robot_exit`) against what the files hold, so what no tick
counts (events, goals) is counted too.

A message is doubled when the next file holds the same bytes on the same key within
`SLACK_NS` of receive time of a copy in the files before it (several recorders on one
host, or on hosts whose clocks agree that well). Identical bytes recur legitimately only
for re-sent goals; each copy is matched once, nearest in time, so they are kept.

What is given may be files, directories (every `.mcap` file in one) and stems: the name a
split recording was made to (`runs/run.mcap`, which the recorder never writes itself) stands
for its parts `runs/run_0.mcap`, `runs/run_1.mcap`, ... (`resolve_logs`). Each part also reads
alone: every file carries the swarm, the recording and the scenario in its metadata.

Refused in one line (`LogError`, exit 2): a file that is not a zenform log, a split recording
with a part missing between the parts given or found (the line names it), the same file
twice, files of different swarms, and files of different runs: two `run_start` events
that are not one world resuming the other, world states of one tick that differ, ticks
that go back with no resume, a file that starts after the run in the files before it
ended, a file whose recorder names another scenario.
"""

from __future__ import annotations

import json
import os
import re
from collections import Counter, defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgpack

from protocol import EventKind, decode_event, payload_as
from protocol.errors import ProtocolError
from protocol.events import RobotExit, RunEnd
from protocol.keys import message_type_of_topic

from .reader import (
    LogError,
    Message,
    Metadata,
    RunBuilder,
    RunLog,
    check_file,
    is_complete,
    message_count,
    read_messages,
    scan_records,
)

if TYPE_CHECKING:
    from ..progress import Bar

SLACK_NS = 2_000_000_000  # how far apart two recorders' receive times of one message may be
TICKED = ("world_state", "sense", "cmd")  # message types that carry the world tick they belong to
LAG_TICKS = 5  # how far a key's hole at a seam may reach past the world's gap (see Seam.lost)


@dataclass
class LogFile:
    """One file of a run: what its metadata says it is, and what it holds."""

    path: Path
    complete: bool
    swarm: str | None = None
    recording_id: str | None = None
    split_index: int | None = None
    started_unix_ns: int | None = None
    closed_cleanly: bool = False  # its recorder wrote zenform_recorder_end (a stop, not a kill)
    first_log_ns: int | None = None
    last_log_ns: int | None = None
    first_tick: int | None = None
    last_tick: int | None = None
    counts: Counter = field(default_factory=Counter)  # per key, every message in the file

    @property
    def messages(self) -> int:
        """How many messages the file holds."""
        return sum(self.counts.values())

    def as_dict(self) -> dict:
        """JSON-able."""
        return {"path": str(self.path), "complete": self.complete, "recording_id": self.recording_id,
                "split_index": self.split_index, "closed_cleanly": self.closed_cleanly,
                "first_tick": self.first_tick, "last_tick": self.last_tick, "messages": self.messages,
                "first_log_ns": self.first_log_ns, "last_log_ns": self.last_log_ns}


@dataclass
class Seam:
    """Where one file of a run ends and the next begins, or where the world resumed.

    `kind`: "split" (files of one recording), "recorder" (another recorder's file), or
    "world" (a run_start with `resumed_from`: the world died and resumed). Ticks are world
    ticks; `t_*_s` their simulated times; `wall_gap_s` the receive-time gap from the last
    message before to the first after (negative: the files overlap by that much)."""

    kind: str
    before: str
    after: str
    tick_before: int | None = None
    tick_after: int | None = None
    t_before_s: float | None = None
    t_after_s: float | None = None
    wall_gap_s: float | None = None
    at_s: float | None = None  # receive time of the seam, seconds after the run's first message
    messages_before: dict[str, int] = field(default_factory=dict)  # per key, the file before
    messages_after: dict[str, int] = field(default_factory=dict)  # per key, the file after
    doubled: dict[str, int] = field(default_factory=dict)  # per key: in both files, kept once
    lost: dict[str, int] = field(default_factory=dict)  # per ticked key: its ticks missing at the seam
    lost_ticks: int = 0  # world ticks of which no file holds the state
    resumed_from: dict[str, Any] | None = None  # a world seam: the run_start's resumed_from
    states_before: bool = True  # a world seam: the files read hold states of the world before it

    def as_dict(self) -> dict:
        """JSON-able."""
        return asdict(self)

    def describe(self) -> str:
        """The seam in one line."""
        if self.kind == "world":
            r = self.resumed_from or {}
            gap = r.get("gap_s")
            gap_text = f"{gap:.2f} s" if isinstance(gap, (int, float)) else "an unknown time"
            where = f" (resumed from {r['log']})" if isinstance(r.get("log"), str) else ""
            return f"world resumed at tick {r.get('tick', '?')} after a gap of {gap_text}{where}, in {self.after}"
        what = {"split": "split", "recorder": "recorder restarted"}.get(self.kind, self.kind)
        ticks = f"ticks {_tick(self.tick_before, self.t_before_s)} | {_tick(self.tick_after, self.t_after_s)}"
        if self.wall_gap_s is None:
            timing = ""
        elif self.wall_gap_s < 0:
            timing = f", files overlap {-self.wall_gap_s:.2f} s"
        else:
            timing = f", {self.wall_gap_s:.2f} s with no recorder"
        doubled, lost = sum(self.doubled.values()), sum(self.lost.values())
        return (f"{what}: {Path(self.before).name} -> {Path(self.after).name} at {ticks}{timing}; "
                f"{sum(self.messages_before.values())} | {sum(self.messages_after.values())} messages; "
                f"doubled {doubled}{_by_type(self.doubled)}; lost {lost}{_by_type(self.lost)}"
                + (f" ({self.lost_ticks} world ticks)" if self.lost_ticks else ""))


def _tick(tick: int | None, t_s: float | None) -> str:
    if tick is None:
        return "-"
    return f"{tick}" if t_s is None else f"{tick} ({t_s:.2f} s)"


def _by_type(per_key: dict[str, int]) -> str:
    """Per-key counts summed per message type, e.g. ` (world_state 12, cmd 108)`."""
    per_type: Counter = Counter()
    for key, n in per_key.items():
        if n:
            per_type[message_type_of_topic(key) or key.rsplit("/", 1)[-1]] += n
    return f" ({', '.join(f'{k} {v}' for k, v in per_type.most_common())})" if per_type else ""


def _tick_of(payload: bytes) -> int | None:
    """The `tick` of a world state, sense or command without a full decode (None if it has none)."""
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception:  # noqa: BLE001 - recorded garbage
        return None
    tick = obj.get("tick") if isinstance(obj, dict) else None
    return tick if isinstance(tick, int) and not isinstance(tick, bool) and tick >= 0 else None


def _resumed_from(data: dict) -> dict[str, Any] | None:
    """A run_start's `resumed_from`, if it has a usable one."""
    r = data.get("resumed_from")
    return r if isinstance(r, dict) and isinstance(r.get("tick"), int) else None


def _scenario_identity(scenario: dict | None) -> tuple | None:
    if not isinstance(scenario, dict):
        return None
    robots = scenario.get("robots")
    return (scenario.get("name"), scenario.get("seed"), scenario.get("mode"), scenario.get("tick_hz"),
            robots.get("count") if isinstance(robots, dict) else None)


def _read_head(path: Path) -> LogFile:
    """What a file is, from its metadata and its first messages (up to the first world state)."""
    check_file(path)
    facts = LogFile(path, complete=is_complete(path))
    for item in scan_records(path, facts.complete, True, False):
        if isinstance(item, Metadata):
            if item.name == "zenform":
                facts.swarm = item.data.get("swarm") or facts.swarm
                facts.recording_id = item.data.get("recording_id")
                split = item.data.get("split_index")
                facts.split_index = int(split) if split and split.isdigit() else None
                started = item.data.get("started_unix_ns")
                facts.started_unix_ns = int(started) if started and started.isdigit() else None
            elif item.name == "zenform_recorder_end":
                facts.closed_cleanly = True
            continue
        kind = message_type_of_topic(item.topic)
        if kind is None:
            continue
        if facts.first_log_ns is None:
            facts.first_log_ns = item.log_time_ns
            facts.swarm = facts.swarm or item.topic.split("/")[1]
        if kind == "world_state":
            facts.first_tick = _tick_of(item.data)
            break
    if facts.swarm is None:
        raise LogError(f"{path}: no zenform channels in this MCAP file")
    return facts


_PART = re.compile(r"^(?P<stem>.+)_(?P<index>\d+)(?P<suffix>\.[^.]*)?$")


def _split_parts(stem: Path) -> dict[int, Path]:
    """The files `<stem>_<n><suffix>` beside `stem`, by n (any n, so a hole shows)."""
    suffix = stem.suffix or ".mcap"
    pattern = re.compile(rf"^{re.escape(stem.stem)}_(\d+){re.escape(suffix)}$")
    parts: dict[int, Path] = {}
    if stem.parent.is_dir():
        for p in stem.parent.iterdir():
            m = pattern.match(p.name)
            if m and p.is_file():
                parts[int(m.group(1))] = p
    return parts


def _missing_part(parts: dict[int, Path], stem: str) -> None:
    """Refuse split parts with a hole (0 ... max): the line names the first part missing."""
    for k in range(max(parts) + 1):
        if k not in parts:
            have = ", ".join(str(i) for i in sorted(parts))
            named = next(iter(parts.values()))
            missing = named.with_name(_PART.sub(rf"\g<stem>_{k}\g<suffix>", named.name))
            raise LogError(f"{missing}: missing: part {k} of the split recording {stem} (found parts {have})")


def resolve_logs(specs: Sequence[str | Path]) -> list[Path]:
    """The files that `specs` name: a file is itself; a directory, every `.mcap` file in it; a
    name that is no file but has split parts beside it (`run.mcap` for `run_0.mcap`,
    `run_1.mcap`, ...), all of them, in order, refused if one is missing before the last."""
    out: list[Path] = []
    for spec in map(Path, specs):
        if spec.is_dir():
            found = sorted((p for p in spec.iterdir() if p.suffix == ".mcap" and p.is_file()
                            and not p.name.startswith(".")), key=_natural)
            if not found:
                raise LogError(f"{spec}: a directory with no .mcap file in it")
            out += found
        elif spec.exists():
            out.append(spec)
        else:
            parts = _split_parts(spec)
            if not parts:
                out.append(spec)  # refused as "no such file" when read
                continue
            _missing_part(parts, str(spec))
            out += [parts[k] for k in sorted(parts)]
    return out


def _natural(p: Path) -> tuple:
    """`run_2` before `run_10`."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name))


def _check_parts(heads: list[LogFile]) -> None:
    """The split parts of one recording given together must have no hole between them."""
    by_recording: dict[str, dict[int, Path]] = defaultdict(dict)
    for h in heads:
        if h.recording_id is not None and h.split_index is not None:
            by_recording[h.recording_id][h.split_index] = h.path
    for parts in by_recording.values():
        hole = next((k for k in range(min(parts), max(parts)) if k not in parts), None)
        if hole is None:
            continue
        named = parts[min(parts)]
        m = _PART.match(named.name)
        suffix = (m["suffix"] or "") if m else ""
        missing = named.with_name(f"{m['stem']}_{hole}{suffix}") if m else f"part {hole}"
        stem = named.with_name(f"{m['stem']}{suffix}") if m else named
        have = ", ".join(str(i) for i in sorted(parts))
        raise LogError(f"{missing}: missing: part {hole} of the split recording {stem} (given parts {have})")


def _ordered(files: list[LogFile]) -> list[LogFile]:
    """By first receive time (a file with no message: by its recorder's start), split index next."""
    def when(f: LogFile) -> int:
        return f.first_log_ns if f.first_log_ns is not None else (f.started_unix_ns or 0)

    return sorted(files, key=lambda f: (when(f), f.split_index or 0))


class RunFiles:
    """Several files of one run, checked and ordered; `messages()` merges them (see the module doc)."""

    def __init__(self, paths: Sequence[str | Path], progress: Bar | None = None) -> None:
        self.progress = progress  # advanced once a message read (doubled ones too)
        if not paths:
            raise LogError("no log files given")
        paths = resolve_logs(paths)
        resolved: dict[tuple[int, int], Path] = {}
        heads = []
        for p in map(Path, paths):
            head = _read_head(p)
            st = os.stat(p)
            twin = resolved.get((st.st_dev, st.st_ino))
            if twin is not None:
                raise LogError(f"{p}: given twice (also as {twin})")
            resolved[(st.st_dev, st.st_ino)] = p
            heads.append(head)
        _check_parts(heads)
        swarms = {h.swarm for h in heads}
        if len(swarms) > 1:
            a = heads[0]
            b = next(h for h in heads if h.swarm != a.swarm)
            raise LogError(f"{b.path}: swarm {b.swarm!r}, but {a.path} is swarm {a.swarm!r}: not one run")
        self.files = _ordered(heads)
        self.seams: list[Seam] = []
        self.scenario: dict | None = None  # the run's, from its run_start (or a recorder's metadata)
        self._started_in: Path | None = None  # the file of the run's (first) run_start
        self._ended_in: Path | None = None  # the file of the run's run_end

    def message_total(self) -> int | None:
        """How many messages the files hold, from their summaries (None if one has none: truncated)."""
        total = 0
        for f in self.files:
            n = message_count(f.path) if f.complete else None
            if n is None:
                return None
            total += n
        return total

    @property
    def label(self) -> Path:
        """What the merged run is called: the first file, or `FIRST (+N files)` in messages."""
        return self.files[0].path

    def messages(self) -> Iterator[Message | Metadata]:
        """Every message of the run once, file after file, with each file's metadata records;
        fills `seams` and each file's facts as it goes. Raises LogError on files of two runs."""
        files = self.files
        # Copies in the dedup window (by a hash of the bytes: a window can hold a long overlap).
        recent: dict[tuple[str, int], list[int]] = defaultdict(list)
        recent_states: dict[int, tuple[int, int]] = {}  # tick -> (world segment, hash of the state)
        last_ticked: dict[str, bytes] = {}  # per ticked key, the last message so far
        prefix_last_log: int | None = None
        prefix_last_tick: int | None = None
        run_first_log: int | None = None
        self._started_in = self._ended_in = None
        segment = 0  # world segments: each resumed run_start begins the next
        states_seen = False
        for i, f in enumerate(files):
            later = [g.first_log_ns for g in files[i + 1:] if g.first_log_ns is not None]
            keep_from = (min(later) - SLACK_NS) if later else None  # what the next seam may double
            ended_before = self._ended_in
            seam: Seam | None = None
            ticks_before: dict[str, int | None] = {}
            first_after: dict[str, int] = {}
            world_after: int | None = None
            if i > 0 and prefix_last_log is not None:
                before = files[i - 1]
                same = before.recording_id is not None and before.recording_id == f.recording_id
                seam = Seam("split" if same else "recorder", str(before.path), str(f.path),
                            tick_before=prefix_last_tick, messages_before=dict(before.counts))
                window = (f.first_log_ns or 0) - SLACK_NS
                for key in list(recent):
                    kept = [t for t in recent[key] if t >= window]
                    if kept:
                        recent[key] = kept
                    else:
                        del recent[key]
                ticks_before = {k: _tick_of(d) for k, d in last_ticked.items()}
            doubled: Counter = Counter()
            resumed_here = False
            world_seams: list[Seam] = []
            f.counts.clear()
            for item in scan_records(f.path, f.complete, True, False):
                if isinstance(item, Metadata):
                    if item.name == "zenform_scenario":
                        self._check_scenario(f, item.data.get("scenario_json"))
                    yield item
                    continue
                msg = item
                if self.progress is not None:
                    self.progress.advance()
                f.counts[msg.topic] += 1
                f.last_log_ns = msg.log_time_ns
                kind = message_type_of_topic(msg.topic)
                tick = _tick_of(msg.data) if kind in TICKED else None
                if kind == "world_state" and tick is not None:
                    f.last_tick = tick
                digest = hash(msg.data)
                # Only another recorder's file can hold what this one held: one recorder writes each
                # message once, so at a split seam equal bytes are two messages (a babbler's repeats).
                if (seam is not None and seam.kind != "split" and prefix_last_log is not None
                        and msg.log_time_ns <= prefix_last_log + SLACK_NS):
                    copies = recent.get((msg.topic, digest))
                    if copies:
                        nearest = min(copies, key=lambda t: abs(t - msg.log_time_ns))
                        if abs(nearest - msg.log_time_ns) <= SLACK_NS:
                            copies.remove(nearest)
                            doubled[msg.topic] += 1
                            continue
                if run_first_log is None:
                    run_first_log = msg.log_time_ns
                if kind == "event" and (b"run_start" in msg.data or b"run_end" in msg.data):
                    world = self._run_event(f, msg)
                    if world is not None:
                        world.at_s = (msg.log_time_ns - run_first_log) * 1e-9
                        world.states_before = states_seen
                        world_seams.append(world)
                        resumed_here = True
                        segment += 1
                if kind == "world_state" and tick is not None:
                    if ended_before is not None and not resumed_here:
                        raise LogError(f"{f.path}: holds world states after the run in {ended_before} ended "
                                       "(run_end): not one run")
                    if seam is not None:
                        other = recent_states.get(tick)
                        if other is not None and other[0] == segment and other[1] != digest:
                            raise LogError(f"{f.path}: its world state at tick {tick} differs from the one in "
                                           f"{files[i - 1].path}: not one run")
                        if world_after is None:
                            world_after = tick
                            if (prefix_last_tick is not None and tick <= prefix_last_tick and not resumed_here
                                    and other is None):
                                raise LogError(f"{f.path}: its ticks begin at {tick}, back before tick "
                                               f"{prefix_last_tick} of {files[i - 1].path}, with no resume: "
                                               "not one run")
                    states_seen = True
                if seam is not None and tick is not None and msg.topic not in first_after:
                    first_after[msg.topic] = tick
                yield msg
                if tick is not None:
                    last_ticked[msg.topic] = msg.data
                if keep_from is not None and msg.log_time_ns >= keep_from:
                    recent[(msg.topic, digest)].append(msg.log_time_ns)
                    if kind == "world_state" and tick is not None:
                        recent_states[tick] = (segment, digest)
            if seam is not None:
                self._finish_seam(seam, f, doubled, ticks_before, first_after, world_after, prefix_last_log,
                                  run_first_log)
                self.seams.append(seam)
            self.seams.extend(world_seams)
            if f.last_log_ns is not None:
                prefix_last_log = f.last_log_ns if prefix_last_log is None else max(prefix_last_log, f.last_log_ns)
            if f.last_tick is not None:
                prefix_last_tick = f.last_tick if prefix_last_tick is None else max(prefix_last_tick, f.last_tick)
            if keep_from is None:
                recent_states.clear()

    def _check_scenario(self, f: LogFile, scenario_json: str | None) -> None:
        """A recorder's metadata names the scenario the world said it runs: it must be the run's."""
        try:
            scenario = json.loads(scenario_json) if scenario_json else None
        except ValueError:
            return
        if not isinstance(scenario, dict):
            return
        if self.scenario is None:
            self.scenario = scenario
            return
        mine, theirs = _scenario_identity(scenario), _scenario_identity(self.scenario)
        if mine is not None and theirs is not None and mine != theirs:
            raise LogError(f"{f.path}: its recorder saw scenario {mine[0]!r} (seed {mine[1]}, {mine[4]} robots), "
                           f"the run is {theirs[0]!r} (seed {theirs[1]}, {theirs[4]} robots): not one run")

    def _run_event(self, f: LogFile, msg: Message) -> Seam | None:
        """A run_start or run_end passing: note it; a resumed run_start is a world seam (returned);
        a second run_start in a later file than the first is another run (refused)."""
        try:
            ev = decode_event(msg.data)
        except (ProtocolError, ValueError):
            return None
        if ev.kind == EventKind.RUN_END and ev.source == "world":
            self._ended_in = f.path
            return None
        if ev.kind != EventKind.RUN_START:
            return None
        resumed = _resumed_from(ev.data)
        try:
            scenario = json.loads(ev.data.get("scenario_json", ""))
        except (TypeError, ValueError):
            scenario = None
        if resumed is not None:
            self._ended_in = None
            if isinstance(scenario, dict):
                self.scenario = scenario
            gap = resumed.get("gap_s")
            return Seam("world", str(resumed.get("log", "")), str(f.path), tick_after=resumed["tick"],
                        wall_gap_s=float(gap) if isinstance(gap, (int, float)) else None,
                        resumed_from=dict(resumed))
        if self._started_in is not None and self._started_in != f.path:
            raise LogError(f"{f.path}: another run starts in it (run_start), after the one in {self._started_in}: "
                           "not one run")
        self._started_in = self._started_in or f.path
        if isinstance(scenario, dict):
            if self.scenario is not None and _scenario_identity(scenario) != _scenario_identity(self.scenario):
                raise LogError(f"{f.path}: its run_start is scenario {scenario.get('name')!r}, not the one "
                               "another file's recorder saw: not one run")
            self.scenario = scenario
        return None

    def _finish_seam(self, seam: Seam, f: LogFile, doubled: Counter, ticks_before: dict[str, int | None],
                     first_after: dict[str, int], world_after: int | None, prefix_last_log: int | None,
                     run_first_log: int | None) -> None:
        hz = self.scenario.get("tick_hz") if isinstance(self.scenario, dict) else None
        hz = float(hz) if isinstance(hz, (int, float)) and hz > 0 else None
        seam.tick_after = world_after if world_after is not None else f.first_tick
        if hz is not None:
            seam.t_before_s = None if seam.tick_before is None else seam.tick_before / hz
            seam.t_after_s = None if seam.tick_after is None else seam.tick_after / hz
        if prefix_last_log is not None and f.first_log_ns is not None:
            seam.wall_gap_s = (f.first_log_ns - prefix_last_log) * 1e-9
            if run_first_log is not None:
                seam.at_s = (min(prefix_last_log, f.first_log_ns) - run_first_log) * 1e-9
        seam.messages_after = dict(f.counts)
        seam.doubled = dict(doubled)
        a_w, b_w = seam.tick_before, world_after
        if a_w is not None and b_w is not None and b_w > a_w + 1:
            seam.lost_ticks = b_w - a_w - 1
            # Each key's own hole at the seam (a command trails its tick's state, so its hole may
            # begin or end a tick or two off the world's), within LAG_TICKS of the world's gap: a
            # publisher that was down long before the seam is not the seam's loss.
            for key, b_k in first_after.items():
                a_k = ticks_before.get(key)
                if a_k is None:
                    continue
                n = min(b_k, b_w + LAG_TICKS) - max(a_k, a_w - LAG_TICKS) - 1
                if n > 0:
                    seam.lost[key] = n


def load_runs(paths: Sequence[str | Path], *, states: bool = True, cmds: bool = False,
              progress: str | None = None, quiet: bool = False) -> RunLog:
    """Read one or several files of one run as one `RunLog` (with `files` and `seams`); `paths`
    as `resolve_logs` takes them (files, directories, split stems).

    One file gives what `load_run` gives (plus a world seam, if the world resumed inside it).
    `progress`: a label for a bar of the messages read (on a terminal, unless `quiet`)."""
    files = RunFiles(paths)
    if progress is None:
        return _build(files, states, cmds)
    from ..progress import bar

    with bar(progress, files.message_total(), quiet=quiet) as b:
        files.progress = b
        return _build(files, states, cmds)


def iter_messages(paths: Sequence[str | Path], *, log_time_order: bool = False) -> Iterator[Message]:
    """Every message of the files `paths` name (see `resolve_logs`), once, as one run: one file as
    `read_messages` reads it, several merged by `RunFiles` (file after file, in file order)."""
    files = resolve_logs(paths)
    if len(files) == 1:
        yield from read_messages(files[0], log_time_order=log_time_order)
        return
    for item in RunFiles(files).messages():
        if isinstance(item, Message):
            yield item


def _build(files: RunFiles, states: bool, cmds: bool) -> RunLog:
    first = files.files[0]
    run = RunLog(first.path, complete=all(f.complete for f in files.files))
    builder = RunBuilder(run, states=states, cmds=cmds)
    for item in files.messages():
        if isinstance(item, Message):
            builder.add(item)
        elif item.name not in run.metadata:  # the first file's record of each name
            builder.metadata(item)
    run = builder.finish()
    run.files = files.files
    run.seams = files.seams
    return run


def reconcile(run: RunLog) -> dict | None:
    """What the publishers say they sent against what the log holds, per message type.

    The world's `run_end` counts its goals, states, sensing and events; each robot's
    `robot_exit` its commands (a robot process that was killed says nothing: its slot is
    then marked incomplete). None without a run_end (a run whose world never finished), and for
    a run whose world resumed (each world counts only what it published itself)."""
    ends = [e for e in run.events_of(EventKind.RUN_END) if e.source == "world"]
    if not ends or any(s.kind == "world" for s in run.seams):
        return None
    published = payload_as(ends[-1], RunEnd).published
    ns = run.swarm
    recorded: Counter = Counter()
    for topic, n in run.counts.items():
        kind = message_type_of_topic(topic)
        if kind in ("world_state", "sense", "goal") and topic.split("/")[1] == ns:
            recorded[kind] += n
    recorded["event"] = sum(1 for e in run.events if e.source == "world")
    world = {kind: {"published": int(n), "recorded": int(recorded.get(kind, 0)),
                    "missing": int(n) - int(recorded.get(kind, 0))} for kind, n in sorted(published.items())}
    exits: dict[int, int] = defaultdict(int)
    exited: Counter = Counter()
    for e in run.events_of(EventKind.ROBOT_EXIT):
        if e.robot is not None:
            exits[e.robot] += int(payload_as(e, RobotExit).published.get("cmd", 0))
            exited[e.robot] += 1
    holders = Counter(e.robot for e in run.events_of(EventKind.ROBOT_READY) if e.robot is not None)
    robots = {}
    for rid in sorted(exits):
        recorded_cmd = run.counts.get(f"zenform/{ns}/robot/{rid}/cmd", 0)
        robots[str(rid)] = {"published": exits[rid], "recorded": recorded_cmd, "missing": exits[rid] - recorded_cmd,
                            "complete": exited[rid] >= holders.get(rid, 0)}
    sensing = run.metadata.get("zenform", {}).get("sensing", "true") != "false"
    return {"world": world, "robots_cmd": robots, "sensing_recorded": sensing}


def format_seams(run: RunLog) -> list[str]:
    """The files and seams of a run as the lines `zenform info` prints (none for one plain file)."""
    if len(run.files) <= 1 and not run.seams:
        return []
    lines = [f"  {len(run.files)} files, read as one run:"] if len(run.files) > 1 else []
    for f in run.files if len(run.files) > 1 else []:
        state = "complete" if f.complete else "truncated"
        ticks = "no world states" if f.first_tick is None else f"ticks {f.first_tick}-{f.last_tick}"
        lines.append(f"    {f.path}  ({state}{', closed cleanly' if f.closed_cleanly else ''}): "
                     f"{ticks}, {f.messages} messages")
    for i, seam in enumerate(run.seams, 1):
        lines.append(f"  seam {i}: {seam.describe()}")
    return lines

