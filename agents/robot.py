"""The robot process: its own sense and goal in, its command out, nothing else.

It knows only its id and a Zenoh endpoint. Its goal comes from the world (a query
at start-up, re-sent puts when the formation changes); each valid sensing message
is answered with one command for the same tick. Bad bytes are dropped, counted and
announced as events; they never reach the control law.

A robot no launcher supervises (SUPERVISED_ENV unset) carries out a kill fault that names it
on itself: it hears the world's process-fault announcements (`<ns>/world/announcements`, one
FaultAnnouncement a fault's start or end, not every event of the run), acknowledges it (a
FaultAck) and SIGKILLs itself as a killed process would die (`honour_kill`). A supervised
robot's faults are its supervisor's. Every robot says who it is (a RobotReport: slot, pid,
host, incarnation, supervised) on `<ns>/robot/<id>/process`, put once it holds the slot and
answered to a query, so supervisors and `zenform chaos` find it.
"""

from __future__ import annotations

import gc
import os
import secrets
import signal
import socket
import threading
import time
from collections.abc import Callable

from protocol import Cmd, Goal, Keys, ProtocolError, Sense
from protocol.bus import Bus, EventLog, ask
from protocol.control import (
    FaultAck,
    FaultAnnouncement,
    GoalRefusal,
    Refusal,
    RobotReport,
    SlotGrant,
    SlotRequest,
)
from protocol.errors import BadInput
from protocol.events import EventKind

from .law import initial_state, step
from .models import Controller, controller
from .plugin import Guard, LawError, load_for_goal

# Set by every zenform launcher in its children's environment (zenform.host.children).
SUPERVISED_ENV = "ZENFORM_SUPERVISED"


