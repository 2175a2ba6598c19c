"""Roles for swarms across machines, on loopback: anonymous join, the robots supervisor, the
sensing relay, a router that goes away and comes back, and the bad input of each."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
from pathlib import Path

import pytest

from protocol import Keys
from tests.conftest import SCENARIOS, forked_robots, free_port, wait_until
from tests.integration.mcaplog import events, read_log

pytestmark = pytest.mark.integration


def realtime_scenario(tmp: Path, duration_s: float, tick_hz: int = 20) -> Path:
    text = (SCENARIOS / "uniform_circle.toml").read_text()
    text = text.replace('mode = "lockstep"', 'mode = "realtime"')
    text = re.sub(r"duration_s = [0-9.]+", f"duration_s = {duration_s}", text)
    text = re.sub(r"tick_hz = [0-9.]+", f"tick_hz = {tick_hz}", text)
    assert 'mode = "realtime"' in text and f"tick_hz = {tick_hz}" in text
    path = tmp / "realtime.toml"
    path.write_text(text)
    return path


def log_text(p) -> str:
    p.log_file.flush()
    return Path(p.log_file.name).read_text(errors="replace")


def joined_slot(p) -> int | None:
    m = re.search(r"joined as robot (\d+)", log_text(p))
    return int(m.group(1)) if m else None


def test_anonymous_robots_get_distinct_slots_and_a_newcomer_takes_a_freed_one(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, "--lease-ms", "1000", name="router")
    # Robots before their world: they ask for a slot until a world answers.
    joiners = [procs.start("robot", "--join", *common, name=f"joiner{k}") for k in range(9)]
    recorder = procs.start("record", *common, "-o", str(tmp_path / "join.mcap"), name="recorder")
    world = procs.start("world", str(realtime_scenario(tmp_path, 60.0)), *common, "--wait-recorder", "--progress",
                        "--summary-json", str(tmp_path / "s.json"), name="world")
    assert wait_until(lambda: all(joined_slot(p) is not None for p in joiners), 60)
    slots = sorted(joined_slot(p) for p in joiners)
    assert slots == list(range(9)), slots
    # Kill slot 4's robot once the run is under way (its first progress line): a robot gone
    # before the start is no loss to the world, it simply waits for a robot in that slot.
    assert wait_until(lambda: '"tick"' in log_text(world), 60), log_text(world)
    victim = next(p for p in joiners if joined_slot(p) == 4)
    os.killpg(victim.pid, signal.SIGKILL)
    newcomer = procs.start("robot", "--join", *common, name="newcomer")
    assert wait_until(lambda: joined_slot(newcomer) is not None, 30), log_text(newcomer)
    assert joined_slot(newcomer) == 4
    # The world grants the newcomer the slot's next incarnation; let it answer for a while.
    log = tmp_path / "join.mcap"
    procs.stop(world, 30)
    assert world.returncode == 0, log_text(world)
    procs.stop(newcomer)
    for p in joiners:
        procs.stop(p)
    assert procs.stop(recorder) == 0
    evs = events(read_log(log), swarm)
    ready = [(e.robot, e.data["inc"]) for e in evs if e.kind == "robot_ready"]
    assert {(i, f"{i}.0") for i in range(9)} <= set(ready), ready
    assert (4, "4.1") in ready, ready
    assert any(e.kind == "robot_lost" and e.robot == 4 for e in evs)
    assert any(e.kind == "robot_alive" and e.robot == 4 for e in evs)


def test_robots_supervisor_restarts_a_killed_robot_and_stops_all_on_sigint(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, name="router")
    sup = procs.start("robots", "--ids", "0-2", "--restart", "on-failure", "--log-dir", str(tmp_path / "rl"),
                      *common, name="robots")
    assert wait_until(lambda: len(forked_robots(sup.pid)) == 3, 30)
    first = forked_robots(sup.pid)
    os.kill(first["robot-1"], signal.SIGKILL)
    assert wait_until(lambda: "robot-1 restarted" in log_text(sup), 30), log_text(sup)
    assert wait_until(lambda: len(forked_robots(sup.pid)) == 3, 30)
    assert forked_robots(sup.pid)["robot-1"] != first["robot-1"]  # a new process for the slot
    # The restarted robot is a real robot again: a world takes it as slot 1.
    res = procs.run("world", str(SCENARIOS / "uniform_circle.toml"), *common, "--robots", "3", "--duration", "1",
                    timeout=120)
    assert res.returncode == 0, res.stderr
    os.killpg(sup.pid, signal.SIGINT)
    assert sup.wait(30) == 130
    assert "stopped 3 processes" in log_text(sup)
    seen = {*first.values(), *forked_robots(sup.pid).values()} if sup.poll() is None else set(first.values())
    assert wait_until(lambda: not [p for p in seen if Path(f"/proc/{p}").exists()], 10)


def test_sensing_relay_changes_nothing_but_who_computes_sensing(procs, tmp_path, swarm):
    def run(*extra: str) -> tuple[dict, dict[str, list[bytes]]]:
        out = tmp_path / ("relay" if extra else "plain")
        # Seeded drops and delays on the sensing links: the relay must replay their streams too.
        res = procs.run("run", str(SCENARIOS / "lossy_links.toml"), "--out", str(out), "--swarm", swarm, "--quiet",
                        "--duration", "3", "--summary-json", str(out / "s.json"), *extra)
        assert res.returncode == 0, res.stderr[-3000:]
        summary = json.loads((out / "s.json").read_text())
        return summary, read_log(Path(summary["log_path"]))

    plain, plain_log = run()
    relayed, relay_log = run("--relay")
    keys = Keys(swarm)
    for i in range(plain["robots"]):
        assert relay_log[keys.sense(i)] == plain_log[keys.sense(i)], f"robot {i}: sensing differs"
        assert relay_log[keys.cmd(i)] == plain_log[keys.cmd(i)], f"robot {i}: commands differ"
    assert relay_log[keys.world_state] == plain_log[keys.world_state]
    for key in ("radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m", "order_violations",
                "deadline_misses", "rejected_messages"):
        assert relayed[key] == plain[key], key
    relay_events = events(relay_log, swarm)
    world_end = next(e for e in relay_events if e.kind == "run_end")
    assert world_end.data["published"]["sense"] == 0  # the world sent no sensing itself
    relay_exit = next(e for e in relay_events if e.kind == "relay_exit")
    assert relay_exit.data["published"]["sense"] == len([p for i in range(plain["robots"])
                                                          for p in relay_log[keys.sense(i)]])


def test_a_router_that_goes_away_and_comes_back_is_reconnected_to(procs, tmp_path, swarm):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    router = procs.start("router", "--listen", endpoint, "--lease-ms", "1000", name="router")
    robots = procs.start("robots", "--count", "9", "--join", "--log-dir", str(tmp_path / "rl"), *common, name="robots")
    world = procs.start("world", str(realtime_scenario(tmp_path, 16.0)), *common, "--progress",
                        "--summary-json", str(tmp_path / "s.json"), name="world", stdout=None)

    def sim_time() -> float:
        lines = [ln for ln in log_text(world).splitlines() if ln.startswith('{"tick"')]
        return json.loads(lines[-1])["sim_time_s"] if lines else -1.0

    assert wait_until(lambda: sim_time() >= 2.0, 60)
    os.killpg(router.pid, signal.SIGKILL)
    router.wait()
    assert wait_until(lambda: sim_time() >= 4.0, 30)
    procs.start("router", "--listen", endpoint, "--lease-ms", "1000", name="router2")
    assert world.wait(60) == 0, log_text(world)
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["robots_lost"] == 9, s  # every robot was cut off with the router ...
    assert s["radial_error_max_m"] <= 0.1 and s["spacing_error_max_rad"] <= 0.1, s  # ... and came back
    assert s["order_violations"] == 0
    procs.stop(robots)


def test_start_after_some_robots_lets_the_others_join_later(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, name="router")
    first = [procs.start("robot", "--id", str(i), *common, name=f"r{i}") for i in range(2)]
    world = procs.start("world", str(realtime_scenario(tmp_path, 8.0)), *common, "--robots", "4",
                        "--start-after", "2", "--progress", "--summary-json", str(tmp_path / "s.json"),
                        name="world")
    assert wait_until(lambda: '{"tick"' in log_text(world), 60), log_text(world)
    later = [procs.start("robot", "--id", str(i), *common, name=f"r{i}") for i in (2, 3)]
    assert world.wait(60) == 0, log_text(world)
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["robots"] == 4 and s["order_violations"] == 0
    for p in first + later:
        assert procs.stop(p) == 0


# test_bad_arguments_of_the_host_roles: tests/zenform_tests/test_cli_errors.py (in-process).


def test_a_port_in_use_is_one_line(procs):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        res = procs.run("router", "--listen", f"tcp/127.0.0.1:{port}", timeout=60)
    assert res.returncode != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "zenform: error:" in lines[0] and str(port) in lines[0], res.stderr


@pytest.mark.parametrize("verb", [["world", "scenarios/uniform_circle.toml"], ["robot", "--id", "0"],
                                  ["record", "-o", "never.mcap"], ["robots", "--ids", "0-1"]])
def test_a_router_that_never_appears_with_a_timeout_set(procs, tmp_path, verb, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    res = procs.run(*verb, "--connect", endpoint, "--swarm", swarm, "--connect-timeout", "1",
                    *(["--log-dir", str(tmp_path / "rl")] if verb[0] == "robots" else []), timeout=60)
    assert res.returncode == 1, (res.returncode, res.stderr)
    lines = [ln for ln in res.stderr.strip().splitlines() if not ln.startswith("zenform robots:")]
    assert f"no router answered at {endpoint} within 1 s" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
    if verb[0] != "robots":
        assert len(lines) == 1, res.stderr
    assert not Path("never.mcap").exists()


# test_an_output_directory_that_is_a_file_is_one_line: tests/zenform_tests/test_cli_errors.py (in-process).
