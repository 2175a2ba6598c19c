"""Relays that learn their robots: the world's ledger of who senses whom, and a relay over an
in-memory bus, driven tick by tick by a stand-in world that senses with the world's own code.

What is asserted each time: every robot gets each tick's sensing exactly once (from the world
or from one relay), and byte for byte what the world computes, whatever robots join, leave
or move, and however late the world's answers come.
"""

from __future__ import annotations

import dataclasses
import json

import msgpack
import numpy as np
import pytest

from protocol import Keys, ProtocolError, WorldState
from protocol.bus import ErrorReply, MemoryBus
from protocol.control import Refusal, SensingAnswer, SensingRequest
from tests.conftest import SCENARIOS
from world.model.transition import Model, Sensors
from world.node.relay import Relay, SensingLedger
from world.scenario.file import load_scenario

KEYS = Keys("relaytest")


# --- the ledger --------------------------------------------------------------------------------

def ask(ledger: SensingLedger, relay: str, nonce: str, take: tuple = (), give: tuple = ()) -> SensingAnswer:
    """The ledger's answer to a request as it comes off the wire, and as it goes back on it."""
    request = SensingRequest.decode(SensingRequest(relay, nonce, take, give).encode())
    answer = ledger.request(request)
    assert isinstance(answer, SensingAnswer), answer
    assert SensingAnswer.decode(answer.encode()) == answer
    return answer


def test_a_taken_robot_is_the_relays_from_the_first_tick_not_settled():
    ledger = SensingLedger(5)
    assert ask(ledger, "b", "n0000001", take=(0, 1)) == SensingAnswer(0, {0: 0, 1: 0}, {}, {})
    assert ledger.decide(0) == {0, 1}
    assert ledger.decide(1) == {0, 1}
    # Asked again (a lost answer, a confirmation): the same tick; another relay is refused.
    assert ask(ledger, "b", "n0000001", take=(1, 2)).take == {1: 0, 2: 2}
    assert ask(ledger, "c", "n0000002", take=(2, 3)) == SensingAnswer(2, {3: 2}, {}, {2: "relay b senses it"})
    assert ledger.decide(2) == {0, 1, 2, 3}
    assert ask(ledger, "b", "n0000001", give=(1, 4)).give == {1: 3, 4: None}
    assert ask(ledger, "b", "n0000001", give=(1,)).give == {1: 3}  # the same answer again
    assert ledger.decide(3) == {0, 2, 3}
    ledger.relay_gone("c")
    assert ledger.decide(4) == {0, 2}
    # A new process under the name "b" (a restarted relay): the old one's robots go back to the world.
    assert ask(ledger, "b", "n0000003").tick == 5
    assert ledger.decide(5) == set()
    assert ledger.take_changes() == [([0, 1], "b", 0), ([2], "b", 2), ([3], "c", 2), ([1], "", 3), ([3], "", 4),
                                     ([0, 2], "", 5)]
    assert ledger.take_changes() == []


@pytest.mark.parametrize("take, give", [((5,), ()), ((), (7,)), ((0, 0, 0, 0, 0, 0), ())])
def test_a_request_for_robots_the_run_has_not_is_refused_and_changes_nothing(take, give):
    ledger = SensingLedger(5)
    answer = ledger.request(SensingRequest("b", "n0000001", take, give))
    assert isinstance(answer, Refusal) and "below 5" in answer.reason
    assert ledger.decide(0) == set() and ledger.take_changes() == []


@pytest.mark.parametrize("fields, field", [
    ({}, "relay"), ({"relay": "b"}, "nonce"), ({"relay": "b", "nonce": "short"}, "nonce"),
    ({"relay": "a/b", "nonce": "n0000001"}, "relay"), ({"relay": "b", "nonce": "n0000001", "give": ["x"]}, "give[0]"),
    ({"relay": "b", "nonce": "n0000001", "take": [-1]}, "take[0]"),
])
def test_a_malformed_request_never_reaches_the_ledger(fields, field):
    with pytest.raises(ProtocolError) as err:
        SensingRequest.decode(msgpack.packb({"v": 1, **fields}))
    assert err.value.field == field


# --- a relay against a stand-in world -------------------------------------------------------------

