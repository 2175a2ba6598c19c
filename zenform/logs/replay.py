"""`zenform replay`: put a log back on the bus with its recorded timing.

A reader thread decodes ahead into a bounded queue so the sender never waits on
the file; the sender sleeps to each message's scheduled time (log time scaled by
`rate`) and measures how late each send was. It first waits until the keys it will
publish have subscribers, so a late joiner loses nothing. Pause, resume and step
come from a queryable on the bus (`<ns>/replay/control`) or the terminal. It runs
over the `Bus` only (publishers, their matching status, a queryable), so a unit
test replays over the in-memory bus. The log may be several files of one run (a split
recording's name, a directory, the files: `zenform.logs.multi.iter_messages`), sent as one;
`topics` are Zenoh key expressions (`zenform.logs.record_args.TopicFilter`).

`--into-world` is the other replay: the log's robots, as puppets. One process holds
every logged robot's liveliness token and answers each sensing tick with the
command that robot logged for it, so a fresh world (perhaps a changed one) is
driven by the same commands. The puppets stop when the world announces `run_end`, or
once every robot's last logged command has been asked for and sent (then after a short
grace for the world's `run_end`, so that the run ends before its robots leave).
"""

from __future__ import annotations

import json
import queue
import secrets
import sys
import threading
import time
from dataclasses import dataclass

from protocol import Cmd, Event, EventKind, Goal, Keys, ProtocolError, Sense, decode_event
from protocol.bus import Bus, Publisher, query_typed

from .multi import iter_messages, load_runs
from .reader import LogError, Message
from .record_args import TopicFilter

_END = object()
USED_UP_GRACE_S = 2.0  # the log's commands are used up: how long the puppets still wait for run_end


@dataclass
class ReplayStats:
    """What a replay did: messages sent, over how long, how late the sends were, and keys nobody subscribed to."""
    messages: int = 0
    duration_s: float = 0.0
    late_p50_ms: float = 0.0
    late_p99_ms: float = 0.0
    late_max_ms: float = 0.0
    messages_per_s: float = 0.0
    unmatched_keys: int = 0
    loops: int = 0

    def as_dict(self) -> dict:
        """The stats as a plain dict, as `zenform replay --stats-json` writes them."""
        return dict(vars(self))


class Control:
    """Pause / resume / step / quit, shared by the queryable, the terminal and the sender."""

    def __init__(self, paused: bool) -> None:
        self._cond = threading.Condition()
        self.paused = paused
        self.steps = 0
        self.quit = False
        self.sent = 0

    def command(self, what: str) -> dict:
        """Apply one control command (pause, resume, toggle, step, quit, status); returns the status, or an error for anything else."""
        with self._cond:
            if what == "pause":
                self.paused = True
            elif what == "resume":
                self.paused = False
            elif what == "toggle":
                self.paused = not self.paused
            elif what == "step":
                self.steps += 1
            elif what == "quit":
                self.quit = True
            elif what != "status":
                return {"error": f"unknown command {what!r}: pause, resume, step, status or quit"}
            self._cond.notify_all()
            return {"paused": self.paused, "sent": self.sent}

    def answer(self, cmd: str, payload: bytes | None) -> str:
        """The control queryable's reply (JSON) to `?cmd=...` or a payload naming the command.

        Any bytes may arrive: not UTF-8 (ZBytes.to_string would raise in Zenoh's thread) or
        huge; only the first 64 characters can name a command."""
        what = cmd or ("status" if payload is None else payload[:64].decode("utf-8", "replace").strip())
        return json.dumps(self.command(what[:64] or "status"))

    def wait_turn(self, stop: threading.Event) -> float:
        """Block while paused (unless a step is pending); returns seconds spent paused."""
        t0 = time.perf_counter()
        with self._cond:
            while self.paused and not self.steps and not self.quit and not stop.is_set():
                self._cond.wait(0.1)
            if self.paused and self.steps:
                self.steps -= 1
        return time.perf_counter() - t0


def _selector(topics: list[str] | None):
    """`--topics` as Zenoh key expressions (see `record_args.TopicFilter`); viewing channels
    (e.g. /foxglove/scene) are not Zenoh keys and are never put on the bus."""
    return TopicFilter(topics)


def _remap(topic: str, swarm: str | None) -> str:
    if not swarm:
        return topic
    parts = topic.split("/")
    return "/".join([parts[0], swarm, *parts[2:]])


