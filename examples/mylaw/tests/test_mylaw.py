"""mylaw's own tests, through zenform's pytest plugin (the `zenform_swarm` fixture comes from
zenform's `pytest11` entry point: there is no conftest here). In process (`mode="exact"`, the
default: seconds) and as real processes (`mode="processes"`: a real swarm over Zenoh)."""

from __future__ import annotations

import pytest

from zenform.testing import SwarmError, delay, drop, freeze, restart

RING = "scenarios/ring.toml"


def test_my_law_survives_delay(zenform_swarm):
    run = zenform_swarm(RING, law="mylaw:make", faults=[delay(ms=80, links=0.3)], robots=12)
    assert run.converged_within(40.0) and run.order_violations == 0
    assert run.no_law_failures()


def test_it_reconverges_after_a_restart_and_lossy_links(zenform_swarm):
    """A robot's process restarted at 15 s (its law starts afresh), under 20 % sensing loss."""
    run = zenform_swarm(RING, faults=[restart([2], at_s=15.0), drop(0.2)], duration_s=60.0)
    assert run.converged_within(60.0) and run.kept_order()
    assert run.errors_below(radial_m=0.1, spacing_rad=1e-3)


def test_bad_params_are_refused_in_one_line(zenform_swarm):
    with pytest.raises(SwarmError, match=r"control\.params: law 'mylaw:make' refused its params: k must be a "
                                         r"number > 0, got -1$"):
        zenform_swarm(RING, params={"k": -1})


def test_a_freeze_needs_real_processes(zenform_swarm):
    with pytest.raises(SwarmError, match=r"mode=\"exact\" cannot run a freeze fault.*mode=\"processes\""):
        zenform_swarm(RING, faults=[freeze([1], start_s=2.0, end_s=4.0)])


def test_real_processes_give_the_figures_of_the_run_in_process(zenform_swarm):
    """A lockstep swarm of real processes over Zenoh, under sensing delay and loss: its figures
    are bit for bit those of the same swarm in process, and its MCAP log is kept."""
    faults = [delay(ms=50, links=0.5), drop(0.1)]
    real = zenform_swarm(RING, robots=6, duration_s=12.0, faults=faults, mode="processes")
    here = zenform_swarm(RING, robots=6, duration_s=12.0, faults=faults)
    for figure in ("radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m", "order_violations",
                   "convergence_time_s"):
        assert getattr(real, figure) == getattr(here, figure), figure
    assert real.converged_within(12.0) and real.kept_order() and real.no_law_failures()
    assert real.no_deadline_misses()
    assert real.log_path is not None and real.log_path.stat().st_size > 0


def test_a_realtime_swarm_rides_out_a_frozen_robot(zenform_swarm):
    """Realtime, robot 1's process stopped (SIGSTOP) for 2 s: the world counts its missed
    deadlines, the law never fails, and the others keep the ring's order."""
    run = zenform_swarm(RING, robots=6, duration_s=8.0, realtime=True, mode="processes",
                        faults=[freeze([1], start_s=2.0, end_s=4.0)])
    assert run.no_law_failures() and run.kept_order()
    assert run.deadline_misses > 0
    assert run.radial_error_max_m is not None and run.radial_error_max_m < 50.0  # moved in from the start
