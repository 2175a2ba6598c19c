"""The command buffer: what it holds, and applying it as the dict path of WorldSim does."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from world.model.commands import CommandBuffer


def apply_dict(u: np.ndarray, received: dict[int, tuple[float, float]]) -> None:
    """The dict path of `WorldSim.apply_commands` (no command-link fault)."""
    if received:
        m = len(received)
        ids = np.fromiter(received, dtype=np.int64, count=m)
        u[ids] = np.fromiter(itertools.chain.from_iterable(received.values()), dtype=float,
                             count=2 * m).reshape(m, 2)


finite = st.floats(-1e12, 1e12, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 40).flatmap(lambda n: st.tuples(
    st.just(n), st.lists(st.lists(st.tuples(st.integers(0, n - 1), finite, finite), max_size=2 * n),
                         min_size=1, max_size=5))))
def test_ticks_of_commands_apply_as_the_dict_path_does(case: tuple[int, list]) -> None:
    n, ticks = case
    held_ref = np.tile([0.5, -0.25], (n, 1))
    held = held_ref.copy()
    buf = CommandBuffer(n)
    for commands in ticks:
        received = {}
        buf.clear()
        for rid, ux, uy in commands:
            received[rid] = (ux, uy)  # a later command of the same robot replaces the earlier one
            buf.put(rid, ux, uy)
        apply_dict(held_ref, received)
        ids = buf.take_into(held)
        assert np.array_equal(held, held_ref)  # the others hold their last command
        assert ids.tolist() == sorted(received)
        assert len(buf) == len(received) and buf.to_dict() == received
        assert all(rid in buf for rid in received) and not any(rid in buf for rid in set(range(n)) - set(received))


def test_put_take_clear() -> None:
    buf = CommandBuffer(4)
    u = np.zeros((4, 2))
    assert buf.take_into(u).tolist() == [] and len(buf) == 0
    buf.put(2, 1.5, -2.0)
    buf.put(0, 0.25, 0.0)
    buf.put(2, 3.0, 4.0)
    assert buf.ids().tolist() == [0, 2] and 2 in buf and np.int64(2) in buf and 1 not in buf and "2" not in buf
    assert buf.take_into(u).tolist() == [0, 2]
    assert u.tolist() == [[0.25, 0.0], [0.0, 0.0], [3.0, 4.0], [0.0, 0.0]]
    assert buf.take_into(u).tolist() == [0, 2]  # taking does not clear
    buf.clear()
    assert len(buf) == 0 and buf.to_dict() == {} and buf.take_into(u).tolist() == []
    assert u.tolist() == [[0.25, 0.0], [0.0, 0.0], [3.0, 4.0], [0.0, 0.0]]
    buf.put_many({1: (7.0, 8.0)})
    buf.put_many([(3, (-1.0, 1e12))])
    assert buf.to_dict() == {1: (7.0, 8.0), 3: (-1.0, 1e12)}
    buf.put(0, 1, 2)  # ints are taken as floats
    assert buf.to_dict()[0] == (1.0, 2.0)


def test_out_of_range_ids_are_refused() -> None:
    buf = CommandBuffer(3)
    for rid in (-1, 3, 100):
        with pytest.raises(IndexError):
            buf.put(rid, 0.0, 0.0)
    assert len(buf) == 0 and -1 not in buf and 3 not in buf
    with pytest.raises(ValueError):
        CommandBuffer(-1)
    empty = CommandBuffer(0)
    assert empty.take_into(np.zeros((0, 2))).size == 0


def test_any_layout_of_the_held_commands() -> None:
    buf = CommandBuffer(5)
    buf.put(1, 1.0, 2.0)
    buf.put(4, math.inf, -0.0)  # the buffer does not judge values: the decoder did
    for u in (np.zeros((5, 2)), np.asfortranarray(np.zeros((5, 2))), np.zeros((5, 3))[:, :2],
              np.zeros((5, 2), dtype=np.float32)):
        buf.take_into(u)
        assert u[1].tolist() == [1.0, 2.0] and u[4, 0] == math.inf and math.copysign(1.0, u[4, 1]) == -1.0
        assert not u[[0, 2, 3]].any()