class Replayer:
    """Puts a log's messages back on a bus with their recorded timing (see the module doc)."""

    def __init__(self, bus: Bus, path: str | list[str], *, rate: float = 1.0, max_speed: bool = False,
                 topics: list[str] | None = None, start_s: float = 0.0, end_s: float | None = None,
                 loop: bool = False, paused: bool = False, wait_subscribers_s: float = 10.0,
                 swarm: str | None = None, read_ahead: int = 20_000, quiet: bool = True) -> None:
        self.bus = bus
        self.paths = [path] if isinstance(path, str) else list(path)  # one run's files (see multi.resolve_logs)
        self.path = " + ".join(self.paths)
        self.quiet = quiet  # no progress bar (one draws only on a terminal anyway)
        self._selected = _selector(topics)
        self.rate, self.max_speed = rate, max_speed
        self.topics, self.start_s, self.end_s = topics, start_s, end_s
        self.loop, self.wait_subscribers_s, self.swarm = loop, wait_subscribers_s, swarm
        self.control = Control(paused)
        self.read_ahead = read_ahead
        self._pubs: dict[str, Publisher] = {}
        first = last = None
        keys: set[str] = set()
        for msg in iter_messages(self.paths):
            if self._selected(msg.topic):
                keys.add(msg.topic)
                first = msg.log_time_ns if first is None else min(first, msg.log_time_ns)
                last = msg.log_time_ns if last is None else max(last, msg.log_time_ns)
        if first is None or last is None:
            raise LogError(f"{self.path}: no messages on the selected topics")
        self.first_log_ns, self.last_log_ns = first, last
        self.keys = sorted(keys)

    def _publishers(self) -> dict[str, Publisher]:
        for topic in self.keys:
            self._pubs[topic] = self.bus.publisher(_remap(topic, self.swarm))
        return self._pubs

    def wait_for_subscribers(self, stop: threading.Event) -> list[str]:
        """Wait until every key has a subscriber (or the timeout); returns the keys without one."""
        deadline = time.monotonic() + self.wait_subscribers_s
        while True:
            missing = [t for t, p in self._pubs.items() if not p.matching]
            if not missing or time.monotonic() >= deadline or stop.is_set():
                return missing
            time.sleep(0.02)

    def _read(self, out: queue.Queue, stop: threading.Event) -> None:
        lo = self.first_log_ns + int(self.start_s * 1e9)
        hi = None if self.end_s is None else self.first_log_ns + int(self.end_s * 1e9)
        try:
            for msg in iter_messages(self.paths, log_time_order=True):
                if stop.is_set():
                    break
                if not self._selected(msg.topic) or msg.log_time_ns < lo:
                    continue
                if hi is not None and msg.log_time_ns >= hi:
                    break
                out.put(msg)
        finally:
            out.put(_END)

    def run(self, stop: threading.Event) -> ReplayStats:
        """Send the selected messages (looping if asked) until done, quit or `stop`; the figures."""
        # The reader thread decompresses in Python; a short GIL switch interval keeps it from
        # holding the sender past a due time (5 ms by default: the whole timing budget).
        interval = sys.getswitchinterval()
        sys.setswitchinterval(0.0002)
        try:
            return self._run(stop)
        finally:
            sys.setswitchinterval(interval)

    def _run(self, stop: threading.Event) -> ReplayStats:
        self._publishers()
        stats = ReplayStats(unmatched_keys=len(self.wait_for_subscribers(stop)))
        lateness: list[float] = []
        t_begin = time.perf_counter()
        from ..progress import bar

        log0 = self.first_log_ns + int(self.start_s * 1e9)
        log_end = self.last_log_ns if self.end_s is None else min(self.last_log_ns,
                                                                  self.first_log_ns + int(self.end_s * 1e9))
        with bar("replay (log time)", max(0.0, (log_end - log0) * 1e-9), unit="s", quiet=self.quiet) as shown:
            self._send_all(stop, stats, lateness, log0, shown)
        stats.duration_s = time.perf_counter() - t_begin
        if lateness:
            late = sorted(abs(x) * 1e3 for x in lateness)
            stats.late_p50_ms = late[len(late) // 2]
            stats.late_p99_ms = late[min(len(late) - 1, int(0.99 * len(late)))]
            stats.late_max_ms = late[-1]
        stats.messages_per_s = stats.messages / stats.duration_s if stats.duration_s > 0 else 0.0
        return stats

    def _send_all(self, stop: threading.Event, stats: ReplayStats, lateness: list[float], log0: int, shown) -> None:
        while not stop.is_set() and not self.control.quit:
            q: queue.Queue = queue.Queue(maxsize=self.read_ahead)
            threading.Thread(target=self._read, args=(q, stop), daemon=True).start()
            wall0 = None
            while not stop.is_set() and not self.control.quit:
                item = q.get()
                if item is _END:
                    break
                msg: Message = item
                paused = self.control.wait_turn(stop)
                now = time.perf_counter()
                if wall0 is None:
                    wall0 = now
                wall0 += paused
                if not self.max_speed:
                    due = wall0 + (msg.log_time_ns - log0) * 1e-9 / self.rate
                    if self.control.paused:  # stepping: send now, the schedule moves with us
                        wall0 += now - due
                        due = now
                    while now < due and not stop.is_set():
                        time.sleep(min(due - now, 0.05))
                        now = time.perf_counter()
                    self._pubs[msg.topic].put(msg.data)
                    lateness.append(time.perf_counter() - due)
                else:
                    self._pubs[msg.topic].put(msg.data)
                stats.messages += 1
                self.control.sent = stats.messages
                shown.update(max(0.0, (msg.log_time_ns - log0) * 1e-9))
            stats.loops += 1
            if not self.loop:
                break

    def serve_control(self, keys: Keys) -> object:
        """Answer `<ns>/replay/control` queries (`?cmd=pause` or a payload naming the command)."""
        def on_query(key: str, params: str, payload: bytes | None) -> bytes:
            cmd = dict(p.partition("=")[::2] for p in params.split(";") if p).get("cmd", "")
            return self.control.answer(cmd, payload).encode()

        return self.bus.serve(f"{keys.ns}/replay/control", on_query, with_payload=True)


def terminal_control(control: Control, stop: threading.Event) -> None:
    """Space: pause/resume, s: step, q: quit (only when stdin is a terminal)."""
    if not sys.stdin.isatty():
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)

    def restore() -> None:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)

    def read_keys() -> None:
        try:
            tty.setcbreak(fd)
            while not stop.is_set():
                ch = sys.stdin.read(1)
                if ch == " ":
                    control.command("toggle")
                elif ch == "s":
                    control.command("step")
                elif ch in ("q", ""):
                    control.command("quit")
                    break
        finally:
            restore()

    threading.Thread(target=read_keys, daemon=True).start()
    import atexit

    atexit.register(restore)


