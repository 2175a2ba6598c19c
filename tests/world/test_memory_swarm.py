"""The world's and robots' control logic as a whole swarm, in milliseconds (tests/memswarm.py: the
real WorldNode and RobotNodes over the in-memory bus, the world on a stepped clock): slots, joins,
refusals, losses, fault windows and their announcements. Real processes test what processes are
for (tests/integration: the launcher, signals, the network, exit codes of the console script)."""

from __future__ import annotations

import dataclasses
import itertools

import pytest

from protocol.control import FaultAnnouncement
from protocol.errors import BadInput
from tests.conftest import SCENARIOS
from tests.memswarm import MemorySwarm
from world import load_scenario, reference_run
from world.node.clock import REAL_CLOCK, SteppedClock
from world.node.process import END_PAUSE_S, UNHANDLED_AFTER_S, WorldNode
from world.scenario.faultplan import Fault

REFUSED = ("robot 0 is a joined robot's slot (zenform robot --join); ask again once it is gone, "
           "or start with --join")


def _scenario(robots: int = 2, seconds: float = 1.0, **changes):
    sc = load_scenario(SCENARIOS / "uniform_circle.toml", robots=robots, duration_s=seconds)
    return dataclasses.replace(sc, **changes)


def _holders(swarm: MemorySwarm) -> dict[int, list[tuple[str, str | None]]]:
    out: dict[int, list[tuple[str, str | None]]] = {}
    for e in swarm.events("robot_ready", "robot_lost"):
        if e.robot is not None:
            out.setdefault(e.robot, []).append((e.kind, e.data.get("inc")))
    return out


def test_the_clock_defaults_to_the_real_one_and_a_stepped_one_never_sleeps():
    from protocol import Keys
    from protocol.bus import MemoryBus

    assert WorldNode(MemoryBus(), Keys("c"), _scenario()).clock is REAL_CLOCK
    clock = SteppedClock(5.0)
    clock.sleep(2.5)
    clock.sleep(-1.0)
    assert clock.monotonic() == 7.5 and clock.slept == 2.5
    import threading

    ev = threading.Event()
    assert clock.wait(ev, 1.0) is False and clock.monotonic() == 8.5
    ev.set()
    assert clock.wait(ev, 1.0) is True and clock.monotonic() == 8.5
    with pytest.raises(ValueError):
        clock.advance(-1.0)


def test_a_memory_swarm_computes_what_reference_run_computes():
    """The world loop over the in-memory bus (goals queried, senses and commands as messages) is
    the same arithmetic as the one-process reference: the summary's metrics are equal."""
    sc = _scenario(robots=5, seconds=2.0)
    swarm = MemorySwarm(sc)
    robots = [swarm.robot(i) for i in range(5)]
    summary = swarm.run()
    reference, _ = reference_run(sc)
    for key, value in reference.items():
        assert summary[key] == value, key
    assert summary["ticks"] == 200 and summary["deadline_misses"] == 0 and summary["rejected_messages"] == 0
    assert all(r.cmds_published == 200 for r in robots)
    assert swarm.world.clock.slept == 0.0  # no rejection, no fault awaited: the run ends at its last tick


def test_once_a_robot_rejected_something_the_world_waits_out_its_held_back_rejections():
    """A robot announces what its event budget held back within 0.5 s: once any robot announced a
    rejection, the world waits END_PAUSE_S after its last tick (on the stepped clock) and counts it."""
    sc = _scenario(robots=2, seconds=0.5)
    swarm = MemorySwarm(sc)
    swarm.robot(0)
    swarm.robot(1)
    swarm.at_tick(20, lambda: swarm.bus.put(swarm.keys.sense(1), b"not a sense"))
    summary = swarm.run()
    assert summary["rejected_messages"] == 1, summary
    assert swarm.world.clock.slept == pytest.approx(END_PAUSE_S)