class StandInWorld:
    """The world's side of a tick, over a MemoryBus: settle who senses whom, publish the state,
    send the sensing no relay serves. It senses with `Sensors`, as the world process does."""

    def __init__(self, scenario_file: str) -> None:
        self.sc = load_scenario(SCENARIOS / scenario_file, duration_s=0.6)
        self.bus = MemoryBus()
        self.model = Model(self.sc)
        self.state = self.model.initial()
        self.sensors = Sensors(self.sc)
        self.ledger = SensingLedger(self.sc.count)
        self.k = 0
        self.expected: dict[int, list[bytes]] = {i: [] for i in range(self.sc.count)}
        self.got: dict[int, list[bytes]] = {i: [] for i in range(self.sc.count)}
        self.late_ticks = 0  # ticks the world runs while a relay's question is out (its answer comes late)
        self.bus.serve(KEYS.world_scenario, lambda key, params: json.dumps(self.sc.to_dict()).encode())
        self.bus.serve(KEYS.world_sensing, self._on_sensing, with_payload=True)
        self.bus.subscribe(f"{KEYS.ns}/robot/*/sense", self._on_sense)
        self.bus.declare_token(KEYS.alive_world)

    def _on_sensing(self, key: str, params: str, payload: bytes | None) -> bytes | ErrorReply:
        answer = self.ledger.request(SensingRequest.decode(payload or b""))
        for _ in range(self.late_ticks):  # the answer is on its way while the world goes on
            self.tick()
        return ErrorReply(answer.encode()) if isinstance(answer, Refusal) else answer.encode()

    def _on_sense(self, key: str, payload: bytes) -> None:
        rk = KEYS.robot_of(key)
        assert rk is not None
        self.got[rk[0]].append(payload)

    def relay(self, name: str, host: str | None = None, robots: list[int] | None = None) -> Relay:
        relay = Relay(self.bus, KEYS, robots, name, host)
        assert relay.fetch_scenario()
        relay.start()
        relay.announce()
        return relay

    def set_alive(self, i: int, alive: bool) -> None:
        mask = self.state.alive.copy()
        mask[i] = alive
        self.state = dataclasses.replace(self.state, alive=mask)

    def tick(self) -> None:
        if self.k >= self.sc.ticks:
            return
        state, k = self.state, self.k
        self.k += 1
        tick = self.model.observe(state)
        deliveries = self.sensors.payloads(state, tick)
        relayed = set(self.ledger.decide(k))
        self.bus.put(KEYS.world_state, WorldState(k, tick.t_ns, state.pos, tick.vel, state.alive,
                                                  (*tick.target_pos.tolist(), *tick.target_vel.tolist()),
                                                  state.present).encode())
        for i, delivered in enumerate(deliveries):
            self.expected[i] += delivered
            if i not in relayed:
                for payload in delivered:
                    self.bus.put(KEYS.sense(i), payload)
        self.state = self.model.transition(state, tick, np.zeros_like(state.pos))

    def check_exactly_once(self) -> None:
        for i in range(self.sc.count):
            assert self.got[i] == self.expected[i], f"robot {i}: not its sensing exactly once"


@pytest.mark.parametrize("scenario", ["uniform_circle.toml", "lossy_links.toml"])
def test_learned_robots_that_join_leave_and_move_get_their_sensing_exactly_once(scenario):
    world = StandInWorld(scenario)
    b, c = world.relay("b", host="b"), world.relay("c", host="c")
    assert b.stateful == (scenario == "lossy_links.toml")
    bus = world.bus
    for i in (0, 1, 2):
        bus.declare_token(KEYS.alive_host_robot("b", i))
    bus.declare_token(KEYS.alive_host_robot("elsewhere", 3))  # no relay of that name: the world senses it
    assert b.reconcile() and c.reconcile()
    for _ in range(5):
        world.tick()
    assert set(b.owned) == {0, 1, 2} and world.ledger.decide(world.k - 1) == {0, 1, 2}
    # Robot 4 joins on host c; the world's answer comes three ticks late.
    bus.declare_token(KEYS.alive_host_robot("c", 4))
    world.late_ticks = 3
    assert c.reconcile()
    world.late_ticks = 0
    world.tick()
    # Robot 1 leaves host b (its body held, as a lost robot) and comes back on host c.
    bus.drop_token(KEYS.alive_host_robot("b", 1))
    world.set_alive(1, False)
    world.late_ticks = 2
    assert b.reconcile()
    world.tick()
    bus.declare_token(KEYS.alive_host_robot("c", 1))
    world.set_alive(1, True)
    assert c.reconcile()
    world.late_ticks = 0
    for _ in range(5):
        world.tick()
    assert world.ledger.decide(world.k - 1) == {0, 1, 2, 4}
    assert world.ledger.holders[1][0] == "c" and world.ledger.holders[4][0] == "c"
    # Relay c is killed (it sees no more states) and its token goes: the world senses its robots again.
    c.scenario = None
    world.ledger.relay_gone("c")
    for _ in range(3):
        world.tick()
    world.check_exactly_once()
    assert b.published + c.published > 0 and b.dropped_held == c.dropped_held == 0


