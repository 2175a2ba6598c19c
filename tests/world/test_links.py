"""Link and sensor fault emulation: whole-tick delays, losses, copies, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from world.model.links import LinkEmulator, apply_sensor_faults
from world.scenario.faultplan import Fault

TICK_HZ = 100.0


def emulator(*faults: Fault, n: int = 2, seed: int = 0) -> LinkEmulator:
    return LinkEmulator(list(faults), n, TICK_HZ, np.random.default_rng(seed))


def run(link: LinkEmulator, ticks: int, robot: int = 0, extra: int = 0) -> list[list[int]]:
    """Send message k at tick k for `ticks` ticks (then `extra` quiet ticks); what is due at each."""
    out = []
    for k in range(ticks + extra):
        if k < ticks:
            link.send(k, k / TICK_HZ, robot, k)
        out.append(link.due(k, robot))
    return out


def test_no_fault_delivers_at_the_tick_sent():
    link = emulator()
    assert run(link, 5) == [[0], [1], [2], [3], [4]]
    assert link.dropped == link.duplicated == 0


@pytest.mark.parametrize(("delay_ms", "ticks"), [(0.0, 0), (4.9, 0), (30.0, 3), (34.0, 3), (36.0, 4), (1000.0, 100)])
def test_delay_is_rounded_to_whole_ticks(delay_ms, ticks):
    link = emulator(Fault("delay", 0.0, delay_ms=delay_ms))
    link.send(7, 0.07, 0, "m")
    due = {k: link.due(k, 0) for k in range(7, 7 + ticks + 2)}
    assert {k: v for k, v in due.items() if v} == {7 + ticks: ["m"]}


def test_jitter_never_delivers_before_the_tick_sent():
    link = emulator(Fault("delay", 0.0, delay_ms=0.0, jitter_ms=50.0))
    arrivals = []
    for k in range(300):
        link.send(k, k / TICK_HZ, 0, k)
    for k in range(400):
        arrivals += [(k, m) for m in link.due(k, 0)]
    assert sorted(m for _, m in arrivals) == list(range(300))  # none lost
    assert all(k >= m for k, m in arrivals)
    assert any(k > m for k, m in arrivals)  # some really are late


def test_a_fault_acts_only_in_its_window_and_on_its_robots():
    link = emulator(Fault("drop", 0.02, 0.05, robots=(1,), probability=1.0))
    assert run(link, 6, robot=0) == [[0], [1], [2], [3], [4], [5]]
    assert run(link, 6, robot=1) == [[0], [1], [], [], [], [5]]  # ticks 2-4: t in [0.02, 0.05)
    assert link.dropped == 3


def test_drop_probability_zero_and_one():
    never = emulator(Fault("drop", 0.0, probability=0.0))
    assert run(never, 50) == [[k] for k in range(50)]
    always = emulator(Fault("drop", 0.0, probability=1.0))
    assert run(always, 50) == [[]] * 50 and always.dropped == 50


def test_drop_rate_follows_the_probability():
    link = emulator(Fault("drop", 0.0, probability=0.3), seed=5)
    run(link, 20_000)
    assert link.dropped / 20_000 == pytest.approx(0.3, abs=0.015)


def burst_runs(due: list[list[int]]) -> list[int]:
    """Lengths of the runs of consecutive lost messages."""
    runs, current = [], 0
    for got in due:
        if got:
            if current:
                runs.append(current)
            current = 0
        else:
            current += 1
    return runs + ([current] if current else [])


def test_burst_loses_runs_of_the_mean_length():
    link = emulator(Fault("burst", 0.0, probability=0.05, burst_ticks=8.0), seed=2)
    runs = burst_runs(run(link, 40_000))
    assert len(runs) > 100
    assert np.mean(runs) == pytest.approx(8.0, rel=0.15)
    assert link.dropped == sum(runs)


def test_burst_of_one_tick_alternates_and_state_is_per_robot():
    link = emulator(Fault("burst", 0.0, probability=1.0, burst_ticks=1.0))
    assert run(link, 6, robot=0) == [[], [1], [], [3], [], [5]]  # enter, leave, enter, ...
    assert link.in_burst.tolist() == [False, False]
    link.send(6, 0.06, 1, "x")
    assert link.in_burst.tolist() == [False, True]  # robot 1's own burst, robot 0's untouched


def test_duplicate_delivers_twice_and_counts():
    link = emulator(Fault("duplicate", 0.0, probability=1.0))
    assert run(link, 3) == [[0, 0], [1, 1], [2, 2]]
    assert link.duplicated == 3


def test_delay_then_duplicate_delays_both_copies():
    link = emulator(Fault("delay", 0.0, delay_ms=20.0), Fault("duplicate", 0.0, probability=1.0))
    assert run(link, 2, extra=2) == [[], [], [0, 0], [1, 1]]


def test_a_dropped_message_is_not_duplicated():
    link = emulator(Fault("drop", 0.0, probability=1.0), Fault("duplicate", 0.0, probability=1.0))
    assert run(link, 3) == [[], [], []]
    assert link.dropped == 3 and link.duplicated == 0


def test_reorder_holds_a_message_one_tick_and_the_next_one_overtakes_it_in_time():
    # Message 0 is reordered (only fault window is tick 0): it arrives with message 1.
    link = emulator(Fault("reorder", 0.0, 0.01, probability=1.0))
    assert run(link, 3) == [[], [0, 1], [2]]  # same arrival tick: in sending order


def test_due_keeps_later_messages_and_clear_forgets_them():
    link = emulator(Fault("delay", 0.0, delay_ms=50.0))
    link.send(0, 0.0, 0, "a")
    link.send(0, 0.0, 1, "b")
    assert link.due(4, 0) == [] and link.due(5, 0) == ["a"] and link.due(6, 0) == []
    link.clear(1)
    assert link.due(10, 1) == []


def trace(link: LinkEmulator) -> list:
    return [run(link, 300, robot=r) for r in range(2)] + [link.dropped, link.duplicated]


PLAN = (Fault("delay", 0.0, delay_ms=30.0, jitter_ms=20.0), Fault("drop", 0.5, 2.0, probability=0.2),
        Fault("burst", 1.0, probability=0.1), Fault("duplicate", 0.0, robots=(1,), probability=0.3),
        Fault("reorder", 0.0, probability=0.2))


def test_the_same_seed_gives_the_same_deliveries():
    assert trace(emulator(*PLAN, seed=11)) == trace(emulator(*PLAN, seed=11))
    assert trace(emulator(*PLAN, seed=11)) != trace(emulator(*PLAN, seed=12))


def test_an_inactive_fault_draws_nothing():
    """One draw per active fault and message: a fault outside its window or on other robots
    leaves the random stream, hence every later delivery, as it was."""
    idle = [Fault("drop", 50.0, probability=1.0), Fault("delay", 0.0, robots=(5,), delay_ms=1.0, jitter_ms=9.0)]
    plain = trace(emulator(*PLAN, seed=3))
    assert trace(LinkEmulator([idle[0], *PLAN[:2], idle[1], *PLAN[2:]], 2, TICK_HZ, np.random.default_rng(3))) == plain


# --- sensor faults --------------------------------------------------------------------------


def measurements(n: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.ones((n, 4)), np.full((n, 4), 2.0), np.full((n, 4), 3.0)


def test_bias_shifts_positions_and_velocities_of_the_listed_robots():
    arrs = measurements()
    apply_sensor_faults([Fault("bias", 0.0, robots=(1,), bias_m=(0.5, -1.0), bias_mps=(0.0, 2.0))],
                        0.0, *arrs, np.random.default_rng(0))
    rel_t = arrs[0]
    assert rel_t[1].tolist() == [1.5, 0.0, 1.0, 3.0]
    assert rel_t[0].tolist() == rel_t[2].tolist() == [1.0] * 4
    assert arrs[2][1].tolist() == [3.5, 2.0, 3.0, 5.0]


@pytest.mark.parametrize(("side", "next_lost", "prev_lost"), [("next", True, False), ("prev", False, True),
                                                              ("both", True, True)])
def test_occlude_blanks_the_chosen_neighbour(side, next_lost, prev_lost):
    rel_t, rel_n, rel_p = measurements()
    apply_sensor_faults([Fault("occlude", 0.0, side=side)], 0.0, rel_t, rel_n, rel_p, np.random.default_rng(0))
    for arr, lost in ((rel_n, next_lost), (rel_p, prev_lost)):
        assert np.isnan(arr).all() if lost else not np.isnan(arr).any()
    assert not np.isnan(rel_t).any()


def test_noise_is_seeded_and_outside_its_window_does_nothing():
    noise = [Fault("noise", 1.0, 2.0, std_m=0.5, std_mps=0.1)]
    a, b, quiet = measurements(), measurements(), measurements()
    apply_sensor_faults(noise, 1.5, *a, np.random.default_rng(4))
    apply_sensor_faults(noise, 1.5, *b, np.random.default_rng(4))
    apply_sensor_faults(noise, 2.0, *quiet, np.random.default_rng(4))
    assert np.array_equal(np.stack(a), np.stack(b))
    assert np.array_equal(np.stack(quiet), np.stack(measurements()))
    assert not np.array_equal(a[0], measurements()[0]) and np.isfinite(a[0]).all()
