"""Every message round-trips, and every kind of bad bytes becomes one ProtocolError naming the field."""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import (
    DECODERS,
    Cmd,
    Event,
    Goal,
    Keys,
    ProtocolError,
    Sense,
    WorldState,
    peek_time_ns,
)
from protocol.bus import key_matches
from protocol.messages import MAX_MAGNITUDE

finite = st.floats(-MAX_MAGNITUDE, MAX_MAGNITUDE, width=64)  # what a message may carry
vec4 = st.tuples(finite, finite, finite, finite)
ticks = st.integers(min_value=0, max_value=2**62)


@given(ticks, ticks, vec4, st.none() | vec4, st.none() | vec4, st.none() | st.tuples(finite, finite))
def test_sense_round_trip(tick, t_ns, target, nxt, prv, tv):
    msg = Sense(tick, t_ns, target, nxt, prv, tv)
    assert Sense.decode(msg.encode()) == msg


@given(ticks, ticks, st.tuples(finite, finite))
def test_cmd_round_trip(tick, t_ns, u):
    msg = Cmd(tick, t_ns, u)
    assert Cmd.decode(msg.encode()) == msg


def test_goal_round_trip_and_ranges():
    g = Goal(3, 10, 100.0, 0.7, 0.6, k_w=0.5, feedforward="dob", max_speed_mps=10.0)
    assert Goal.decode(g.encode()) == g
    bad = msgpack.unpackb(g.encode())
    bad["radius_m"] = -1.0
    with pytest.raises(ProtocolError, match="goal.radius_m"):
        Goal.decode(msgpack.packb(bad))
    bad["radius_m"], bad["feedforward"] = 1.0, "magic"
    with pytest.raises(ProtocolError, match="goal.feedforward"):
        Goal.decode(msgpack.packb(bad))


@given(st.integers(0, 50), st.integers(0, 2**40))
@settings(max_examples=30)
def test_world_state_round_trip(n, tick):
    rng = np.random.default_rng(n)
    msg = WorldState(tick, tick * 10, rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), rng.random(n) > 0.5,
                     (1.0, 2.0, 3.0, 4.0))
    out = WorldState.decode(msg.encode())
    assert out.tick == tick and out.target == msg.target
    assert np.array_equal(out.pos, msg.pos) and np.array_equal(out.vel, msg.vel)
    assert np.array_equal(out.alive, msg.alive)


def test_event_round_trip():
    e = Event(5, "deadline_miss", "world", 3, "late", {"tick": 4, "nested": {"a": [1, 2.5, None]}})
    assert Event.decode(e.encode()) == e


def _cmd(**fields):
    base = {"v": 1, "tick": 1, "t_ns": 2, "u": [0.0, 0.0]}
    base.update(fields)
    return msgpack.packb({k: v for k, v in base.items() if v is not _DROP})


_DROP = object()


@pytest.mark.parametrize(("payload", "field"), [
    (b"", "cmd"),
    (b"\xc1\xff\x00", "cmd"),
    (msgpack.packb([1, 2, 3]), "cmd"),
    (_cmd(v=2), "cmd.v"),
    (_cmd(v=True), "cmd.v"),
    (_cmd(u=[float("nan"), 0.0]), "cmd.u[0]"),
    (_cmd(u=[0.0, float("inf")]), "cmd.u[1]"),
    (_cmd(u=[1e308, 0.0]), "cmd.u[0]: magnitude"),  # finite, but the world's next square is inf
    (_cmd(u=[0.0, -1.0000001e12]), "cmd.u[1]: magnitude"),
    (_cmd(u=[0.0]), "cmd.u"),
    (_cmd(u=["a", 0.0]), "cmd.u[0]"),
    (_cmd(tick=-1), "cmd.tick"),
    (_cmd(tick=1.5), "cmd.tick"),
    (_cmd(tick=True), "cmd.tick"),
    (_cmd(u=_DROP), "cmd.u"),
    (_cmd(extra=1), "cmd.extra"),
    (b"\x00" * 4096, "cmd"),
])
def test_bad_cmd_names_the_field(payload, field):
    with pytest.raises(ProtocolError) as info:
        Cmd.decode(payload)
    assert str(info.value).startswith(field)
    assert "\n" not in str(info.value)


@given(st.binary(max_size=600))
def test_random_bytes_never_escape_as_other_exceptions(data):
    for decode in DECODERS.values():
        try:
            decode(data)
        except ProtocolError:
            pass


@given(st.dictionaries(st.sampled_from(["v", "tick", "t_ns", "target", "next", "prev", "target_vel", "u", "x"]),
                       st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(), st.text(max_size=4),
                                 st.lists(st.floats(), max_size=5), st.binary(max_size=8)), max_size=8))
def test_random_maps_never_escape(obj):
    data = msgpack.packb(obj)
    for decode in DECODERS.values():
        try:
            msg = decode(data)
        except ProtocolError:
            continue
        for value in vars(msg).values() if hasattr(msg, "__dict__") else []:
            if isinstance(value, float):
                assert math.isfinite(value)