class CommandsLeft:
    """Which robots still have logged commands ahead: a robot's are used up once the world has
    asked for the tick of its last one (or a later tick); `used_up` is set when all are."""

    def __init__(self, ticks: dict[int, list[int]]) -> None:
        self._last = {rid: max(t) for rid, t in ticks.items() if t}
        self._left = set(self._last)
        self._lock = threading.Lock()
        self.used_up = threading.Event()
        if not self._left:
            self.used_up.set()

    def asked(self, robot: int, tick: int) -> None:
        """The world asked `robot` for its command of `tick`."""
        if robot in self._left and tick >= self._last[robot]:
            with self._lock:
                self._left.discard(robot)
                if not self._left:
                    self.used_up.set()


class PuppetRobots:
    """The log's robots, answering a live world's sensing with their logged commands."""

    def __init__(self, bus: Bus, path: str | list[str], swarm: str | None = None) -> None:
        paths = [path] if isinstance(path, str) else list(path)
        path = " + ".join(paths)
        run = load_runs(paths, states=False, cmds=True)
        self.keys = Keys(swarm or run.swarm or "default")
        self.commands: dict[tuple[int, int], tuple[float, float]] = {}
        for rid, cmds in run.cmds.items():
            for c in cmds:
                self.commands.setdefault((rid, c.tick), c.u)
        self.robots = sorted(run.cmds) or sorted(run.goals)
        if not self.robots:
            raise LogError(f"{path}: no robot commands in this log")
        self.answered = 0
        self.unknown_ticks = 0
        self.nonce = {rid: secrets.token_hex(8) for rid in self.robots}
        self.incarnation: dict[int, str] = {}
        self.progress = CommandsLeft({rid: [c.tick for c in run.cmds.get(rid, [])] for rid in self.robots})
        self.run_ended = threading.Event()
        self._pubs = {rid: bus.publisher(self.keys.cmd(rid)) for rid in self.robots}
        for rid in self.robots:
            bus.subscribe_typed(self.keys.sense(rid), Sense.decode, self._on_sense, _ignore)
        bus.subscribe_typed(self.keys.events, decode_event, self._on_event, _ignore)
        for rid in self.robots:
            bus.declare_token(self.keys.alive_robot(rid))
        self.bus = bus

    def wait_done(self, stop: threading.Event, grace_s: float = USED_UP_GRACE_S) -> str:
        """Until the world's run ends, the log's commands are used up (and `grace_s` more has passed
        without a `run_end`), or `stop`; says which: "run_end", "used up" or "stopped"."""
        give_up: float | None = None
        while not stop.is_set():
            if self.run_ended.wait(0.1):
                return "run_end"
            if self.progress.used_up.is_set():
                give_up = give_up or time.monotonic() + grace_s
                if time.monotonic() >= give_up:
                    return "used up"
        return "stopped"

    def fetch_goals(self, stop: threading.Event) -> None:
        """Take each robot's goal from the world (the world starts once every robot has one)."""
        pending = set(self.robots)
        while pending and not stop.is_set():
            for rid in sorted(pending):
                for _key, goal in query_typed(self.bus, self.keys.goal(rid), 0.5, Goal.decode,
                                              f"nonce={self.nonce[rid]}"):
                    self.incarnation[rid] = goal.holder
                    pending.discard(rid)
            if pending:
                stop.wait(0.2)

    def _on_sense(self, key: str, sense: Sense) -> None:
        rk = self.keys.robot_of(key)
        if rk is None:
            return
        rid = rk[0]
        u = self.commands.get((rid, sense.tick))
        if u is None:
            self.unknown_ticks += 1
        else:
            self._pubs[rid].put(Cmd(sense.tick, sense.t_ns, u, self.incarnation.get(rid, "")).encode())
            self.answered += 1
        self.progress.asked(rid, sense.tick)

    def _on_event(self, key: str, event: Event) -> None:
        if event.kind == EventKind.RUN_END and event.source == "world":
            self.run_ended.set()


def _ignore(key: str, error: ProtocolError) -> None:
    """Sensing that is not a message: a puppet answers only what its robot logged."""
