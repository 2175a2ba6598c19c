"""Run metrics on hand-built states."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from world import libm
from world.model import sensing
from world.model.metrics import (
    Metrics,
    _mod_two_pi,
    min_pair_distance,
    radial_errors,
    spacing_errors,
    wrap_pi,
)
from world.scenario.specs import SpiralFormation

TWO_PI = 2.0 * math.pi
SUMMARY_KEYS = {"radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m",
                "initial_min_pair_distance_m", "order_violations", "convergence_time_s"}


def place(radii: np.ndarray, gaps: np.ndarray, target=(0.0, 0.0), offset_rad: float = 0.0) -> np.ndarray:
    """Robots exactly in formation: robot i at angle offset + sum of a*_0..a*_{i-1}."""
    theta = offset_rad + np.concatenate([[0.0], np.cumsum(gaps)[:-1]])
    return np.asarray(target) + radii[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)


def uniform(n: int, radius: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    return np.full(n, radius), np.full(n, TWO_PI / n)


def test_perfect_formation_has_zero_errors() -> None:
    for radii, gaps in (uniform(9), SpiralFormation(50.0, 10.0).slots(9)):
        target = np.array([30.0, -20.0])
        pos = place(radii, gaps, target, offset_rad=2.9)  # any orientation
        assert np.abs(radial_errors(pos, target, radii)).max() < 1e-9
        assert np.abs(spacing_errors(pos, target, gaps)).max() < 1e-9
        m = Metrics(radii, gaps)
        for k in range(5):
            assert not m.record(k * 0.01, pos, target)
        s = m.summary()
        assert set(s) == SUMMARY_KEYS
        assert s["radial_error_max_m"] < 1e-9 and s["spacing_error_max_rad"] < 1e-9
        assert s["order_violations"] == 0 and s["convergence_time_s"] == 0.0
        json.dumps(s)


def test_errors_are_signed_and_wrapped() -> None:
    radii, gaps = uniform(4, 10.0)
    pos = place(radii, gaps)
    pos[1] *= 1.5  # 5 m too far out, same angle
    assert np.allclose(radial_errors(pos, np.zeros(2), radii), [0, 5, 0, 0])
    pos = place(radii, gaps)
    c, s = math.cos(0.1), math.sin(0.1)
    pos[1] = pos[1] @ np.array([[c, s], [-s, c]])  # robot 1 turned 0.1 rad CCW
    assert np.allclose(spacing_errors(pos, np.zeros(2), gaps), [0.1, -0.1, 0, 0])
    assert np.allclose(wrap_pi(np.array([math.pi, -math.pi, 3 * math.pi / 2, -TWO_PI])),
                       [math.pi, math.pi, -math.pi / 2, 0.0])


def test_dead_robots_are_skipped_and_their_gap_is_merged() -> None:
    radii, gaps = SpiralFormation(50.0, 10.0).slots(9)
    pos = place(radii, gaps)
    alive = np.ones(9, dtype=bool)
    alive[[3, 8]] = False
    pos[3] = [1.0, 1.0]  # a dead body anywhere does not matter
    sp = spacing_errors(pos, np.zeros(2), gaps, alive)
    assert np.isnan(sp[[3, 8]]).all() and np.abs(sp[alive]).max() < 1e-9
    assert np.isnan(radial_errors(pos, np.zeros(2), radii, alive)[3])
    m = Metrics(radii, gaps)
    m.record(0.0, pos, np.zeros(2), alive)
    assert m.summary()["radial_error_max_m"] < 1e-9
    lone = np.zeros(9, dtype=bool)
    lone[4] = True
    assert spacing_errors(pos, np.zeros(2), gaps, lone)[4] == pytest.approx(0.0)


def test_convergence_time() -> None:
    radii, gaps = uniform(6)
    perfect = place(radii, gaps)

    def run(errors_m: list[float]) -> float | None:
        m = Metrics(radii, gaps)
        for k, e in enumerate(errors_m):
            m.record(0.5 * k, perfect * (1 + e / 100.0), np.zeros(2))
        return m.summary()["convergence_time_s"]

    assert run([5.0, 1.0, 0.2, 0.09, 0.05, 0.0]) == 1.5  # within 1e-3 R = 0.1 m from tick 3
    assert run([0.05, 0.5, 0.05, 0.05]) == 1.0  # a relapse restarts the clock
    assert run([5.0, 0.05, 0.05, 0.2]) is None  # not converged at the final tick
    assert run([5.0, 4.0]) is None


def test_convergence_needs_spacing_too() -> None:
    radii, gaps = uniform(6)
    m = Metrics(radii, gaps)
    pos = place(radii, gaps)
    m.record(0.0, place(radii, gaps, offset_rad=0.0) @ np.eye(2), np.zeros(2))
    skewed = pos.copy()
    c, s = math.cos(0.002), math.sin(0.002)
    skewed[2] = pos[2] @ np.array([[c, s], [-s, c]])
    m.record(1.0, skewed, np.zeros(2))
    assert m.summary()["convergence_time_s"] is None
    assert m.summary()["spacing_error_max_rad"] == pytest.approx(0.002)


def test_order_swap_is_counted_once() -> None:
    radii, gaps = uniform(8)
    good = place(radii, gaps)
    bad = good[[0, 2, 1, 3, 4, 5, 6, 7]]
    m = Metrics(radii, gaps)
    starts = [m.record(0.1 * k, good if k < 5 else bad, np.zeros(2)) for k in range(10)]
    assert starts == [False] * 5 + [True] + [False] * 4
    assert m.order_violations == 1 and m.order_violation_ticks == 5
    assert m.order_violation_onsets_s == [pytest.approx(0.5)]
    m.record(1.0, good, np.zeros(2))
    assert m.record(1.1, bad, np.zeros(2)) and m.violation_started
    assert m.summary()["order_violations"] == 2


def test_min_pair_distance_over_the_run() -> None:
    radii, gaps = uniform(4, 10.0)
    m = Metrics(radii, gaps)
    pos = place(radii, gaps)  # neighbours 10√2 apart
    m.record(0.0, pos, np.zeros(2))
    closer = pos.copy()
    closer[1] = [3.0, 4.0]  # 5 m from ... robot 0 at (10, 0): sqrt(49 + 16)
    m.record(0.1, closer, np.zeros(2))
    m.record(0.2, pos, np.zeros(2))
    s = m.summary()
    assert s["initial_min_pair_distance_m"] == pytest.approx(10 * math.sqrt(2))
    assert s["min_pair_distance_m"] == pytest.approx(math.sqrt(65))
    alive = np.array([True, False, False, False])
    m2 = Metrics(radii, gaps)
    m2.record(0.0, pos, np.zeros(2), alive)
    assert m2.summary()["min_pair_distance_m"] is None  # one robot: no pairs


@pytest.mark.parametrize("seed", range(3))
def test_min_pair_distance_grid_matches_brute_force(seed: int) -> None:
    r = np.random.default_rng(seed)
    n = 1500  # well above the size where the grid search takes over
    scenes = [
        r.uniform(-500, 500, size=(n, 2)),
        100 * np.stack([np.cos(t := r.uniform(0, TWO_PI, n)), np.sin(t)], 1),  # tangent-heavy
        np.column_stack([r.normal(size=n) * 1e-3, r.uniform(0, 100, n)]),  # nearly one vertical line
        np.concatenate([r.normal(size=(n - 5, 2)) * 1e3, r.normal(size=(5, 2)) * 1e-2]),  # a tight cluster
        r.permutation(place(*uniform(n))),  # a ring, rows shuffled
    ]
    for pos in scenes:
        expected = math.inf
        for i in range(0, n, 500):  # blocks keep the reference's memory small
            d = np.linalg.norm(pos[i:i + 500, None, :] - pos[None, :, :], axis=2)
            d[np.arange(d.shape[0]), np.arange(i, i + d.shape[0])] = np.inf
            expected = min(expected, d.min())
        assert min_pair_distance(pos) == pytest.approx(expected, rel=1e-12)
    assert min_pair_distance(np.zeros((1, 2))) == math.inf
    dup = r.uniform(size=(600, 2))
    dup[400] = dup[17]
    assert min_pair_distance(dup) == 0.0
    assert min_pair_distance(np.array([[0.0, 0.0], [3.0, 4.0]])) == 5.0


def test_summary_before_any_tick() -> None:
    s = Metrics(*uniform(3)).summary()
    assert set(s) == SUMMARY_KEYS and s["radial_error_max_m"] is None and s["order_violations"] == 0


# --- the fast paths give the same floats as the plain formulas ----------------------------------

def plain_spacing(phi: np.ndarray, gaps: np.ndarray, live: np.ndarray) -> np.ndarray:
    """The spacing errors as first written: np.mod, index arithmetic for every robot."""
    err = np.full(phi.shape[0], np.nan)
    ids = np.flatnonzero(live)
    if ids.size == 0:
        return err
    nxt = np.roll(ids, -1)
    alpha = np.mod(phi[nxt] - phi[ids], TWO_PI)
    cum = np.concatenate([[0.0], np.cumsum(gaps)])
    desired = cum[nxt] - cum[ids]
    desired[nxt <= ids] += cum[-1]
    err[ids] = math.pi - np.mod(math.pi - (alpha - desired), TWO_PI)
    return err


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(np.asarray(a, float).view(np.int64), np.asarray(b, float).view(np.int64))


EDGES = [0.0, -0.0, TWO_PI, -TWO_PI, 2 * TWO_PI, -2 * TWO_PI, math.pi, -math.pi, 3 * math.pi, 1e-300, -1e-300,
         5e-324, -5e-324, np.nextafter(TWO_PI, 0), np.nextafter(TWO_PI, 9), np.nextafter(-TWO_PI, 0),
         np.nextafter(-TWO_PI, -9), np.nextafter(2 * TWO_PI, 0), -1e-17, 1e300, -1e300, np.inf, -np.inf, np.nan]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(-3 * TWO_PI, 3 * TWO_PI), st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from(EDGES)), min_size=1, max_size=50))
def test_fast_mod_is_np_mod_bit_for_bit(values: list[float]) -> None:
    x = np.array(values, dtype=float)
    with np.errstate(invalid="ignore"):  # np.mod(inf) is NaN, and says so
        assert same_bits(_mod_two_pi(x), np.mod(x, TWO_PI))
        for v in x:  # alone, each value takes whichever path it takes
            assert same_bits(_mod_two_pi(np.array([v])), np.mod(np.array([v]), TWO_PI))
        assert same_bits(wrap_pi(x), math.pi - np.mod(math.pi - x, TWO_PI))


def test_fast_mod_on_many_angles() -> None:
    r = np.random.default_rng(0)
    x = np.concatenate([r.uniform(-TWO_PI, 2 * TWO_PI, 100_000), r.uniform(-1e-12, 1e-12, 1000),
                        TWO_PI + r.uniform(-1e-12, 1e-12, 1000), -TWO_PI + r.uniform(-1e-12, 1e-12, 1000)])
    assert same_bits(_mod_two_pi(x), np.mod(x, TWO_PI))
    assert _mod_two_pi(np.empty(0)).shape == (0,)


@pytest.mark.parametrize("seed", range(12))
def test_spacing_fast_path_is_the_plain_formula(seed: int) -> None:
    r = np.random.default_rng(seed)
    n = int(r.choice([1, 2, 3, 9, 100, 1000]))
    radii, gaps = SpiralFormation(50.0, 10.0).slots(n) if seed % 2 else uniform(n)
    pos = place(radii, gaps, offset_rad=float(r.uniform(-4, 4))) + r.normal(size=(n, 2)) * float(r.choice([0, 1e-3, 30]))
    if seed % 3 == 0:
        pos[r.integers(0, n, max(1, n // 10))] = [0.0, 0.0]  # on the target: atan2(±0, ±0)
    target = np.zeros(2)
    phi = libm.atan2(pos[:, 1], pos[:, 0])  # as the world computes angles (see world.libm)
    everyone = np.ones(n, dtype=bool)
    expected = plain_spacing(phi, gaps, everyone)
    assert same_bits(spacing_errors(pos, target, gaps), expected)
    assert same_bits(spacing_errors(pos, target, gaps, everyone), expected)
    some = r.random(n) < 0.7
    assert same_bits(spacing_errors(pos, target, gaps, some), plain_spacing(phi, gaps, some))


def record_all(m: Metrics) -> tuple:
    return (m.radial_error_max_m, m.spacing_error_max_rad, m.last_min_pair_distance_m, m.min_pair_distance_m,
            m.initial_min_pair_distance_m, m.order_ok, m.order_violations, m.order_violation_ticks,
            tuple(m.order_violation_onsets_s), m.converged_since_s, m.violation_started)


@pytest.mark.parametrize("n", [1, 2, 3, 9, 400])
def test_record_with_a_shared_geometry_is_record(n: int) -> None:
    r = np.random.default_rng(n)
    radii, gaps = uniform(n)
    perfect = place(radii, gaps)
    plain, shared, masked = Metrics(radii, gaps), Metrics(radii, gaps), Metrics(radii, gaps)
    alive = np.ones(n, dtype=bool)
    leaver = min(3, n - 1)  # with one robot: the ring empties, and fills again
    for k in range(60):
        pos = perfect * (1 + 0.05 * math.exp(-k / 10)) + r.normal(size=(n, 2)) * (0.5 if k < 30 else 1e-4)
        if k == 20 and n >= 3:
            pos[[1, 2]] = pos[[2, 1]]  # an order violation (one or two robots cannot break an order)
        if k == 40:
            alive[[leaver, n - 1]] = False  # robots leave ...
        if k == 50:
            alive[leaver] = True  # ... and one comes back
        target = np.array([0.01 * k, 0.0])
        live = None if alive.all() else alive.copy()
        plain.record(0.1 * k, pos, target, live)
        shared.record(0.1 * k, pos, target, live, geometry=sensing.geometry(pos, target, live))
        masked.record(0.1 * k, pos, target, alive.copy())  # an all-True mask is the same as None
        assert record_all(plain) == record_all(shared) == record_all(masked)
        rows = pos if live is None else pos[live]
        assert plain.last_min_pair_distance_m == min_pair_distance(rows)
    assert plain.order_violations >= 1 if n >= 3 else plain.order_violations == 0