def test_a_process_by_id_is_refused_a_joined_robots_slot_and_takes_it_once_that_robot_is_gone(capsys):
    """Moved from tests/integration/test_slots.py (the exit code 2 and the line of the real robot
    process stay there): the refusal, the world saying so once, the slot's next incarnation."""
    swarm = MemorySwarm(_scenario(seconds=6.0))
    joiner = swarm.robot()  # --join: the lowest free slot
    assert joiner.id == 0
    with pytest.raises(BadInput) as refused:
        swarm.robot(0)
    assert str(refused.value) == REFUSED
    with pytest.raises(BadInput):
        swarm.robot(0, nonce="samenonce1")  # the world says so once per process
    told = "zenform world: robot 0 is a joined robot's slot: refused a process asking for it by id (--id 0)"
    assert capsys.readouterr().err.count(told) == 2  # two processes, each told once
    second = swarm.robot()
    assert second.id == 1
    again: list = []
    swarm.at_tick(200, lambda: swarm.kill(joiner))  # the joined robot goes at 2 s ...
    swarm.at_tick(210, lambda: again.append(swarm.robot(0)))  # ... and a process by id takes slot 0
    summary = swarm.run()
    assert summary["ticks"] == 600 and summary["rejected_messages"] == 0, summary
    assert _holders(swarm) == {0: [("robot_ready", "0.0"), ("robot_lost", None), ("robot_ready", "0.1")],
                               1: [("robot_ready", "1.0")]}
    assert again[0].cmds_published > 300 and again[0].incarnation == "0.1"


@pytest.mark.parametrize("order", list(itertools.permutations(["id", "join-a", "join-b"])))
def test_by_id_and_joiners_never_share_a_slot_in_any_order(order):
    """Moved from test_slots.py's three random trials: every order of `robot --id 0` and two
    `robot --join` asking a world of 2 (claim and goal query interleaved as each comes): one
    process a slot, none rejected; the by-id robot is refused exactly when a joiner claimed 0 first."""
    swarm = MemorySwarm(_scenario(seconds=1.0))
    nodes, refused = {}, False
    for who in order:
        if who == "id":
            try:
                nodes[who] = swarm.robot(0)
            except BadInput as err:
                refused = True
                assert str(err) == REFUSED
        else:
            try:
                nodes[who] = swarm.robot()
            except AssertionError:  # all slots taken: the real joiner keeps asking, and waits
                pass
    summary = swarm.run()
    assert _holders(swarm) == {0: [("robot_ready", "0.0")], 1: [("robot_ready", "1.0")]}
    assert summary["rejected_messages"] == 0 and summary["ticks"] == 100, summary
    joined = sorted(n.id for w, n in nodes.items() if w != "id")
    assert refused == (order.index("id") > 0)  # a joiner asked first: it claimed slot 0
    assert joined == ([0, 1] if refused else [1])


