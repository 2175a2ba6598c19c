"""What the law survives under link faults and what it does not, as figures of `reference_run` (the
world's physics, its fault-emulating links and each robot's law in one process: bit for bit a
lockstep `zenform run`, tests/integration/test_run.py). Moved from tests/integration/test_faults.py,
where each was a whole `zenform run` of 20-30 s; the divergent delay case stays there too, as the
real run that warns on stderr before anything starts and logs the divergence."""

from __future__ import annotations

import pytest

from tests.conftest import SCENARIOS
from world import load_scenario, reference_run
from world.scenario.faultplan import delay_margin_warnings

DELAY = """
[[faults]]
kind = "delay"
delay_ms = {ms}
start_s = 0.0
"""

pytestmark = pytest.mark.slow  # whole runs of 10-40 s of sim time: `make test`, not `make check`


def edited(tmp, source: str, *replacements: tuple[str, str], append: str = ""):
    text = (SCENARIOS / source).read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp / source
    path.write_text(text + append)
    return load_scenario(path)


@pytest.mark.parametrize(("ms", "k", "diverges"), [(300, 1.0, False), (450, 1.0, True), (450, 0.5, False)])
def test_delay_margin(tmp_path, ms, k, diverges):
    sc = edited(tmp_path, "uniform_circle.toml", ("duration_s = 10.0", "duration_s = 30.0"),
                ("k_r = 1.0\nk_theta = 1.0", f"k_r = {k}\nk_theta = {k}"), append=DELAY.format(ms=ms))
    warnings = delay_margin_warnings(sc.faults, sc.control.k_r, sc.control.k_theta)  # what `zenform run` prints
    summary, sim = reference_run(sc)
    assert sim.state.k == 3000
    if diverges:
        assert any("outside the margin k·delay < 0.36" in w for w in warnings), warnings
        assert sim.monitors.divergence_events >= 1
    else:
        assert warnings == []
        assert sim.monitors.divergence_events == 0
        assert summary["radial_error_max_m"] <= 0.07 and summary["spacing_error_max_rad"] <= 0.1, summary
        assert summary["order_violations"] == 0


@pytest.mark.parametrize(("k_w", "violations"), [("0.0", 1), ("0.5", 0)])
def test_order_counterexample_needs_damping(tmp_path, k_w, violations):
    sc = edited(tmp_path, "order_counterexample.toml", ("k_w = 0.0", f"k_w = {k_w}"))
    summary, sim = reference_run(sc)
    assert summary["order_violations"] == violations
    assert sim.state.k == sc.ticks


def test_the_order_violation_is_one_event_of_the_world_as_in_its_summary(tmp_path):
    """What test_faults.py also checked on the real log: the world emits one order_violation event
    for the one violation its summary counts (the real WorldNode and robots, over the memory bus)."""
    from tests.memswarm import MemorySwarm

    sc = edited(tmp_path, "order_counterexample.toml", ("k_w = 0.0", "k_w = 0.0"))
    swarm = MemorySwarm(sc)
    for i in range(sc.count):
        swarm.robot(i)
    summary = swarm.run()
    assert summary["order_violations"] == 1 == len(swarm.events("order_violation"))
    assert summary == {**summary, **reference_run(sc)[0]}  # and the same figures as in one process
