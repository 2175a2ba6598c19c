"""A whole swarm in this process, in milliseconds: the real `WorldNode` and real `RobotNode`s over
`protocol.bus.MemoryBus` (every delivery inline), the world's time a `world.node.clock.SteppedClock`.

For the world's and the robots' bus logic (slots, joins, refusals, losses, fault windows and
announcements) where a real process is not the point: the code that runs is the production code,
only the transport and the clock are in memory. Each robot is a "process" of its own on the bus:
what it declared (subscriptions, liveliness tokens) goes when it dies (`kill`), as a killed
process's would, and a dead robot publishes nothing.

Latency: a robot hears the world's process-fault announcements at the next world state (a tick
later), as over a network; inline, its acknowledgement would reach the world before the world has
begun to wait for it (the world announces, then starts waiting).

Time: in lockstep, with every answer inline, the world never waits, so its clock would stand still;
`MemorySwarm` moves it on by one tick period at each world state (`tick_wall_s`), as a world
ticking in real time would. Realtime mode's own sleeps move it (it then adds nothing).
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

from agents.robot import RobotNode, honour_kill
from protocol import Event, Keys, WorldState, decode_event
from protocol.bus import MemoryBus, Publisher
from world.node.clock import SteppedClock
from world.node.process import WorldNode
from world.scenario.specs import Scenario


class _ProcessBus:
    """One in-process "process" on a shared MemoryBus: what it declares is withdrawn when it dies."""

    def __init__(self, bus: MemoryBus, holders: Counter[str]) -> None:
        self.bus = bus
        self.holders = holders  # how many live processes hold each token (shared by the swarm)
        self.declared: list[tuple[str, object]] = []
        self.tokens: list[str] = []
        self.dead = False
        self.deferred_keys: set[str] = set()
        self.deferred: list[Callable[[], None]] = []

    def publisher(self, key: str) -> Publisher:
        return _ProcessPublisher(self, key)

    def subscribe(self, key_expr: str, callback, *, inline: bool = False) -> object:
        if key_expr in self.deferred_keys:  # heard at the next world state (see MemorySwarm)
            def later(key: str, payload: bytes, callback=callback) -> None:
                self.deferred.append(lambda: callback(key, payload))
            callback = later
        handle = self.bus.subscribe(key_expr, callback)
        self.declared.append((key_expr, handle))
        return handle

    def subscribe_typed(self, key_expr: str, decode, on_message, on_reject, *, capacity=None, inline=False) -> object:
        handle = self.bus.subscribe_typed(key_expr, decode, on_message, on_reject)
        self.declared.append((key_expr, handle))
        return handle

    def declare_token(self, key: str) -> object:
        self.tokens.append(key)
        self.holders[key] += 1
        return self.bus.declare_token(key)

    def query(self, key: str, timeout_s: float, params: str = "", payload: bytes | None = None):
        return [] if self.dead else self.bus.query(key, timeout_s, params, payload)

    def replies(self, key: str, timeout_s: float, params: str = "", payload: bytes | None = None):
        return [] if self.dead else self.bus.replies(key, timeout_s, params, payload)

    def hang(self) -> None:
        """As a hung process: it hears and says nothing, and its tokens stay."""
        self.dead = True
        self.deferred.clear()
        self.bus.subs[:] = [s for s in self.bus.subs if not any(s[1] is h for _e, h in self.declared)]

    def die(self) -> None:
        """As a SIGKILLed process: its subscriptions go, then its tokens (the world sees it lost)."""
        if self.dead and not self.tokens:
            return
        self.hang()
        tokens, self.tokens = self.tokens, []
        for key in tokens:  # a key stays alive while another process holds it (as in Zenoh)
            self.holders[key] -= 1
            if self.holders[key] == 0:
                self.bus.drop_token(key)


class _ProcessPublisher:
    def __init__(self, owner: _ProcessBus, key: str) -> None:
        self.owner, self.key = owner, key

    def put(self, payload: bytes) -> None:
        if not self.owner.dead:
            self.owner.bus.put(self.key, payload)

    @property
    def matching(self) -> bool:
        return True


class MemorySwarm:
    """A world (not started: `run`) and the robots a test starts, on one MemoryBus."""

    def __init__(self, scenario: Scenario, *, swarm: str = "mem", tick_wall_s: float | None = None,
                 **world_kwargs: Any) -> None:
        self.bus = MemoryBus()
        self.keys = Keys(swarm)
        self.clock = SteppedClock()
        self.sc = scenario
        self.robots: dict[str, tuple[RobotNode, _ProcessBus]] = {}  # by nonce
        self._holders: Counter[str] = Counter()
        self._at: dict[int, list[Callable[[], None]]] = {}
        self.ticks_seen: list[int] = []
        self.world = WorldNode(self.bus, self.keys, scenario, clock=self.clock, **world_kwargs)
        step = (scenario.dt_s if scenario.mode == "lockstep" else 0.0) if tick_wall_s is None else tick_wall_s
        self.bus.subscribe(self.keys.world_state, lambda key, payload: self._on_state(payload, step))

    def _on_state(self, payload: bytes, step: float) -> None:
        k = WorldState.decode(payload).tick
        self.ticks_seen.append(k)
        self.clock.advance(step)
        for _node, pbus in list(self.robots.values()):
            waiting, pbus.deferred = pbus.deferred, []
            for deliver in waiting:
                deliver()
        for action in self._at.pop(k, []):
            action()

    def at_tick(self, k: int, action: Callable[[], None]) -> None:
        """Run `action()` when the world publishes tick k's state (before that tick's sensing)."""
        self._at.setdefault(k, []).append(action)

    def robot(self, rid: int | None = None, *, nonce: str | None = None, fetch: bool = True,
              honours_kill: bool = True) -> RobotNode:
        """A robot process: by id, or (`rid` None) as `zenform robot --join` does, claiming the lowest
        free slot first (AssertionError if the world grants none). With `fetch`, it asks for its
        goal and slot (BadInput if refused, as the real robot exits 2 on it). `honours_kill`: an
        unsupervised robot, which carries out a kill fault that names it on itself."""
        import secrets

        from protocol.bus import ask
        from protocol.control import Refusal, SlotGrant, SlotRequest

        nonce = nonce or secrets.token_hex(8)
        pbus = _ProcessBus(self.bus, self._holders)
        pbus.deferred_keys.add(self.keys.fault_announcements)
        if rid is None:
            answers = ask(pbus, self.keys.slots, 1.0, SlotGrant.decode, Refusal.decode,  # type: ignore[arg-type]
                          payload=SlotRequest(nonce).encode())
            assert answers and isinstance(answers[0].ok, SlotGrant), answers
            rid = answers[0].ok.slot
        node = RobotNode(pbus, self.keys, rid, nonce)  # type: ignore[arg-type]
        self.robots[nonce] = (node, pbus)
        if honours_kill:
            honour_kill(pbus, self.keys, node, die=pbus.die)  # type: ignore[arg-type]
        if fetch:
            try:
                node.fetch_goal()
            except Exception:
                pbus.die()
                raise
        return node

    def kill(self, node: RobotNode) -> None:
        """SIGKILL the robot's "process": its token goes, it hears and says nothing more."""
        self._process(node).die()

    def hang(self, node: RobotNode) -> None:
        """SIGSTOP it for good: it hears and says nothing more, and its token stays."""
        self._process(node).hang()

    def _process(self, node: RobotNode) -> _ProcessBus:
        (pbus,) = [p for n, p in self.robots.values() if n is node]
        return pbus

    def alive(self, node: RobotNode) -> bool:
        return any(n is node and not pbus.dead for n, pbus in self.robots.values())

    def record(self, path) -> None:
        """Record the swarm's keys to the MCAP file `path` with the real recorder (`run` closes it)."""
        from zenform.logs.recorder import Recorder

        self._recorder = Recorder(self.bus, self.keys, path)

    def run(self, stop: threading.Event | None = None) -> dict:
        """The world's whole run (waiting for its robots first); its summary. The robots still alive
        then stop as processes do (robot_exit), and the recorder, if any, closes."""
        summary = self.world.run(stop or threading.Event())
        for node, pbus in self.robots.values():
            if node is not None and not pbus.dead:
                node.close()
        recorder = getattr(self, "_recorder", None)
        if recorder is not None:
            recorder.close()
            assert recorder.error is None, recorder.error
        assert self.bus.errors == [], self.bus.errors
        return summary

    def events(self, *kinds: str) -> list[Event]:
        """Every event on the bus so far, in order (of `kinds` only, if given)."""
        evs = [decode_event(p) for k, p in self.bus.log if k == self.keys.events]
        return [e for e in evs if not kinds or e.kind in kinds]


