"""The closest pair, exactly: the grid search and the tracker against an N² reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import world.model.metrics as metrics
from world.model.metrics import PairDistanceTracker, min_pair_distance
from world.scenario.specs import SpiralFormation

TWO_PI = 2.0 * math.pi
LAYOUTS = ("random", "clustered", "duplicates", "collinear", "vertical", "circle", "circle_jitter",
           "circle_random", "spiral", "lattice", "two_clusters", "tiny_spread")


def brute_force(pos: np.ndarray) -> float:
    """min over i < j of fl(sqrt(dx*dx + dy*dy)): the exact value the search must return."""
    x, y = pos[:, 0], pos[:, 1]
    n = len(pos)
    best = math.inf
    for i in range(0, n, 512):  # blocks keep the reference's memory small
        dx = x[i:i + 512, None] - x[None, :]
        dy = y[i:i + 512, None] - y[None, :]
        d2 = dx * dx + dy * dy
        d2[np.arange(n)[None, :] <= np.arange(i, i + d2.shape[0])[:, None]] = np.inf  # only j > i
        best = min(best, float(d2.min()))
    return math.sqrt(best)


def layout(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "random":
        return rng.uniform(-500, 500, size=(n, 2))
    if kind == "clustered":
        return np.concatenate([rng.normal(size=(n - n // 10, 2)) * 1e3, rng.normal(size=(n // 10, 2)) * 1e-2])
    if kind == "duplicates":
        pos = rng.uniform(0, 10, size=(n, 2))
        pos[rng.integers(0, n, n // 5)] = pos[rng.integers(0, n, n // 5)]
        return pos
    if kind == "collinear":
        t = rng.uniform(-100, 100, n)
        return np.column_stack([3.0 + 0.5 * t, -2.0 + 0.25 * t])
    if kind == "vertical":  # nearly one vertical line: every point in one or two columns
        return np.column_stack([rng.normal(size=n) * 1e-3, rng.uniform(0, 100, n)])
    if kind == "circle":  # a converged formation: neighbours equally far, many x almost equal at the sides
        theta = 0.3 + np.arange(n) * (TWO_PI / n)
        return 100.0 * np.column_stack([np.cos(theta), np.sin(theta)])
    if kind == "circle_jitter":
        theta = 0.3 + np.arange(n) * (TWO_PI / n)
        return 100.0 * np.column_stack([np.cos(theta), np.sin(theta)]) + rng.normal(size=(n, 2)) * 1e-4
    if kind == "circle_random":  # a "points" formation on a circle, rows shuffled
        t = rng.uniform(0, TWO_PI, n)
        return rng.permutation(100.0 * np.column_stack([np.cos(t), np.sin(t)]))
    if kind == "spiral":
        radii, gaps = SpiralFormation(50.0, 10.0).slots(n)
        theta = np.concatenate([[0.0], np.cumsum(gaps)[:-1]])
        return radii[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
    if kind == "lattice":  # many equal distances, and pairs exactly one cell apart
        side = math.ceil(math.sqrt(n))
        return rng.permutation(np.array([(i % side, i // side) for i in range(n)], dtype=float) * 2.5)
    if kind == "two_clusters":  # far apart: a huge box, tiny distances
        a = rng.normal(size=(n // 2, 2)) * 1e-3
        return np.concatenate([a, rng.normal(size=(n - n // 2, 2)) * 1e-3 + 1e7])
    if kind == "tiny_spread":
        return 1e6 + rng.uniform(0, 1e-6, size=(n, 2))
    raise AssertionError(kind)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# One robot has no pair (inf); two and three are the smallest swarms (issue 17): drawn often.
@given(st.sampled_from(LAYOUTS), st.integers(1, 3) | st.integers(2, 2000), st.integers(0, 2**32 - 1))
def test_min_pair_distance_is_exact(kind: str, n: int, seed: int) -> None:
    pos = layout(kind, n, np.random.default_rng(seed))
    assert min_pair_distance(pos) == brute_force(pos)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(-4, 4), st.integers(-4, 4)), min_size=1, max_size=120),
       st.sampled_from([1.0, 0.1, 1e-9, 1e9, 3.7]))
def test_grid_search_is_exact_on_small_integer_layouts(points: list[tuple[int, int]], scale: float) -> None:
    # Ties, duplicates, points exactly on cell boundaries; the grid forced even for a few points.
    pos = np.array(points, dtype=float) * scale
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(metrics, "_PAIRWISE_MAX_N", 1)
        assert min_pair_distance(pos) == brute_force(pos)
        assert min_pair_distance(pos, np.arange(len(pos))[::-1].copy()) == brute_force(pos)
        tracker = PairDistanceTracker()
        for shift in (0.0, 0.5 * scale, 1e-3 * scale):
            assert tracker.min_distance(pos + shift) == brute_force(pos + shift)


@pytest.mark.parametrize("kind", LAYOUTS)
def test_each_layout_at_a_few_thousand(kind: str) -> None:
    pos = layout(kind, 3000, np.random.default_rng(7))
    assert min_pair_distance(pos) == brute_force(pos)


@pytest.mark.parametrize("kind", ["random", "circle", "lattice", "duplicates"])
def test_the_argsort_path_when_keys_do_not_pack(kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(metrics, "_PACK_LIMIT", 0)  # as for millions of points in a million cells a side
    pos = layout(kind, 1500, np.random.default_rng(4))
    assert min_pair_distance(pos) == brute_force(pos)
    tracker = PairDistanceTracker()
    assert tracker.min_distance(pos) == brute_force(pos)
    assert tracker.min_distance(pos + 0.01) == brute_force(pos + 0.01)


def test_small_and_degenerate_sets() -> None:
    assert min_pair_distance(np.zeros((0, 2))) == math.inf
    assert min_pair_distance(np.zeros((1, 2))) == math.inf
    assert min_pair_distance(np.array([[0.0, 0.0], [3.0, 4.0]])) == 5.0
    assert min_pair_distance(np.zeros((1000, 2))) == 0.0  # all on one point
    pos = np.random.default_rng(1).uniform(size=(1000, 2))
    pos[700] = pos[3]
    assert min_pair_distance(pos) == 0.0
    pos[5] = [np.nan, 0.0]
    assert math.isnan(min_pair_distance(pos))
    assert math.isnan(min_pair_distance(np.array([[np.inf, 0.0], [0.0, 0.0], [1.0, 1.0]])))


def test_the_ring_order_is_only_a_hint() -> None:
    r = np.random.default_rng(3)
    pos = layout("circle", 2000, r)
    expected = brute_force(pos)
    for order in (np.arange(2000), r.permutation(2000), np.array([5, 9])):
        assert min_pair_distance(pos, order) == expected


def moves(kind: str, pos: np.ndarray, rng: np.random.Generator, ticks: int) -> list[np.ndarray]:
    """A sequence of layouts, as a run would produce them tick after tick."""
    out, p = [], pos.copy()
    c, s = math.cos(0.01), math.sin(0.01)
    for _ in range(ticks):
        if kind == "translate":
            p = p + np.array([0.37, -0.21])
        elif kind == "rotate":  # a rotating formation: every point moves, no distance changes
            p = p @ np.array([[c, s], [-s, c]]) + np.array([0.05, 0.02])
        elif kind == "jitter":
            p = p + rng.normal(size=p.shape) * 1e-3
        elif kind == "drift":  # each point its own slow way
            p = p + 1e-2 * rng.normal(size=(1, 2)) + 1e-3 * np.column_stack([np.cos(np.arange(len(p))),
                                                                            np.sin(np.arange(len(p)))])
        elif kind == "jumps":  # a transient: large moves, the list useless
            p = p + rng.normal(size=p.shape) * 5.0
        elif kind == "collide":  # two points converge onto each other, then coincide
            p = p.copy()
            p[7] += 0.5 * (p[11] - p[7])
        out.append(p)
    return out


@pytest.mark.parametrize("kind", ["static", "translate", "rotate", "jitter", "drift", "jumps", "collide"])
@pytest.mark.parametrize("shape", ["circle", "circle_jitter", "random", "spiral", "lattice"])
def test_tracker_equals_the_search_call_after_call(kind: str, shape: str) -> None:
    r = np.random.default_rng(11)
    start = layout(shape, 700, r)
    seq = [start] + moves(kind, start, r, 20)
    tracker = PairDistanceTracker()
    for p in seq:
        assert tracker.min_distance(p) == brute_force(p)
    if kind in ("static", "translate", "rotate"):  # rigid motions never need a second search
        assert tracker.rebuilds == 1


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(LAYOUTS), st.integers(300, 1000), st.integers(0, 2**32 - 1),
       st.lists(st.sampled_from(["translate", "rotate", "jitter", "drift", "jumps", "collide", "static"]),
                min_size=1, max_size=6))
def test_tracker_under_mixed_motions(kind: str, n: int, seed: int, phases: list[str]) -> None:
    r = np.random.default_rng(seed)
    p = layout(kind, n, r)
    tracker = PairDistanceTracker(skin=float(r.choice([0.1, 0.5, 2.0])))
    assert tracker.min_distance(p) == brute_force(p)
    for phase in phases:
        for q in moves(phase, p, r, 3):
            assert tracker.min_distance(q) == brute_force(q)
        p = q


def test_tracker_when_the_point_set_changes() -> None:
    r = np.random.default_rng(5)
    pos = layout("random", 1000, r)
    tracker = PairDistanceTracker()
    assert tracker.min_distance(pos) == brute_force(pos)
    assert tracker.min_distance(pos[:600]) == brute_force(pos[:600])  # fewer rows: a new search
    assert tracker.min_distance(pos[:100]) == brute_force(pos[:100])  # the N² path
    assert tracker.min_distance(pos[:1]) == math.inf
    assert tracker.min_distance(pos) == brute_force(pos)
    other = pos[::-1].copy()  # as many rows, other points: only reset() says so
    tracker.reset()
    assert tracker.min_distance(other) == brute_force(other)
    broken = other.copy()
    broken[500] = [np.nan, 1.0]
    assert math.isnan(tracker.min_distance(broken))  # as min_pair_distance says
    assert tracker.min_distance(other) == brute_force(other)
    twins = other.copy()
    twins[10] = twins[20]
    assert tracker.min_distance(twins) == 0.0 and tracker.min_distance(twins) == 0.0
    assert tracker.min_distance(other) == brute_force(other)
    with pytest.raises(ValueError):
        PairDistanceTracker(skin=0.0)


def test_tracker_does_not_keep_a_view_of_the_caller_s_array() -> None:
    pos = layout("circle", 1000, np.random.default_rng(1))
    tracker = PairDistanceTracker()
    tracker.min_distance(pos)
    before = brute_force(pos)
    pos[3] = pos[4] + 1e-6  # written in place after the call
    assert tracker.min_distance(pos) == brute_force(pos) < before
    fortran = np.asfortranarray(layout("random", 1000, np.random.default_rng(2)))
    assert tracker.min_distance(fortran) == brute_force(fortran)
