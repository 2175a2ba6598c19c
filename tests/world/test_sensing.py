"""Neighbours from geometry, relative measurements and the ring-order check."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from world.model.sensing import (
    angles_about,
    ccw_ring,
    geometry,
    neighbours,
    relative_measurements,
    ring_from_angles,
    ring_is_ordered,
    ring_order_ok,
)


def brute_force_neighbours(pos: np.ndarray, target: np.ndarray, alive: np.ndarray) -> tuple[list, list]:
    """O(N²) reference: the next robot is the first one met turning CCW from me.

    Robots on my ray with a larger id come right after me; with a smaller id, a full
    turn later (the stable tie rule).
    """
    n = len(pos)
    phi = np.arctan2(pos[:, 1] - target[1], pos[:, 0] - target[0])
    nxt, prv = [-1] * n, [-1] * n
    live = [i for i in range(n) if alive[i]]
    if len(live) < 2:
        return nxt, prv

    def after(i: int, j: int) -> tuple:
        ahead = phi[j] > phi[i] or (phi[j] == phi[i] and j > i)
        return (0 if ahead else 1, phi[j], j)

    for i in live:
        nxt[i] = min((j for j in live if j != i), key=lambda j: after(i, j))
    for i in live:
        prv[nxt[i]] = i
    return nxt, prv


def check_against_brute_force(pos: np.ndarray, target: np.ndarray, alive: np.ndarray) -> None:
    nxt, prv = neighbours(pos, target, alive)
    ref_n, ref_p = brute_force_neighbours(pos, target, alive)
    assert nxt.tolist() == ref_n and prv.tolist() == ref_p


@pytest.mark.parametrize("seed", range(30))
def test_neighbours_match_brute_force_on_random_scenes(seed: int) -> None:
    r = np.random.default_rng(seed)
    n = int(r.integers(1, 40))
    pos = r.normal(size=(n, 2)) * 50
    target = r.normal(size=2) * 10
    alive = r.random(n) < 0.7
    check_against_brute_force(pos, target, alive)
    check_against_brute_force(pos, target, np.ones(n, dtype=bool))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-3, 3), st.integers(-3, 3), st.booleans()), min_size=1, max_size=25))
def test_neighbours_with_ties_on_a_grid(points: list[tuple[int, int, bool]]) -> None:
    # Small integer coordinates make many robots share a ray (and some sit on the target).
    pos = np.array([[x, y] for x, y, _ in points], dtype=float)
    alive = np.array([a for _, _, a in points])
    check_against_brute_force(pos, np.zeros(2), alive)


def test_small_rings() -> None:
    one = np.array([[1.0, 0.0]])
    assert [a.tolist() for a in neighbours(one, np.zeros(2))] == [[-1], [-1]]
    two = np.array([[1.0, 0.0], [0.0, 1.0]])
    assert [a.tolist() for a in neighbours(two, np.zeros(2))] == [[1, 0], [1, 0]]
    three = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    nxt, prv = neighbours(three, np.zeros(2), np.array([True, False, True]))
    assert nxt.tolist() == [2, -1, 0] and prv.tolist() == [2, -1, 0]
    nxt, prv = neighbours(three, np.zeros(2), np.array([False, True, False]))
    assert nxt.tolist() == [-1, -1, -1] and prv.tolist() == [-1, -1, -1]
    nxt, _ = neighbours(three, np.zeros(2), np.zeros(3, dtype=bool))
    assert nxt.tolist() == [-1, -1, -1]


def test_neighbours_on_a_circle_are_the_adjacent_ids() -> None:
    n = 12
    theta = 0.3 + np.arange(n) * 2 * math.pi / n
    pos = 5.0 + 10 * np.stack([np.cos(theta), np.sin(theta)], 1)
    nxt, prv = neighbours(pos, np.array([5.0, 5.0]))
    assert nxt.tolist() == [(i + 1) % n for i in range(n)]
    assert prv.tolist() == [(i - 1) % n for i in range(n)]


def test_relative_measurements() -> None:
    pos = np.array([[1.0, 0.0], [0.0, 2.0], [-3.0, 0.0]])
    vel = np.array([[0.1, 0.0], [0.0, 0.2], [0.3, 0.3]])
    target, target_vel = np.array([0.5, 0.5]), np.array([1.0, -1.0])
    nxt = np.array([1, 2, -1])
    prv = np.array([2, -1, 1])
    t, n, p = relative_measurements(pos, vel, target, target_vel, nxt, prv)
    assert np.allclose(t[0], [-0.5, 0.5, 0.9, -1.0])
    assert np.allclose(n[0], [-1.0, 2.0, -0.1, 0.2])  # robot 1 minus robot 0
    assert np.allclose(n[1], [-3.0, -2.0, 0.3, 0.1])
    assert np.isnan(n[2]).all() and np.isnan(p[1]).all()
    assert np.allclose(p[0], [-4.0, 0.0, 0.2, 0.3])
    assert t.shape == n.shape == p.shape == (3, 4)


def test_measurement_noise_is_seeded_gaussian() -> None:
    n = 4000
    pos = np.zeros((n, 2))
    vel = np.zeros((n, 2))
    nxt = np.roll(np.arange(n), -1)
    prv = np.roll(np.arange(n), 1)
    args = (pos, vel, np.zeros(2), np.zeros(2), nxt, prv)
    a = relative_measurements(*args, noise_rng=np.random.default_rng(1), noise_std_m=0.5, noise_std_mps=0.1)
    b = relative_measurements(*args, noise_rng=np.random.default_rng(1), noise_std_m=0.5, noise_std_mps=0.1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    stacked = np.stack(a)
    assert np.std(stacked[:, :, :2]) == pytest.approx(0.5, rel=0.05)
    assert np.std(stacked[:, :, 2:]) == pytest.approx(0.1, rel=0.05)
    assert abs(np.mean(stacked[:, :, :2])) < 0.02
    clean = relative_measurements(*args, noise_rng=np.random.default_rng(1))
    assert all(np.array_equal(x, np.zeros((n, 4))) for x in clean)


def test_ring_order() -> None:
    n = 8
    theta = np.arange(n) * 2 * math.pi / n + 2.0  # starts past π: robot 0 is not first by atan2
    pos = np.stack([np.cos(theta), np.sin(theta)], 1) * 10
    assert ring_order_ok(pos, np.zeros(2))
    swapped = pos[[0, 2, 1, 3, 4, 5, 6, 7]]
    assert not ring_order_ok(swapped, np.zeros(2))
    reversed_ring = pos[::-1]
    assert not ring_order_ok(reversed_ring, np.zeros(2))
    # A dead robot is out of the ring; the survivors are still in order.
    alive = np.ones(n, dtype=bool)
    alive[2] = False
    moved = pos.copy()
    moved[2] = pos[5]  # its body is somewhere else, but it does not count
    assert ring_order_ok(moved, np.zeros(2), alive)
    assert not ring_order_ok(moved, np.zeros(2))
    assert ring_order_ok(pos[[1, 0]], np.zeros(2))  # two robots are always in order
    assert ring_order_ok(pos[:1], np.zeros(2))


def plain_relative_measurements(pos, vel, target_pos, target_vel, next_idx, prev_idx, noise_rng=None,
                                noise_std_m=0.0, noise_std_mps=0.0):
    """relative_measurements as first written, on (N, 4) float rows: the reference for its bits."""
    n = pos.shape[0]
    me = np.concatenate([pos, vel], axis=1)
    rel = np.empty((3, n, 4))
    np.subtract(np.concatenate([target_pos, target_vel]), me, out=rel[0])
    for k, idx in ((1, next_idx), (2, prev_idx)):
        missing = idx < 0
        rel[k] = me[np.where(missing, 0, idx)] - me
        rel[k][missing] = np.nan
    if noise_rng is not None:
        if noise_std_m > 0.0:
            rel[:, :, :2] += noise_rng.normal(0.0, noise_std_m, size=(3, n, 2))
        if noise_std_mps > 0.0:
            rel[:, :, 2:] += noise_rng.normal(0.0, noise_std_mps, size=(3, n, 2))
    return rel[0], rel[1], rel[2]


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


@pytest.mark.parametrize("seed", range(10))
def test_relative_measurements_are_the_plain_differences_bit_for_bit(seed: int) -> None:
    r = np.random.default_rng(seed)
    n = int(r.integers(1, 300))
    pos = r.normal(size=(n, 2)) * 10.0 ** float(r.integers(-3, 6))
    vel = r.normal(size=(n, 2))
    pos[r.random(n) < 0.05] = -0.0  # signed zeros must come out as they would
    target, target_vel = r.normal(size=2), np.array([-0.0, 0.0])
    alive = r.random(n) < 0.8
    nxt, prv = neighbours(pos, target, alive)
    noise = {} if seed % 2 else {"noise_std_m": 0.3, "noise_std_mps": 0.05}
    got = relative_measurements(pos, vel, target, target_vel, nxt, prv,
                                noise_rng=np.random.default_rng(seed), **noise)
    ref = plain_relative_measurements(pos, vel, target, target_vel, nxt, prv,
                                      noise_rng=np.random.default_rng(seed), **noise)
    assert all(same_bits(a, b) for a, b in zip(got, ref, strict=True))
    assert all(a.shape == (n, 4) for a in got)
    fortran = np.asfortranarray(pos)  # any layout of the inputs
    got = relative_measurements(fortran, vel[::1], target, target_vel, nxt, prv)
    ref = plain_relative_measurements(pos, vel, target, target_vel, nxt, prv)
    assert all(same_bits(a, b) for a, b in zip(got, ref, strict=True))


@pytest.mark.parametrize("seed", range(20))
def test_geometry_is_the_separate_functions(seed: int) -> None:
    r = np.random.default_rng(seed)
    n = int(r.integers(0, 60)) if seed < 15 else 2000
    pos = r.normal(size=(n, 2)) * 50
    if seed % 4 == 0:
        pos = np.round(pos / 20)  # shared rays, robots on the target
    target = np.zeros(2) if seed % 4 == 0 else r.normal(size=2)
    for alive in (None, np.ones(n, dtype=bool), r.random(n) < 0.6, np.zeros(n, dtype=bool)):
        g = geometry(pos, target, alive)
        phi = angles_about(pos, target)
        assert same_bits(g.phi, phi)
        ref_ring = ccw_ring(pos, target, alive)
        assert np.array_equal(g.ring, ref_ring)
        nxt, prv = neighbours(pos, target, alive)
        assert np.array_equal(g.next_idx, nxt) and np.array_equal(g.prev_idx, prv)
        if n <= 60:
            ref_n, ref_p = brute_force_neighbours(pos, target, np.ones(n, bool) if alive is None else alive)
            assert g.next_idx.tolist() == ref_n and g.prev_idx.tolist() == ref_p
        assert ring_is_ordered(g.ring) == ring_order_ok(pos, target, alive)
        if alive is not None and alive.all() and n:
            assert np.array_equal(ring_from_angles(phi, alive), np.argsort(phi, kind="stable"))
        if alive is not None:  # a plain list of flags does too
            assert np.array_equal(ring_from_angles(phi, alive.tolist()), ref_ring)