def test_world_state_shape_mismatch():
    msg = msgpack.unpackb(WorldState(1, 1, np.zeros((3, 2)), np.zeros((3, 2)), np.ones(3, bool),
                                     (0.0, 0.0, 0.0, 0.0)).encode())
    msg["vel"] = msg["vel"][:-16]
    with pytest.raises(ProtocolError, match="world_state.vel"):
        WorldState.decode(msgpack.packb(msg, use_bin_type=True))
    msg["vel"] = np.full((3, 2), np.nan).tobytes()
    with pytest.raises(ProtocolError, match="world_state.vel: not finite"):
        WorldState.decode(msgpack.packb(msg, use_bin_type=True))


def test_world_state_heading():
    """A point model's state carries no heading (the same bytes as before headings); a heading
    travels as (N,) float64 and is checked for count and finiteness like the other arrays."""
    base = WorldState(1, 1, np.zeros((3, 2)), np.zeros((3, 2)), np.ones(3, bool), (0.0, 0.0, 0.0, 0.0))
    assert "heading" not in msgpack.unpackb(base.encode())
    assert WorldState.decode(base.encode()).heading is None
    with_heading = dataclasses.replace(base, heading=np.array([0.0, 1.5, -3.0]))
    assert np.array_equal(WorldState.decode(with_heading.encode()).heading, [0.0, 1.5, -3.0])
    msg = msgpack.unpackb(with_heading.encode())
    msg["heading"] = msg["heading"][:-8]
    with pytest.raises(ProtocolError, match="world_state.heading: expected 3 robots"):
        WorldState.decode(msgpack.packb(msg, use_bin_type=True))
    msg["heading"] = np.array([0.0, np.inf, 0.0]).tobytes()
    with pytest.raises(ProtocolError, match="world_state.heading: not finite"):
        WorldState.decode(msgpack.packb(msg, use_bin_type=True))


def test_peek_time():
    assert peek_time_ns(Cmd(1, 12345, (0.0, 0.0)).encode()) == 12345
    assert peek_time_ns(b"garbage") is None


def test_keys():
    k = Keys("s1")
    assert k.sense(3) == "zenform/s1/robot/3/sense"
    assert k.robot_of(k.cmd(12)) == (12, "cmd")
    assert k.robot_of(k.alive_robot(4)) == (4, "alive")
    assert k.robot_of("zenform/other/robot/1/cmd") is None
    assert k.message_type_of(k.world_state) == "world_state"
    assert key_matches(k.all_cmds, k.cmd(7)) and not key_matches(k.all_cmds, k.sense(7))
    assert key_matches(k.all, k.events)
    with pytest.raises(Exception, match="swarm name"):
        Keys("bad/name")


# --- robot models (issue 18) --------------------------------------------------------------------


def test_point_goals_and_senses_carry_nothing_of_a_model():
    """A point's goal and sense bytes are what they were before robot models."""
    goal = Goal(0, 0, 100.0, 0.7, 0.7)
    assert b"model" not in goal.encode() and b"offset_m" not in goal.encode()
    sense = Sense(1, 2, (1.0, 2.0, 3.0, 4.0), None, None, (0.0, 0.0))
    assert set(msgpack.unpackb(sense.encode())) == {"v", "tick", "t_ns", "target", "next", "prev", "target_vel"}


def test_model_goals_and_senses_round_trip():
    uni = Goal(0, 0, 1.0, 1.0, 1.0, model="unicycle", offset_m=0.5, model_max_speed_mps=2.0, max_turn_rate_rad_s=1.0)
    di = Goal(0, 0, 1.0, 1.0, 1.0, model="double_integrator", max_accel_mps2=2.0, inner_gain_per_s=5.0)
    for goal in (uni, di):
        assert Goal.decode(goal.encode()) == goal
    assert "max_accel_mps2" not in msgpack.unpackb(uni.encode())  # only the model's own parameters travel
    for sense in (Sense(3, 4, (0.0,) * 4, heading=1.5), Sense(3, 4, (0.0,) * 4, vel=(0.5, 0.25))):
        assert Sense.decode(sense.encode()) == sense


@pytest.mark.parametrize("edit, field", [
    ({"model": "tank"}, "model"),
    ({"model": "unicycle", "offset_m": 0.5, "model_max_speed_mps": 2.0}, "max_turn_rate_rad_s"),
    ({"model": "unicycle", "offset_m": 0.0, "model_max_speed_mps": 2.0, "max_turn_rate_rad_s": 1.0}, "offset_m"),
    ({"model": "double_integrator", "max_accel_mps2": 1.0, "inner_gain_per_s": 1.0, "offset_m": 1.0}, "offset_m"),
    ({"max_accel_mps2": 1.0}, "max_accel_mps2"),
])
def test_bad_model_goals_are_refused_naming_the_field(edit, field):
    obj = {**msgpack.unpackb(Goal(0, 0, 1.0, 1.0, 1.0).encode()), **edit}
    with pytest.raises(ProtocolError) as info:
        Goal.decode(msgpack.packb(obj))
    assert info.value.field == field


@pytest.mark.parametrize("edit, field", [({"heading": "north"}, "heading"), ({"heading": float("nan")}, "heading"),
                                         ({"vel": [1.0]}, "vel")])
def test_bad_own_state_in_a_sense_is_refused(edit, field):
    obj = {**msgpack.unpackb(Sense(1, 2, (1.0, 2.0, 3.0, 4.0)).encode()), **edit}
    with pytest.raises(ProtocolError) as info:
        Sense.decode(msgpack.packb(obj))
    assert info.value.field == field