def test_a_relay_that_loses_the_world_holds_its_robots_until_it_answers_again():
    world = StandInWorld("lossy_links.toml")
    b = world.relay("b", host="b")
    for i in range(world.sc.count):
        world.bus.declare_token(KEYS.alive_host_robot("b", i))
    assert b.reconcile()
    for _ in range(4):
        world.tick()
    world.bus.drop_token(KEYS.alive_world)  # lost sight of the world: the same world answers again
    assert b.pending == set(range(world.sc.count)) and b.owned == {}
    for _ in range(3):
        world.tick()
    assert b.reconcile()
    for _ in range(3):
        world.tick()
    world.check_exactly_once()
    assert b.published == sum(len(v) for v in world.expected.values())  # it sent all of them, late or not


@pytest.mark.parametrize("first", ["a question", "a state"])
def test_a_relay_with_seeded_sensing_that_came_late_serves_no_robot(first):
    world = StandInWorld("lossy_links.toml")
    for _ in range(12):  # past the links' 100 ms delay: there is sensing to lose
        world.tick()
    b = world.relay("b", host="b")
    for i in range(world.sc.count):
        world.bus.declare_token(KEYS.alive_host_robot("b", i))
    if first == "a state":
        world.tick()  # its first state is tick 12: its seeded streams are not the world's
    assert b.reconcile()  # it asks the world which tick it is at before it takes a robot
    for _ in range(10):
        world.tick()
        assert b.reconcile()
    world.check_exactly_once()
    assert b.published == 0 and not b.in_sync and world.ledger.holders == {}


def test_a_relay_without_seeded_sensing_may_start_late():
    world = StandInWorld("uniform_circle.toml")
    for _ in range(3):
        world.tick()
    b = world.relay("b", host="b")
    world.bus.declare_token(KEYS.alive_host_robot("b", 0))
    assert b.reconcile()
    for _ in range(3):
        world.tick()
    assert b.reconcile()  # the gap it saw first: it asks again, and the world confirms
    for _ in range(3):
        world.tick()
    world.check_exactly_once()
    assert b.published == 6


def test_fixed_ids_are_taken_before_the_first_tick_and_kept():
    world = StandInWorld("lossy_links.toml")
    b = world.relay("b", robots=[0, 1, 2])
    assert b.reconcile()
    for _ in range(world.sc.ticks + 1):
        world.tick()
    world.check_exactly_once()
    assert b.published == sum(len(world.expected[i]) for i in (0, 1, 2)) > 0


def test_a_world_that_takes_no_relays_is_believed():
    bus = MemoryBus()
    sc = load_scenario(SCENARIOS / "uniform_circle.toml")
    bus.serve(KEYS.world_scenario, lambda key, params: json.dumps(sc.to_dict()).encode())
    bus.serve(KEYS.world_sensing, lambda key, params: ErrorReply(Refusal("no relays here").encode()))
    b = Relay(bus, KEYS, None, "b", "b")
    assert b.fetch_scenario()
    b.start()
    bus.declare_token(KEYS.alive_host_robot("b", 0))
    assert b.reconcile() and b.world_refuses == "no relays here" and b.pending == set() == b.maybe_held
