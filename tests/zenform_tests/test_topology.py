"""The launchers' swarms as data (`zenform.host.topology`): which roles, command lines, groups,
start and stop order, start-up waits and restart policies a scenario and flags give `zenform
run`, `zenform soak` and `zenform bench`, read without starting a process; and the order in
which a `Launcher` starts, checks and stops what is declared."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from protocol.errors import ZenformError
from zenform.cli import build_parser
from zenform.host.launcher import Launcher
from zenform.host.spawn import robot_args
from zenform.host.topology import (
    LEASE_MS,
    MAX_WORLD_RESTARTS,
    WORLD_PIPE,
    Ready,
    Restart,
    bare_topology,
    bench_topology,
    replay_topology,
    run_topology,
    soak_topology,
)

EP, PORT = "tcp/127.0.0.1:7500", 7500
HEAD = [sys.executable, "-m", "zenform"]


def _run(tmp_path: Path, **kw):
    return run_topology(scenario=Path("scenarios/uniform_circle.toml"), count=3, endpoint=EP, port=PORT,
                        swarm="s1", log_path=tmp_path / "u.mcap", summary_file=tmp_path / "summary.json",
                        start_timeout_s=60.0, **kw)


def _flags(argv, flag: str) -> list[str]:
    """The values after each `flag` in a command line."""
    argv = list(argv)
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == flag]


def test_run_by_default_the_world_is_the_router(tmp_path):
    t = _run(tmp_path)
    assert [r.name for r in t.roles] == ["world", "recorder", "robot-0", "robot-1", "robot-2"]
    world = t.role("world")
    assert world.argv[:5] == (*HEAD, "world", "scenarios/uniform_circle.toml")
    assert _flags(world.argv, "--listen") == [EP] and "--connect" not in world.argv
    assert world.ready == Ready(PORT, 30.0, name_exit=True)  # "the world exited at start-up (...)"
    assert world.capture_stdio and world.on_exit == "end" and world.restart == Restart()
    pipe = world.argv.index(WORLD_PIPE[0])
    assert world.argv[pipe:pipe + len(WORLD_PIPE)] == WORLD_PIPE
    assert "--wait-recorder" in world.argv
    assert _flags(world.argv, "--summary-json") == [str(tmp_path / "summary.json")]
    assert _flags(world.argv, "--start-timeout") == ["60.0"]
    assert "--resume" not in world.argv and "--timing-json" not in world.argv and "--relays" not in world.argv
    assert t.role("recorder").argv == (*HEAD, "record", "-o", str(tmp_path / "u.mcap"), "--connect", EP,
                                       "--swarm", "s1", "--lease-ms", str(LEASE_MS))
    for i in range(3):
        robot = t.role(f"robot-{i}")
        assert robot.argv == (*HEAD, "robot", "--id", str(i), "--connect", EP, "--swarm", "s1",
                              "--lease-ms", str(LEASE_MS))
        assert robot.group == "robots" and robot.on_exit == "warn" and robot.restart.when == "by-fault"
        assert robot_args(list(robot.argv)) == list(robot.argv[3:])  # forked from the fork server
    assert t.must_live() == ["recorder"]
    assert t.stop_order == (("robots", 5.0), ("relay", 5.0), ("recorder", 30.0), ("world", 5.0), ("router", 5.0))


def test_run_with_a_separate_router_a_relay_and_overrides(tmp_path):
    t = _run(tmp_path, separate_router=True, relay=True, overrides=["--robots", "3", "--seed", "4"],
             timing_json="t.json")
    assert [r.name for r in t.roles][:4] == ["router", "world", "recorder", "relay"]
    router = t.role("router")
    assert router.argv == (*HEAD, "router", "--listen", EP, "--swarm", "s1", "--lease-ms", str(LEASE_MS))
    assert router.ready == Ready(PORT, 10.0) and router.restart.when == "by-chaos"
    world = t.role("world")
    assert _flags(world.argv, "--connect") == [EP] and "--listen" not in world.argv and world.ready is None
    assert _flags(world.argv, "--robots") == ["3"] and _flags(world.argv, "--seed") == ["4"]
    assert _flags(world.argv, "--relays") == ["1"] and _flags(world.argv, "--timing-json") == ["t.json"]
    assert t.role("relay").argv[3:8] == ("relay", "--robots", "0-2", "--name", "local")
    assert t.must_live() == ["router", "recorder", "relay"]


def test_run_in_secure_mode_has_a_router_and_every_role_its_profile(tmp_path):
    t = _run(tmp_path, secure="sec")
    assert t.roles[0].name == "router"
    for role in t.roles:
        assert _flags(role.argv, "--secure") == ["sec"], role.name
    assert _flags(t.robot_argv(7), "--secure") == ["sec"] and t.babble_argv(1)[3:5] == ["babble", "--id"]


def test_a_restarted_world_resumes_and_records_to_its_own_file(tmp_path):
    t = _run(tmp_path, resume=tmp_path / "u.mcap", restart_world="on-failure")
    restart = t.role("world").restart
    assert restart == Restart("on-failure", MAX_WORLD_RESTARTS)
    assert _flags(t.role("world").argv, "--resume") == [str(tmp_path / "u.mcap")]
    assert restart.allows(1, 0) and restart.allows(-9, MAX_WORLD_RESTARTS - 1)
    assert not restart.allows(1, MAX_WORLD_RESTARTS)  # given up on
    assert not restart.allows(0, 0) and not restart.allows(2, 0)  # ended, or refused its input
    assert not Restart().allows(1, 0)


def test_soak_always_has_a_router_and_splits_its_recording(tmp_path):
    t = soak_topology(scenario=tmp_path / "s.toml", count=2, endpoint=EP, port=PORT, swarm="soak", log_path=tmp_path / "s.mcap",
                      summary_file=tmp_path / "summary.json", start_timeout_s=30.0, split_size=32_000_000)
    assert [r.name for r in t.roles] == ["router", "world", "recorder", "robot-0", "robot-1"]
    assert t.role("router").ready == Ready(PORT, 30.0)
    world = t.role("world")
    assert _flags(world.argv, "--connect") == [EP] and world.capture_stdio and WORLD_PIPE[2] in world.argv
    assert _flags(t.role("recorder").argv, "--split-size") == ["32000000"]
    unsplit = soak_topology(scenario=tmp_path / "s.toml", count=2, endpoint=EP, port=PORT, swarm="soak",
                            log_path=tmp_path / "s.mcap", summary_file=tmp_path / "summary.json",
                            start_timeout_s=30.0, split_size=None)
    assert "--split-size" not in unsplit.role("recorder").argv
    assert t.must_live() == ["router", "recorder"]


@pytest.mark.parametrize("record", [True, False])
def test_bench_the_world_is_the_router_and_the_recorder_is_optional(tmp_path, record):
    t = bench_topology(scenario=tmp_path / "b.toml", count=2, endpoint=EP, port=PORT, swarm="b",
                       timing_json=tmp_path / "t.json", log_path=tmp_path / "b.mcap" if record else None)
    assert [r.name for r in t.roles] == ["world", *(["recorder"] if record else []), "robot-0", "robot-1"]
    world = t.role("world")
    assert world.ready == Ready(PORT, 30.0) and not world.capture_stdio
    assert ("--wait-recorder" in world.argv) == record and "--progress" not in world.argv
    assert _flags(world.argv, "--start-timeout") == ["120"]
    assert t.stop_order[:2] == (("robots", 10.0), ("recorder", 60.0))


def test_bench_bare_loop_is_its_world_and_robots_stopped_as_the_projects(tmp_path):
    t = bare_topology(count=3, endpoint=EP, port=PORT, swarm="b", rounds=50, timing_json=tmp_path / "t.json")
    assert [r.name for r in t.roles] == ["world", "robot-0", "robot-1", "robot-2"]
    assert t.role("world").ready == Ready(PORT, 30.0) and t.role("world").on_exit == "end"
    assert t.must_live() == [] and t.stop_order[0] == ("robots", 10.0)
    for role in t.roles:  # the bare twin, never the project: nothing a fork server would take as a robot
        assert list(role.argv[:3]) == [sys.executable, "-m", "zenform.bench.bare"] and robot_args(list(role.argv)) is None
    assert _flags(t.role("world").argv, "--rounds") == ["50"] and _flags(t.role("robot-2").argv, "--id") == ["2"]


def test_bench_replay_waits_for_its_router_and_gives_the_recorder_time(tmp_path):
    t = replay_topology(endpoint=EP, port=PORT, swarm="s1", log=tmp_path / "a.mcap", out=tmp_path / "b.mcap",
                        stats_json=tmp_path / "st.json")
    assert [r.name for r in t.roles] == ["router", "recorder", "replay"]
    assert t.role("router").ready == Ready(PORT, 30.0) and t.must_live() == ["router", "recorder"]
    assert _flags(t.role("recorder").argv, "--swarm") == ["s1"] and "--max-speed" in t.role("replay").argv
    assert dict(t.stop_order)["recorder"] == 60.0


def test_every_declared_command_line_parses_as_its_verb(tmp_path):
    """What the topologies declare is what `zenform <verb>` accepts (no flag a verb does not have)."""
    parser = build_parser()
    tops = [_run(tmp_path, separate_router=True, relay=True, resume=tmp_path / "u.mcap", timing_json="t.json"),
            soak_topology(scenario=tmp_path / "s.toml", count=1, endpoint=EP, port=PORT, swarm="soak",
                          log_path=tmp_path / "s.mcap", summary_file=tmp_path / "x.json", start_timeout_s=30.0,
                          split_size=32_000_000),
            bench_topology(scenario=tmp_path / "b.toml", count=1, endpoint=EP, port=PORT, swarm="b",
                           timing_json=tmp_path / "t.json", log_path=tmp_path / "b.mcap"),
            replay_topology(endpoint=EP, port=PORT, swarm="s1", log=tmp_path / "a.mcap", out=tmp_path / "b.mcap",
                            stats_json=tmp_path / "st.json")]
    for t in tops:
        for role in t.roles:
            args = parser.parse_args(list(role.argv[3:]))
            assert args.verb == role.argv[3], role.name
        assert parser.parse_args(t.babble_argv(0)[3:]).verb == "babble"


def test_group_of_a_child_a_fault_started(tmp_path):
    t = _run(tmp_path)
    assert t.group_of("robot-1") == "robots" and t.group_of("babbler-2") == "robots"
    assert t.group_of("world") == "world" and t.group_of("router") is None and not t.has("router")


class _Proc:
    def __init__(self, name: str, log: list) -> None:
        self.name, self.log, self.code = name, log, None
        self.pid = 10**9  # no such process: the thaw's SIGCONT finds nothing

    def poll(self):
        return self.code


class _Children:
    """What `Launcher` uses of `Children`, recording the calls instead of starting processes."""

    logdir = Path("/nonexistent")

    def __init__(self) -> None:
        self.procs: dict = {}
        self.calls: list = []

    def start(self, name, argv, capture_stdio=False):
        self.calls.append(("start", name, capture_stdio))
        self.procs[name] = _Proc(name, self.calls)
        return self.procs[name]

    def stop(self, names, timeout_s):
        self.calls.append(("stop", sorted(names), timeout_s))

    def last_line(self, name):
        return f"{name} said goodbye"

    def close(self):
        self.calls.append(("close",))


def test_launcher_starts_groups_in_declared_order_and_stops_in_stop_order(tmp_path):
    t = soak_topology(scenario=tmp_path / "s.toml", count=2, endpoint=EP, port=PORT, swarm="soak", log_path=tmp_path / "s.mcap",
                      summary_file=tmp_path / "x.json", start_timeout_s=30.0, split_size=None)
    # No start-up wait here: the router's is a real port's (tests/integration cover it).
    t = type(t)(t.endpoint, t.port, t.swarm, t.link, tuple(type(r)(**{**r.__dict__, "ready": None}) for r in t.roles),
                t.stop_order)
    children = _Children()
    launcher = Launcher(t, children)
    launcher.start("robots", "world")  # the declaration's order, not the call's
    assert children.calls == [("start", "world", True), ("start", "robot-0", False), ("start", "robot-1", False)]
    launcher.start("router", "recorder")
    launcher.check()
    children.start("babbler-1", ["x"])
    children.procs["recorder"].code = 1
    with pytest.raises(ZenformError, match=r"^the recorder exited \(recorder said goodbye\); logs in /nonexistent$"):
        launcher.check()
    children.procs["router"].code = -9
    with pytest.raises(ZenformError, match="the router exited"):
        launcher.check()
    launcher.check(skip=("router", "recorder"))  # a router being restarted
    children.calls.clear()
    launcher.stop({"world": lambda: children.calls.append(("release world",))})
    assert children.calls == [("stop", ["babbler-1", "robot-0", "robot-1"], 5.0), ("stop", [], 5.0),
                              ("stop", ["recorder"], 30.0), ("release world",), ("stop", ["world"], 5.0),
                              ("stop", ["router"], 5.0), ("close",)]