@pytest.mark.parametrize("policy", ["remove", "hold"])
def test_an_unsupervised_robot_carries_out_its_kill_and_the_world_sees_it_lost(policy):
    """The kill fault's one announcement, the robot's acknowledgement (logged by the world as
    fault_carried_out), its token gone: lost at the kill's tick, the policy's goals re-sent, nothing
    unhandled; the run goes on to the end."""
    sc = _scenario(robots=5, seconds=3.0, faults=(Fault("kill", robots=(3,), start_s=1.0),))
    sc = dataclasses.replace(sc, robots=dataclasses.replace(sc.robots, lost_policy=policy))
    swarm = MemorySwarm(sc)
    announced: list[bytes] = []
    swarm.bus.subscribe(swarm.keys.fault_announcements, lambda k, p: announced.append(p))
    robots = [swarm.robot(i) for i in range(5)]
    summary = swarm.run()
    assert not swarm.alive(robots[3]) and all(swarm.alive(r) for i, r in enumerate(robots) if i != 3)
    start = swarm.events("fault_start")
    assert [(e.data["fault_kind"], e.data["robots"], e.t_ns) for e in start] == [("kill", [3], 1_000_000_000)]
    done = swarm.events("fault_carried_out")
    assert [(e.robot, e.data["action"], e.source, e.data["by"].split(" pid")[0]) for e in done] == [
        (3, "killed itself", "world", "zenform robot")]
    lost = swarm.events("robot_lost")
    assert [(e.robot, e.t_ns) for e in lost] == [(3, 1_010_000_000)]  # heard a tick later
    assert swarm.events("fault_unhandled") == []
    assert [FaultAnnouncement.decode(p) for p in announced] == [
        FaultAnnouncement(1_000_000_000, 0, "kill", "start", (3,), "kill() on robots 3 from 1 s")] or \
        [(a.fault, a.fault_kind, a.phase, a.robots) for a in map(FaultAnnouncement.decode, announced)] == [
            (0, "kill", "start", (3,))]
    assert swarm.bus.query(swarm.keys.fault_announcements, 1.0) == []  # acknowledged: no history left
    assert summary["ticks"] == 300 and summary["robots_lost"] == 1 and summary["rejected_messages"] == 0
    changed = swarm.events("goals_changed")
    assert [sorted(e.data["robots"]) for e in changed] == ([[2, 4]] if policy == "remove" else [])
    assert robots[3].cmds_published == 100  # ticks 0-99: it died as tick 100 began
    assert robots[2].cmds_published == 300


def test_a_process_fault_nobody_carries_out_is_announced_unhandled_after_its_wait():
    """A freeze with no supervisor (robots carry out only their own kill): `fault_unhandled` once
    UNHANDLED_AFTER_S of the world's clock has passed, naming the robots; the window's end too."""
    sc = _scenario(robots=3, seconds=6.0, faults=(Fault("freeze", robots=(1, 2), start_s=1.0, end_s=1.5),))
    swarm = MemorySwarm(sc)
    for i in range(3):
        swarm.robot(i)
    swarm.run()
    unhandled = swarm.events("fault_unhandled")
    assert [(e.data["phase"], e.data["robots"]) for e in unhandled] == [("start", [1, 2]), ("end", [1, 2])]
    first = unhandled[0]
    assert first.t_ns == pytest.approx((1.0 + UNHANDLED_AFTER_S) * 1e9, abs=2e7)  # one tick a period of wall time
    assert first.detail == "freeze start: nobody carried it out for robots 1, 2"
    assert swarm.events("robot_lost") == []  # nobody froze them


def test_a_fault_carried_out_for_some_robots_is_unhandled_for_the_others_only():
    sc = _scenario(robots=3, seconds=5.0, faults=(Fault("kill", robots=(0, 2), start_s=0.5),))
    swarm = MemorySwarm(sc)
    swarm.robot(0)
    swarm.robot(1)
    swarm.robot(2, honours_kill=False)  # a supervised robot whose supervisor is not there
    summary = swarm.run()
    assert [e.robot for e in swarm.events("fault_carried_out")] == [0]
    assert [e.data["robots"] for e in swarm.events("fault_unhandled")] == [[2]]
    assert summary["robots_lost"] == 1


def test_a_robot_lost_mid_tick_is_abandoned_not_waited_for():
    """A robot that dies while the world waits for its answer: the tick is abandoned for it, its
    slot lost, the rest go on; later ticks do not wait for it (no deadline misses)."""
    sc = _scenario(robots=3, seconds=2.0)
    swarm = MemorySwarm(sc)
    robots = [swarm.robot(i) for i in range(3)]
    swarm.at_tick(50, lambda: swarm.kill(robots[1]))  # after the state, before tick 50's sense
    summary = swarm.run()
    assert [(e.robot, e.t_ns) for e in swarm.events("robot_lost")] == [(1, 510_000_000)]
    assert [(e.data["tick"], e.data["robots"]) for e in swarm.events("tick_abandoned")] == [(50, [1])]
    assert summary["deadline_misses"] == 0 and summary["robots_lost"] == 1, summary
    assert swarm.clock.slept == 0.0  # the world never waited out a deadline for it, nor the end
    assert robots[1].cmds_published == 50 and robots[0].cmds_published == 200


