"""One process a slot, between `zenform robot --id I` and `zenform robot --join`, with real
processes: a joiner is never handed a slot a process started by id has been granted, and a
process asking by id for a joined robot's slot is refused with one line (the world says so once); started again once that robot is gone, it takes the slot's next
incarnation. Without this, both processes held slot 0: the later one took the slot over, and
the world rejected the other's commands."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from protocol import Keys
from tests.conftest import SCENARIOS, free_port, key_counter, wait_until
from tests.integration.mcaplog import events, read_log

pytestmark = pytest.mark.integration


def _two_robot_scenario(tmp: Path) -> Path:
    text = (SCENARIOS / "uniform_circle.toml").read_text()
    assert "count = 9" in text
    path = tmp / "two.toml"
    path.write_text(text.replace("count = 9", "count = 2", 1))
    return path


def _log(p) -> str:
    p.log_file.flush()
    return Path(p.log_file.name).read_text()


def _holders(log: Path, swarm: str) -> dict[int, list[tuple[str, str | None]]]:
    """Per slot, its robot_ready (incarnation) and robot_lost events, in order."""
    out: dict[int, list[tuple[str, str | None]]] = {}
    for e in events(read_log(log), swarm):
        if e.kind in ("robot_ready", "robot_lost") and e.robot is not None:
            out.setdefault(e.robot, []).append((e.kind, e.data.get("inc")))
    return out


def _swarm(procs, tmp: Path, swarm: str, *world_args: str):
    """A recorder and a world that is its own router; (endpoint args, world, recorder, log)."""
    ep = ["--connect", f"tcp/127.0.0.1:{free_port()}", "--swarm", swarm, "--lease-ms", "1000"]
    log = tmp / "run.mcap"
    world = procs.start("world", str(_two_robot_scenario(tmp)), "--listen", ep[1], *ep[2:], "--wait-recorder",
                        "--summary-json", str(tmp / "summary.json"), *world_args, name="world",
                        stdout=open(tmp / "world.out", "wb"))  # noqa: SIM115 - closed with the process
    recorder = procs.start("record", *ep, "-o", str(log), name="recorder")
    return ep, world, recorder, log


def test_a_process_by_id_is_refused_a_joined_robots_slot_and_takes_it_once_that_robot_is_gone(
        procs, tmp_path, swarm):
    ep, world, recorder, log = _swarm(procs, tmp_path, swarm, "--duration", "3600", "--progress")
    joiner = procs.start("robot", "--join", *ep, name="joiner")
    assert wait_until(lambda: "joined as robot 0" in _log(joiner), 60), _log(joiner)
    fixed = procs.start("robot", "--id", "0", *ep, name="fixed")
    assert fixed.wait(60) == 2
    said = [ln for ln in _log(fixed).splitlines() if ln.strip() and "waiting for a router" not in ln
            and "router answered" not in ln]
    assert said == ["zenform: error: robot 0 is a joined robot's slot (zenform robot --join); "
                    "ask again once it is gone, or start with --join"], said
    told = "zenform world: robot 0 is a joined robot's slot: refused a process asking for it by id (--id 0)"
    assert _log(world).count(told) == 1, _log(world)[-2000:]
    second = procs.start("robot", "--join", *ep, name="second")  # the other slot: the run starts
    assert wait_until(lambda: "joined as robot 1" in _log(second), 60), _log(second)

    def sim_time() -> float:
        lines = [ln for ln in (tmp_path / "world.out").read_text().splitlines() if ln.startswith('{"tick"')]
        return json.loads(lines[-1])["sim_time_s"] if lines else -1.0

    assert wait_until(lambda: sim_time() >= 2.0, 120, interval=0.2), _log(world)[-2000:]
    # Who holds slot 0, as the robots say it (a RobotReport once a process holds the slot). Not sim
    # time: with slot 0 empty, a lockstep world ticks at robot 1's pace, and 4 s of sim time
    # could pass before a new process has even started.
    reports = Keys(swarm).robot_report(0)
    session, sub, counts = key_counter(ep[1], swarm)
    try:
        assert procs.stop(joiner) == 0  # the joined robot goes; the process by id, started again, takes slot 0
        reported = counts[reports]
        again = procs.start("robot", "--id", "0", *ep, name="again")
        assert wait_until(lambda: counts[reports] > reported or again.poll() is not None, 120), _log(again)
        assert again.poll() is None, _log(again)
        held_at = sim_time()
        assert wait_until(lambda: sim_time() >= held_at + 2.0, 120, interval=0.2), _log(world)[-2000:]
    finally:
        sub.undeclare()
        session.close()
    assert procs.stop(world) == 0, _log(world)[-2000:]
    for p in (again, second, recorder):
        assert procs.stop(p) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    holders = _holders(log, swarm)
    print(f"\nslot 0: {holders[0]}; slot 1: {holders[1]}; rejected {summary['rejected_messages']}, "
          f"deadline misses {summary['deadline_misses']}")
    assert holders[0] == [("robot_ready", "0.0"), ("robot_lost", None), ("robot_ready", "0.1")], holders
    assert holders[1] == [("robot_ready", "1.0")], holders
    assert summary["rejected_messages"] == 0, summary  # no process ever published on a slot it did not hold


@pytest.mark.parametrize("trial", range(1))
def test_by_id_and_joiners_started_together_never_share_a_slot(procs, tmp_path, swarm, trial):
    """`robot --id 0` and two `robot --join` at once, for a world of 2: whoever the world
    answers first, each slot has one process (robot_ready once) and no command is rejected.
    One trial of real processes racing; every order they can come in is checked in memory
    (tests/world/test_memory_swarm.py), where three random trials here covered some."""
    ep, world, recorder, log = _swarm(procs, tmp_path, swarm, "--duration", "1")
    robots = [procs.start("robot", *who, *ep, name=f"robot{k}")
              for k, who in enumerate([["--id", "0"], ["--join"], ["--join"]])]
    assert world.wait(180) == 0, _log(world)[-2000:]
    codes = [procs.stop(p) for p in robots]
    assert procs.stop(recorder) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    holders = _holders(log, swarm)
    joined = sorted(int(s.split()[-1]) for p in robots[1:] for s in _log(p).splitlines()
                    if s.startswith("zenform robot: joined as robot"))
    print(f"\ntrial {trial}: joiners took {joined}; by id: exit {codes[0]}; slot 0 {holders[0]}")
    assert holders == {0: [("robot_ready", "0.0")], 1: [("robot_ready", "1.0")]}, holders
    assert summary["rejected_messages"] == 0 and summary["ticks"] == 100, summary
    # the by-id robot holds 0, or it was refused the slot a joiner had claimed first, and said so
    refused = codes[0] == 2
    assert codes[1:] == [0, 0] and codes[0] in (0, 2), codes
    assert joined == ([0, 1] if refused else [1]), (joined, _log(robots[0]))
    assert ("zenform: error: robot 0 is a joined robot's slot" in _log(robots[0])) == refused