class MemoryRobots:
    """`zenform.host.faults.RobotProcesses` over a MemorySwarm: the robots of `slots` are this
    supervisor's; a kill is its "process" dying, a restart a fresh RobotNode for the slot (a new
    nonce: the slot's next incarnation). Freezes and babblers are not modelled (real processes)."""

    def __init__(self, swarm: MemorySwarm, slots: set[int]) -> None:
        self.swarm, self.slots = swarm, slots

    def owns(self, rid: int) -> bool:
        return rid in self.slots

    def find(self, rid: int) -> list[RobotNode]:
        return [n for n, p in self.swarm.robots.values() if n is not None and n.id == rid and not p.dead]

    def kill(self, process: RobotNode) -> None:
        self.swarm.kill(process)

    def signal(self, process: RobotNode, sig: int) -> None:
        raise AssertionError(f"signal {sig} is not modelled in memory: test it on real processes")

    def start_robot(self, rid: int) -> None:
        self.swarm.robot(rid, honours_kill=False)

    def start_babbler(self, rid: int) -> None:
        raise AssertionError("babblers are not modelled in memory: test them on real processes")

    def stop_babbler(self, rid: int) -> None:
        raise AssertionError("babblers are not modelled in memory: test them on real processes")


def supervise(swarm: MemorySwarm, slots: set[int], source: str = "supervisor") -> Any:
    """A supervisor "process" for `slots` (as `zenform run` or `zenform robots` is): it hears the
    world's process-fault announcements (`<ns>/world/announcements`) a tick later and carries out its
    share with the real `ProcessFaults`, acknowledging each robot's with a FaultAck (which the world
    logs as a `fault_carried_out` event). Returns the ProcessFaults."""
    from protocol.control import FaultAck, FaultAnnouncement
    from zenform.host.faults import ProcessFaults

    pbus = _ProcessBus(swarm.bus, swarm._holders)
    pbus.deferred_keys.add(swarm.keys.fault_announcements)
    swarm.robots[f"{source}-{len(swarm.robots)}"] = (None, pbus)  # type: ignore[assignment] - flushed each tick
    acks = pbus.publisher(swarm.keys.fault_acks)

    def report(a, rid: int, action: str, pids: list[int]) -> None:
        acks.put(FaultAck(a.fault, a.fault_kind, a.phase, rid, action, source, "memory", tuple(pids)).encode())

    faults = ProcessFaults(MemoryRobots(swarm, slots), report)

    def on_announcement(key: str, payload: bytes) -> None:
        faults.carry_out(FaultAnnouncement.decode(payload))

    pbus.subscribe(swarm.keys.fault_announcements, on_announcement)
    return faults
