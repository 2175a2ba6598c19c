"""The roles started by hand, as the README shows: router, recorder, world, robots (any start order);
what each says while it waits for its router, and how it stops then; replay --into-world's end."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from protocol import Cmd, Keys
from tests.conftest import SCENARIOS, free_port, processes_matching, wait_until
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


# Every verb that connects to a router, as a user would start it: {tmp} and {log} are filled in.
WAITING_ROLES = {
    "world": ["world", str(SCENARIOS / "uniform_circle.toml")],
    "robot": ["robot", "--id", "0"],
    "robot --join": ["robot", "--join"],
    "robots": ["robots", "--ids", "0-1", "--relay", "--log-dir", "{tmp}/robots-logs"],
    "relay": ["relay", "--robots", "0-1"],
    "record": ["record", "-o", "{tmp}/never.mcap"],
    "monitor": ["monitor", "--plain"],
    "chaos": ["chaos", "--noise", "0.1", "--for", "1s"],
    "babble": ["babble", "--id", "0"],
    "replay": ["replay", "{log}"],
    "replay --into-world": ["replay", "{log}", "--into-world"],
}


def _small_log(path: Path, swarm: str) -> Path:
    """A log of two robots' commands for five ticks: enough for both kinds of replay."""
    from zenform.logs.recorder import McapLog

    log = McapLog(path, {"swarm": swarm})
    keys = Keys(swarm)
    for tick in range(5):
        for rid in range(2):
            log.write(keys.cmd(rid), Cmd(tick, tick * 10_000_000, (0.1, 0.2), f"{rid}.0").encode(),
                      1_000_000_000 + tick * 10_000_000 + rid)
    log.close()
    return path


def _text(p) -> str:
    p.log_file.flush()
    return Path(p.log_file.name).read_text(errors="replace")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_every_role_says_it_waits_for_its_router_and_stops_at_once_on_a_signal(procs, tmp_path, swarm, sig):
    """Nobody listens at the endpoint: each role says so once, and a signal stops it with 128 + signum."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = _small_log(tmp_path / "small.mcap", swarm)
    running = {}
    for role, argv in WAITING_ROLES.items():  # all at once: the test waits for the slowest, not the sum
        args = [a.format(tmp=tmp_path, log=log) for a in argv]
        running[role] = procs.start(*args, "--connect", endpoint, "--swarm", swarm, name=role.replace(" ", ""))
    said = f"waiting for a router at {endpoint} …"
    for role, p in running.items():
        assert wait_until(lambda p=p: said in _text(p) or p.poll() is not None, 60), (role, _text(p))
        assert p.poll() is None, (role, p.returncode, _text(p))
    for p in running.values():
        os.kill(p.pid, sig)  # the process itself, as `docker stop` or `kill` does
    for role, p in running.items():
        try:
            code = p.wait(10)
        except Exception:
            pytest.fail(f"{role} did not stop on {sig.name}: {_text(p)}")
        text = _text(p)
        lines = text.strip().splitlines()
        assert code == 128 + sig, (role, code, text)
        assert "Traceback" not in text, (role, text)
        assert text.count(said) == 1, (role, text)  # once, not once a retry
        assert f"stopped {'3 processes ' if role == 'robots' else ''}by {sig.name} while" in lines[-1], (role, text)
        assert "waiting for a router" in lines[-1] or "waited for a router" in lines[-1], (role, text)
    for robot_log in (tmp_path / "robots-logs").glob("*.log"):  # the supervisor's robots and relay
        text = robot_log.read_text()  # (one that started late may be stopped before its own 1 s notice)
        assert "stopped by SIGTERM while waiting for a router" in text and "Traceback" not in text, text
    assert not (tmp_path / "never.mcap").exists()  # the recorder had not begun: no file to leave behind
    assert not processes_matching(swarm)


def test_a_role_that_waited_says_when_its_router_answers_and_then_works(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot = procs.start("robot", "--id", "0", "--connect", endpoint, "--swarm", swarm, name="robot")
    assert wait_until(lambda: f"waiting for a router at {endpoint}" in _text(robot), 60), _text(robot)
    procs.start("router", "--listen", endpoint, name="router")
    assert wait_until(lambda: "a router answered after" in _text(robot), 60), _text(robot)
    assert procs.stop(robot) == 0  # running now: a signal is the ordinary way to stop it
    assert "Traceback" not in _text(robot)


def test_a_connect_timeout_still_ends_in_its_own_line(procs, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    res = procs.run("record", "-o", "never.mcap", "--connect", endpoint, "--swarm", swarm,
                    "--connect-timeout", "3", timeout=60)
    assert res.returncode == 1, res.stderr
    assert res.stderr.strip().splitlines() == [f"zenform: error: no router answered at {endpoint} within 3 s"]


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    """A real 1 s lockstep run of 3 robots, to replay into a world."""
    from tests.conftest import Procs

    tmp = tmp_path_factory.mktemp("short")
    ps = Procs(tmp)
    try:
        swarm = "short" + str(free_port())
        res = ps.run("run", str(SCENARIOS / "uniform_circle.toml"), "--robots", "3", "--duration", "1",
                     "--out", str(tmp / "out"), "--summary-json", str(tmp / "s.json"), "--swarm", swarm, "--quiet")
        assert res.returncode == 0, res.stderr
        yield Path(json.loads((tmp / "s.json").read_text())["log_path"]), swarm
    finally:
        ps.cleanup()


@pytest.mark.parametrize(("duration", "why"), [("1", "the world's run ended"),
                                               ("30", "the log's commands are used up")])
def test_replay_into_world_stops_by_itself(procs, short_log, swarm, duration, why):
    """The puppets stop at the world's run_end (the same run again), or once the log has no more commands
    (a world that runs longer than the log), and print their counts."""
    log, log_swarm = short_log
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs.start("router", "--listen", endpoint, name="router")
    puppets = procs.start("replay", str(log), "--into-world", "--connect", endpoint, name="puppets")
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), "--robots", "3", "--duration", duration,
                        "--connect", endpoint, "--swarm", log_swarm, name="world")
    assert puppets.wait(120) == 0, _text(puppets)
    last = _text(puppets).strip().splitlines()[-1]
    assert last.startswith("answered ") and f"({why})" in last, last
    answered = int(last.split()[1])
    if duration == "1":
        assert world.wait(30) == 0, _text(world)
        assert answered == 3 * 100  # every tick of every robot, from the log
    else:
        assert answered == 3 * 100 and world.poll() is None  # the world goes on without them
        procs.stop(world)
