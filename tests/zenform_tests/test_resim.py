"""resim on a synthetic log: with commands_applied events it applies exactly the commands they
name (not an answer the world ignored, nor a stale process's); without them it infers as before."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from protocol import Cmd, Event, EventKind, Keys, WorldState
from tests.conftest import SCENARIOS
from world.model.sim import WorldSim
from world.scenario.file import load_scenario
from zenform.logs.reader import load_run
from zenform.logs.recorder import McapLog
from zenform.logs.resim import resimulate

KEYS = Keys("resim")
ROBOTS = 3
TICKS = 10
DECOY = (-30.0, 30.0)  # far from any applied command: applying it shows in the positions


def _write_log(path: Path, *, with_applied: bool) -> None:
    """A lockstep run of 3 robots over 10 ticks, driven by known commands, as a world would log it.

    Robot 1's answer to tick 3 arrived but was not applied (and no other event says so); robot 2's
    slot passes to a new process "2.1" at tick 5, and the old process "2.0" still answers tick 6
    first; a babbler answers for robot 0 at tick 2."""
    sc = load_scenario(SCENARIOS / "uniform_circle.toml", robots=ROBOTS, duration_s=TICKS / 100)
    assert sc.mode == "lockstep" and sc.ticks == TICKS
    sim = WorldSim(sc)
    log = McapLog(path, {"swarm": KEYS.swarm})
    clock = iter(range(1_000_000_000, 2_000_000_000, 1000))

    def event(kind: str, t_ns: int, robot: int | None = None, **data) -> None:
        log.write(KEYS.events, Event(t_ns, kind, "world", robot, "", data).encode(), next(clock))

    def cmd(rid: int, k: int, t_ns: int, u: tuple[float, float], inc: str) -> None:
        log.write(KEYS.cmd(rid), Cmd(k, t_ns, u, inc).encode(), next(clock))

    event("run_start", 0, scenario_json=json.dumps(sc.to_dict(), sort_keys=True))
    for rid in range(ROBOTS):
        event("robot_ready", 0, rid, inc=f"{rid}.0")
    rng = np.random.default_rng(3)
    for k in range(TICKS + 1):
        tick = sim.observe(k)
        if k == 5:
            event("robot_ready", tick.t_ns, 2, inc="2.1")
        log.write(KEYS.world_state, WorldState(k, tick.t_ns, sim.pos.copy(), tick.vel, sim.alive,
                                               (*tick.target_pos.tolist(), *tick.target_vel.tolist()),
                                               sim.present).encode(), next(clock))
        if k == TICKS:
            break
        applied = {}
        for rid in range(ROBOTS):
            u = tuple(rng.normal(size=2).tolist())
            if k == 2 and rid == 0:
                cmd(0, k, tick.t_ns, DECOY, "babbler-1")
            if k == 6 and rid == 2:
                cmd(2, k, tick.t_ns, DECOY, "2.0")  # the stale process, first
            if k == 3 and rid == 1:
                cmd(1, k, tick.t_ns, DECOY, "1.0")  # arrived, not applied: robot 1 keeps its command
                continue
            cmd(rid, k, tick.t_ns, u, "2.1" if rid == 2 and k >= 5 else f"{rid}.0")
            applied[rid] = u
        if with_applied:
            event("commands_applied", tick.t_ns, tick=k, robots=sorted(applied))
        sim.apply_commands(tick, applied)
        sim.advance(tick)
    log.close()


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("resim")
    out = {}
    for name, with_applied in (("applied", True), ("inferred", False)):
        out[name] = tmp / f"{name}.mcap"
        _write_log(out[name], with_applied=with_applied)
    return out


def test_commands_applied_events_are_taken_at_their_word(logs):
    run = load_run(logs["applied"], cmds=True)
    assert len(run.events_of(EventKind.COMMANDS_APPLIED)) == TICKS
    res = resimulate(run)
    assert res.applied_from == "commands_applied"
    assert res.identical and res.max_pos_diff_m == 0 and res.ticks == TICKS


def test_without_them_resim_infers_and_is_fooled_by_what_no_event_explains(logs):
    res = resimulate(load_run(logs["inferred"], cmds=True))
    assert res.applied_from == "inferred"
    assert not res.identical and res.first_diff_tick == 4  # robot 1's ignored answer to tick 3, applied