def test_a_robot_that_answers_nothing_misses_each_deadline_on_the_worlds_clock():
    """A mute robot (a goal, no answers): each tick waits the scenario's deadline on the world's
    clock, then goes on with its last command; the streak grows in the log."""
    sc = _scenario(robots=2, seconds=0.5)
    swarm = MemorySwarm(sc)
    swarm.robot(0)
    mute = swarm.robot(1)
    swarm.hang(mute)  # its goal and slot taken; from here it answers nothing, yet its token stays
    summary = swarm.run()
    assert summary["deadline_misses"] == 50, summary
    misses = swarm.events("deadline_miss")
    assert [e.data["streaks"] for e in misses[:3]] == [[1], [2], [3]]
    waited = swarm.clock.slept  # no rejection, no fault awaited: no pause after the last tick
    assert waited == pytest.approx(50 * sc.deadline_ms / 1000.0, rel=1e-6)


def test_a_world_started_with_fewer_robots_takes_a_joiner_later_as_a_restart():
    sc = _scenario(robots=3, seconds=2.0)
    swarm = MemorySwarm(sc, start_after_robots=2)
    swarm.robot(0)
    swarm.robot(1)
    late: list = []
    swarm.at_tick(100, lambda: late.append(swarm.robot()))
    summary = swarm.run()
    # tick 100's sensing was settled before its state left: the joiner answers from tick 101
    assert late[0].id == 2 and late[0].cmds_published == 99
    assert [e.robot for e in swarm.events("robot_alive")] == [2]
    assert summary["ticks"] == 200 and summary["rejected_messages"] == 0


def test_a_supervisor_carries_out_kill_and_restart_and_the_slot_takes_its_next_incarnation():
    """The real ProcessFaults (as `zenform run` and `zenform robots` use it) over the memory swarm:
    the kill and the restart each carried out once and reported; the world logs the loss and the
    return, and the new process holds the slot's next incarnation."""
    from tests.memswarm import supervise

    sc = _scenario(robots=4, seconds=3.0, faults=(Fault("kill", robots=(3,), start_s=0.5),
                                                  Fault("restart", robots=(3,), start_s=1.5)))
    swarm = MemorySwarm(sc)
    for i in range(4):
        swarm.robot(i, honours_kill=False)
    supervise(swarm, {0, 1, 2, 3}, source="run")
    summary = swarm.run()
    done = [(e.robot, e.data["fault_kind"], e.data["action"], e.data["by"]) for e in swarm.events("fault_carried_out")]
    assert done == [(3, "kill", "SIGKILL", "run"), (3, "restart", "started (no live process)", "run")]
    assert swarm.events("fault_unhandled") == []
    assert _holders(swarm)[3] == [("robot_ready", "3.0"), ("robot_lost", None), ("robot_ready", "3.1")]
    assert [(e.robot, e.t_ns) for e in swarm.events("robot_lost")] == [(3, 510_000_000)]
    assert [(e.robot, e.t_ns) for e in swarm.events("robot_alive")] == [(3, 1_510_000_000)]
    assert summary["robots_lost"] == 1 and summary["ticks"] == 300 and summary["rejected_messages"] == 0