class RobotNode:
    """One robot's bus-facing logic around the pure control law."""

    def __init__(self, bus: Bus, keys: Keys, robot_id: int, nonce: str | None = None, host: str | None = None) -> None:
        self.bus, self.keys, self.id = bus, keys, robot_id
        self.source = f"robot-{robot_id}"
        self.nonce = nonce or secrets.token_hex(8)  # names this process when it asks for the slot
        self.incarnation = ""  # granted by the world with the goal; carried by every command
        self.goal: Goal | None = None
        self.state = initial_state()
        self._command: Controller = step  # the goal's robot model's step (the law itself for a point)
        # A plug-in law (the goal names one): loaded here, run guarded (agents.plugin.Guard).
        self._guard: Guard | None = None
        self._law_key: tuple[str, str, str] = ("", "", "point")
        # What law_failures last announced (the counts, when): at most once a second while they grow.
        self._announced: tuple[dict[str, int], float] = ({}, 0.0)
        self.cmds_published = 0
        self.senses_without_goal = 0
        # A sense that came before the goal's reply: the world grants the slot when it answers the
        # query, so its next tick's sense can overtake the answer on the way here. Answered once the
        # goal is held (lockstep waits for it), so a restart lands on the same tick in every run.
        self._waiting_sense: Sense | None = None
        self._lock = threading.Lock()
        self.events = EventLog(bus, keys, self.source)
        self._cmd_pub = bus.publisher(keys.cmd(robot_id))
        # Inline, both: a goal the world re-sends before a tick's sensing is taken before that
        # sensing (on threads of their own, the sense could win, and the same lockstep run give
        # another command at that tick; zenoh's default).
        bus.subscribe(keys.goal(robot_id), self._on_goal, inline=True)
        bus.subscribe_typed(keys.sense(robot_id), Sense.decode, self.on_sense, self._reject, inline=True)
        # Declared last: whoever sees a token can rely on the subscriptions above. The host's
        # token first: that host's relay may ask for this robot's sensing before the world waits for it.
        if host:
            bus.declare_token(keys.alive_host_robot(host, robot_id))
        bus.declare_token(keys.alive_robot(robot_id))

    def _on_goal(self, key: str, payload: bytes, reply: bool = False) -> None:
        try:
            goal = Goal.decode(payload)
        except ProtocolError as err:
            self.events.reject(key, err, self.id)
            return
        with self._lock:
            if reply and goal.holder:
                self.incarnation = goal.holder
            if self.goal is None or goal.seq >= self.goal.seq:
                self.goal = goal
                if goal.law:
                    self._plug_in(goal)
                else:
                    self._command = controller(goal)
            if self._waiting_sense is not None and self.incarnation:
                waiting, self._waiting_sense = self._waiting_sense, None
                self._answer(waiting)

    def _plug_in(self, goal: Goal) -> None:
        """Load the goal's plug-in law (once; again only if the goal names another). A law that
        cannot be loaded here leaves the robot up, answering with a zero command, counted."""
        key = (goal.law, goal.law_params, goal.model)
        if self._guard is not None and key == self._law_key:
            self._guard.deadline_s = goal.law_deadline_s or None
            return
        self._law_key = key
        guard = Guard(None, None, goal.law_deadline_s or None, self._law_failed)
        self._guard = guard
        try:
            guard.step = controller(goal)
            guard.state = load_for_goal(goal).initial_state()
        except LawError as err:
            guard.step = None
            guard.answer_detail = err.message
        except Exception as exc:  # initial_state() raised: the law is unusable
            guard.step = None
            guard.answer_detail = f"initial_state() raised {type(exc).__name__}: {exc}"[:300]

    def _law_failed(self, kind: str, detail: str) -> None:
        guard = self._guard
        law = self._law_key[0]
        if kind == "not_loaded" and guard is not None and guard.answer_detail:
            detail = guard.answer_detail
        counts = dict(guard.counts) if guard is not None else {}
        self._announced = (counts, time.monotonic())
        self.events.emit(EventKind.LAW_FAILED, self.id, f"law {law}: {kind}: {detail}; holding the last command",
                         law=law, failure=kind, counts=counts)

    def flush_law_failures(self, every_s: float = 1.0) -> None:
        """Announce the law's failures so far (law_failures) if they grew since the last
        announcement and that was `every_s` ago: a SIGKILLed robot sends no robot_exit, and its
        log then still has its counts to within about a second."""
        with self._lock:
            counts = dict(self._guard.counts) if self._guard is not None else {}
        last, at = self._announced
        now = time.monotonic()
        if counts == last or now - at < every_s:
            return
        self._announced = (counts, now)
        law = self._law_key[0]
        total = sum(counts.values())
        self.events.emit(EventKind.LAW_FAILURES, self.id, f"law {law}: {total} failures so far",
                         law=law, counts=counts)

    def _reject(self, key: str, err: ProtocolError) -> None:
        self.events.reject(key, err, self.id)

    def on_sense(self, key: str, sense: Sense) -> None:
        """One valid sensing message: one command for the same tick, once the goal and slot are held."""
        with self._lock:
            if self.goal is None or not self.incarnation:
                self.senses_without_goal += 1
                self._waiting_sense = sense  # the newest: answered once the goal is here
                return
            self._answer(sense)

    def _answer(self, sense: Sense) -> None:
        """The law's command for `sense`, published (under the lock, goal and slot held)."""
        assert self.goal is not None
        self.events.sim_time_ns = sense.t_ns
        if self._guard is not None and self.goal.law:
            u = self._guard.answer(sense, self.goal)
        else:
            u, self.state = self._command(sense, self.goal, self.state)
        self._cmd_pub.put(Cmd(sense.tick, sense.t_ns, u, self.incarnation).encode())
        self.cmds_published += 1

    def fetch_goal(self, timeout_s: float = 0.5) -> bool:
        """Ask the world for this robot's goal and slot; True once both are held."""
        if not self.incarnation:
            key = self.keys.goal(self.id)
            for reply in self.bus.replies(key, timeout_s, f"nonce={self.nonce}"):
                if reply.ok:
                    self._on_goal(reply.key, reply.payload, reply=True)
                    continue
                try:  # a reply error: the slot is another process's, and this one must go
                    refusal = GoalRefusal.decode(reply.payload)
                except ProtocolError as err:
                    self.events.reject(key, err, self.id)
                    continue
                raise BadInput(refusal.reason[:200])
        return self.goal is not None and bool(self.incarnation)

    def close(self) -> None:
        """Announce this robot's exit: the rejections not yet announced, then what it published and rejected."""
        self.events.flush_rejections()
        failures = dict(self._guard.counts) if self._guard is not None else {}
        extra = {"law_failures": failures} if failures else {}
        self.events.emit(EventKind.ROBOT_EXIT, self.id, f"{self.source} stopping",
                         published={"cmd": self.cmds_published}, rejected=self.events.rejected, **extra)


