"""Point runs did not change with robot models (issue 18), nor beyond rounding since.

tests/data/point_before_models_81ade67.mcap is a lockstep log recorded with main at 81ade67,
before robot models, from point_before_models.toml (4 robots, a circling target, omega0,
dob, a speed limit, sinusoid and vortex disturbances, sensing noise). Its time-only
disturbance was then a BLAS matrix-vector product, whose rounding depends on the OpenBLAS
kernel; today's world sums it elementwise in a fixed order (issue 23), so that log is
reproduced within rounding, tick by tick, and today's law still answers its senses with
its commands bit for bit. tests/data/point_63b980a.mcap, the same scenario recorded with
today's world, is reproduced byte for byte by today's world, sensing, law and encoders.
See tests/data/README.md for how each file was made."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from agents.law import initial_state
from agents.models import controller
from protocol import Cmd, Goal, Sense
from world.model.sim import WorldSim
from zenform.logs.reader import load_run, read_messages
from zenform.logs.resim import ROUNDING_ULPS, logged_commands, resimulate

DATA = Path(__file__).resolve().parents[1] / "data"
BEFORE_MODELS = DATA / "point_before_models_81ade67.mcap"
LOG = DATA / "point_63b980a.mcap"


def _logged(kind: str, log: Path = LOG) -> dict[tuple[int, int], bytes]:
    """(robot, tick) -> the bytes logged on robot/<id>/<kind> (the first one of each)."""
    out: dict[tuple[int, int], bytes] = {}
    for m in read_messages(log):
        parts = m.topic.split("/")
        if len(parts) == 5 and parts[2] == "robot" and parts[4] == kind:
            tick = Sense.decode(m.data).tick if kind == "sense" else Cmd.decode(m.data).tick
            out.setdefault((int(parts[3]), tick), m.data)
    return out


def test_a_point_log_from_before_robot_models_resims_within_rounding():
    result = resimulate(load_run(BEFORE_MODELS, cmds=True))
    assert result.ticks == 50 and result.verdict == "within_rounding", result
    assert result.beyond_rounding_tick is None and 0.0 < result.rounding_ulps <= ROUNDING_ULPS
    assert result.rounding_diff < 1e-14  # m/s: the disturbance's sum rounded another way, no more


def test_todays_law_answers_the_senses_of_the_log_before_robot_models_with_its_commands():
    run = load_run(BEFORE_MODELS, cmds=True)
    sc = run.scenario()
    goals = {}
    for m in read_messages(BEFORE_MODELS):
        if m.topic.endswith("/goal"):
            goals[int(m.topic.split("/")[3])] = m.data
    for i, goal in enumerate(sc.goals()):  # the goal bytes
        logged = Goal.decode(goals[i])
        assert dataclasses.replace(goal, seq=logged.seq, t_ns=logged.t_ns, holder=logged.holder).encode() == goals[i]
    senses, cmds = _logged("sense", BEFORE_MODELS), _logged("cmd", BEFORE_MODELS)
    step = controller(sc.goals()[0])
    for i, goal in enumerate(sc.goals()):
        state = initial_state()
        for k in range(sc.ticks):
            u, state = step(Sense.decode(senses[(i, k)]), goal, state)
            assert u == Cmd.decode(cmds[(i, k)]).u, (i, k)


def test_a_point_log_of_todays_world_resims_bit_for_bit():
    result = resimulate(load_run(LOG, cmds=True))
    assert result.identical and result.verdict == "identical" and result.ticks == 50


def test_todays_code_sends_the_same_bytes_as_the_point_run_of_todays_world():
    run = load_run(LOG, cmds=True)
    sc = run.scenario()
    assert sc.robots.model.kind == "point"
    senses, cmds = _logged("sense"), _logged("cmd")
    goals = {}
    for m in read_messages(LOG):
        if m.topic.endswith("/goal"):
            goals[int(m.topic.split("/")[3])] = m.data
    for i, goal in enumerate(sc.goals()):  # the goal bytes
        logged = Goal.decode(goals[i])
        assert dataclasses.replace(goal, seq=logged.seq, t_ns=logged.t_ns, holder=logged.holder).encode() == goals[i]
    sim = WorldSim(sc)
    step = controller(sim.goals[0])
    states = [initial_state() for _ in range(sim.n)]
    applied = logged_commands(run)
    compared = 0
    for state in run.states:
        def exchange(tick, _changed, state=state):
            nonlocal compared
            assert sim.pos.tobytes() == np.ascontiguousarray(state.pos).tobytes()
            assert tick.vel.tobytes() == np.ascontiguousarray(state.vel).tobytes()
            if tick.k == sc.ticks:
                return None
            for i, delivered in enumerate(sim.sense_payloads(tick)):
                assert delivered == (senses[(i, tick.k)],), (i, tick.k)  # the sense bytes
                u, states[i] = step(Sense.decode(delivered[0]), sim.goals[i], states[i])
                assert u == Cmd.decode(cmds[(i, tick.k)]).u, (i, tick.k)  # the law's command
                compared += 1
            return applied[tick.k]
        sim.step(state.tick, state.alive, exchange, present=state.present)
    assert compared == 4 * 50
