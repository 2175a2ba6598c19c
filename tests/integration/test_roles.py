"""The roles started by hand, as the README shows: router, recorder, world, robots (any start order)."""

from __future__ import annotations

import json

import pytest

from protocol import Keys
from tests.conftest import SCENARIOS, free_port, processes_matching
from tests.integration.mcaplog import read_log

pytestmark = pytest.mark.integration


def test_roles_by_hand_robots_first(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm]
    # Robots and world first: clients wait for a router that is not there yet.
    robots = [procs.start("robot", "--id", str(i), *common, name=f"robot{i}") for i in range(4)]
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), *common, "--robots", "4",
                        "--duration", "2", "--wait-recorder", "--summary-json", str(tmp_path / "s.json"),
                        name="world")
    procs.start("router", "--listen", endpoint, name="router")
    recorder = procs.start("record", *common, "-o", str(tmp_path / "by-hand.mcap"), name="recorder")
    assert world.wait(120) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["robots"] == 4 and summary["ticks"] == 200 and summary["deadline_misses"] == 0
    for r in robots:
        assert procs.stop(r) == 0
    assert procs.stop(recorder) == 0
    log = read_log(tmp_path / "by-hand.mcap")
    keys = Keys(swarm)
    assert len(log[keys.world_state]) == 201
    assert all(len(log[keys.cmd(i)]) == 200 for i in range(4))
    for p in procs.procs:
        procs.stop(p)
    assert not processes_matching(swarm)


def test_world_gives_up_when_robots_never_come(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs.start("router", "--listen", endpoint, name="router")
    res = procs.run("world", str(SCENARIOS / "uniform_circle.toml"), "--connect", endpoint, "--swarm", swarm,
                    "--start-timeout", "2", timeout=60)
    assert res.returncode == 1
    assert "robots 0, 1, 2" in res.stderr and "did not come up within 2 s" in res.stderr
    assert "Traceback" not in res.stderr