@pytest.mark.slow
def test_a_killed_robot_held_in_place_is_restarted_and_the_swarm_reconverges(tmp_path):
    """Moved from tests/integration/test_faults.py's lost_policy = "hold" case (the "remove" case
    stays there, with `zenform run` carrying out the faults): kill_and_restart.toml, its first 20 s
    (the kill at 3 s, the return at 6 s, then 14 s to reconverge), the faults carried out by the
    real ProcessFaults; its log, by the real recorder, resims exactly."""
    from tests.memswarm import supervise
    from zenform.logs.reader import load_run
    from zenform.logs.resim import resimulate

    sc = load_scenario(SCENARIOS / "kill_and_restart.toml", duration_s=20.0)
    sc = dataclasses.replace(sc, robots=dataclasses.replace(sc.robots, lost_policy="hold"))
    swarm = MemorySwarm(sc)
    log = tmp_path / "run.mcap"
    swarm.record(log)
    for i in range(sc.count):
        swarm.robot(i, honours_kill=False)
    supervise(swarm, set(range(sc.count)), source="run")
    s = swarm.run()
    lost, back = swarm.events("robot_lost"), swarm.events("robot_alive")
    assert [e.robot for e in lost] == [3] and [e.robot for e in back] == [3]
    assert 0 <= lost[0].t_ns * 1e-9 - 3.0 <= 0.5  # the loss is logged within 0.5 s of the kill
    assert 6.0 <= back[0].t_ns * 1e-9 <= 6.5
    assert s["ticks"] == 2000 and s["robots_lost"] == 1
    assert s["safety_violations"] == 0 and s["order_violations"] == 0  # no collision
    assert s["radial_error_max_m"] <= 0.1 and s["spacing_error_max_rad"] <= 0.1, s
    assert swarm.events("goals_changed") == []  # held: nobody's neighbours changed
    ready = [e for e in swarm.events("robot_ready") if e.robot == 3]
    assert [e.data["inc"] for e in ready] == ["3.0", "3.1"]  # a new process took the slot
    assert resimulate(load_run(log, cmds=True)).identical


class _ClaimLater(SteppedClock):
    """The world's clock, with `late()` called once when its time passes `at_s`: a relay that
    hears of its host's robots after the world has begun waiting for the first tick."""

    def __init__(self, at_s: float, late) -> None:
        super().__init__()
        self.at_s, self.late = at_s, late

    def sleep(self, seconds: float) -> None:
        super().sleep(seconds)
        if self.late is not None and self.now >= self.at_s:
            late, self.late = self.late, None
            late()


@pytest.mark.parametrize("claims", [True, False], ids=["claimed-late", "never-claimed"])
def test_a_world_waiting_for_relays_holds_the_first_tick_for_their_first_claims(capsys, claims):
    """A relay up under its host's name (its token seen) that has not yet claimed that host's ready
    robots: the first tick waits for its claim, so the world senses none of them (CI once saw the
    world send tick 0's sensing when the claim came just after it). A claim that never comes
    holds the tick RELAY_CLAIM_WAIT_S at most; the world then senses them itself."""
    from world.node.process import RELAY_CLAIM_WAIT_S
    from world.node.relay import Relay

    sc = _scenario(robots=2, seconds=0.2)
    swarm = MemorySwarm(sc, relays=1)
    relay = Relay(swarm.bus, swarm.keys, None, "hs", host="hs")
    assert relay.fetch_scenario()
    relay.start()
    relay.announce()  # up, but with no robot of its host heard of yet: nothing to claim
    assert relay.reconcile() and relay.robots == []
    for rid in (0, 1):
        swarm.robot(rid)
        swarm.bus.declare_token(swarm.keys.alive_host_robot("hs", rid))
    clock = _ClaimLater(1.0, relay.reconcile if claims else None)
    swarm.world.clock = swarm.clock = clock
    swarm.run()
    sent = swarm.events("run_end")[0].data["published"]["sense"]
    handovers = swarm.events("sensing_handover")
    if claims:
        assert 1.0 <= clock.now and clock.slept < RELAY_CLAIM_WAIT_S
        assert relay.robots == [0, 1] and [e.data["tick"] for e in handovers] == [0]
        assert sent == 0 and relay.published == 2 * sc.ticks
        assert "warning" not in capsys.readouterr().err
    else:
        assert clock.slept >= RELAY_CLAIM_WAIT_S and not handovers
        assert sent == 2 * sc.ticks and relay.published == 0
        assert "robots [0, 1] are on hosts whose relay has not claimed them" in capsys.readouterr().err