def honour_kill(bus: Bus, keys: Keys, node: RobotNode, die=None) -> None:
    """Carry out on this process a kill fault that names `node`'s slot: acknowledge it (a FaultAck
    the world logs as fault_carried_out), then SIGKILL itself (`die()` instead, in a test). It
    listens to the world's process-fault announcements only; the hot path's subscriptions are
    untouched."""
    acks = bus.publisher(keys.fault_acks)

    def on_announcement(key: str, payload: bytes) -> None:
        try:
            a = FaultAnnouncement.decode(payload)
        except ProtocolError:
            return
        if a.phase != "start" or a.fault_kind != "kill" or node.id not in a.robots:
            return
        acks.put(FaultAck(a.fault, "kill", "start", node.id, "killed itself", f"zenform robot pid {os.getpid()}",
                          socket.gethostname(), (os.getpid(),)).encode())
        if die is not None:
            die()
            return
        time.sleep(0.2)  # the acknowledgement on its way out
        os.kill(os.getpid(), signal.SIGKILL)

    bus.subscribe(keys.fault_announcements, on_announcement)


def report_process(bus: Bus, keys: Keys, node: RobotNode) -> Callable[[], None]:
    """Answer queries for this process's RobotReport from now on; returns `put()`, which puts it
    (once the world granted the slot: its incarnation is in it)."""
    key, pub = keys.robot_report(node.id), bus.publisher(keys.robot_report(node.id))

    def report() -> bytes:
        return RobotReport(node.id, os.getpid(), socket.gethostname(), node.incarnation,
                           bool(os.environ.get(SUPERVISED_ENV))).encode()

    bus.serve(key, lambda k, params="": [(key, report())])  # its own key, not the asker's wildcard
    return lambda: pub.put(report())


# A session that has just connected does not know its router's queryables yet: its first
# query (for a slot or a goal) may match none and come back at once with no answer. It asks
# again after 20 ms, then after twice as long each time (up to 0.2 s for a goal, 0.5 s for a
# slot), so a robot is ready a few ms after its world, and a robot without one polls slowly.
FIRST_RETRY_S = 0.02


def join(bus: Bus, keys: Keys, nonce: str, stop: threading.Event, on_wait=None) -> int | None:
    """Ask the world for a free slot until one is granted (None if stopped first).

    The world answers a SlotRequest with a SlotGrant, or with a reply error carrying a Refusal
    (all taken); with no world yet there is no answer. Either way the robot asks again, so robots
    may start before their world."""
    told = ""
    request = SlotRequest(nonce).encode()
    retry_s = FIRST_RETRY_S
    while not stop.is_set():
        answers = ask(bus, keys.slots, 1.0, SlotGrant.decode, Refusal.decode, payload=request)
        for got in answers:
            if isinstance(got.ok, SlotGrant):
                return got.ok.slot
            reason = got.err.reason if isinstance(got.err, Refusal) else "?"
            if on_wait and told != reason:
                told = reason
                on_wait(told)
        if not answers:  # (an answer that does not decode counts as none)
            if on_wait and told != "no world":
                told = "no world"
                on_wait("no world answers yet")
        stop.wait(retry_s if not answers else 0.5)
        retry_s = min(0.5, 2 * retry_s)
    return None


def run_robot(bus: Bus, keys: Keys, robot_id: int | None, stop: threading.Event, on_wait=None,
              host: str | None = None, node_class=RobotNode) -> RobotNode | None:
    """Serve until `stop` is set: fetch the goal, keep rejection counts announced.

    With no id (`--join`), first get a free slot from the world. `host`: the host name the
    robot declares, so that host's sensing relay serves it. `node_class(bus, keys, id, nonce,
    host)` makes the node (a ROS 2 controlled one: zenform.ros2.controller)."""
    nonce = secrets.token_hex(8)
    if robot_id is None:
        robot_id = join(bus, keys, nonce, stop, on_wait)
        if robot_id is None:
            return None
        if on_wait:
            on_wait(f"joined as robot {robot_id}")
    node = node_class(bus, keys, robot_id, nonce, host)
    if not os.environ.get(SUPERVISED_ENV):
        honour_kill(bus, keys, node)
    put_report = report_process(bus, keys, node)
    reported = None
    frozen = False
    retry_s = FIRST_RETRY_S
    try:
        while not stop.is_set():
            if not node.fetch_goal():
                stop.wait(retry_s)
                retry_s = min(0.2, 2 * retry_s)
                continue
            retry_s = FIRST_RETRY_S
            if reported != node.incarnation:  # holds the slot (again, after a world took over): said
                reported = node.incarnation
                put_report()
            if not frozen:  # start-up's objects never change again: the collector stops scanning them
                gc.freeze()
                frozen = True
            node.events.flush_rejections()
            node.flush_law_failures()
            stop.wait(0.5)
    finally:
        node.close()
    return node
