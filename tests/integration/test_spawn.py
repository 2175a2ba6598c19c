"""Robots forked from the fork server (`zenform.host.spawn`) behave as exec'd `zenform robot`s do:
exit codes, their own process group, the RobotReport `zenform chaos` finds them by, signals, and
no process outlives a launcher that is SIGKILLed."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest

from protocol.errors import BadInput
from tests.conftest import forked_robots, free_port, processes_matching, wait_until
from zenform.host.children import wait_for_port, zenform_argv
from zenform.host.spawn import ForkedProcess, ForkingChildren, robot_args

pytestmark = pytest.mark.integration


def _state(pid: int) -> str:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]


def test_a_forked_robot_is_a_robot_process_of_its_own(procs, tmp_path, swarm, monkeypatch):
    monkeypatch.delenv("ZENFORM_SPAWN", raising=False)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = procs.start("router", "--listen", endpoint, name="router")
    children = ForkingChildren(tmp_path / "logs")
    try:
        children.prestart()
        bad = children.start("bad", zenform_argv("robot", "--id", "x"))
        assert isinstance(bad, ForkedProcess)
        assert bad.wait(60) == 2  # argparse's exit code, as `zenform robot --id x`
        assert "argument --id: expected a whole number" in (tmp_path / "logs" / "bad.log").read_text()

        # Up before the robot: a robot still waiting for its router when SIGTERM comes exits 143, not 0
        # (the fork server, which no longer imports the CLI, can be ready before a loaded router is).
        wait_for_port(port, router, 120)
        net = ["--connect", endpoint, "--swarm", swarm]
        robot = children.start("robot-3", zenform_argv("robot", "--id", "3", *net))
        assert os.getpgid(robot.pid) == robot.pid and os.getsid(robot.pid) == robot.pid
        assert robot.poll() is None and robot.returncode is None
        with pytest.raises(subprocess.TimeoutExpired):
            robot.wait(0.1)
        # Chaos finds it by the report it answers (slot, pid, host, supervised), not by its command line.
        from protocol import Keys, open_session, zenoh_config
        from protocol.bus import ZenohBus
        from zenform.host.faults import LocalRobots

        with ZenohBus(open_session(zenoh_config(mode="client", connect=[endpoint]))) as bus:
            local = LocalRobots(swarm, [], bus=bus)
            assert wait_until(lambda: (local.find(3), local.directory.ask(3), local.directory.local(3))[2], 30)
            assert [(r.pid, r.supervised) for r in local.directory.local(3)] == [(robot.pid, True)]
            assert local.find(3) == []  # supervised: its launcher's to fault, not chaos's
        assert Keys(swarm).robot_report(3).endswith("/robot/3/process")
        # Its parent, the fork server, runs one thread: it has no Zenoh session (a session starts
        # threads), so what it forks is a process with none, never a copy of a live one.
        server = int(Path(f"/proc/{robot.pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        assert server != os.getpid() and "multiprocessing.forkserver" in Path(f"/proc/{server}/cmdline").read_text()
        assert os.listdir(f"/proc/{server}/task") == [str(server)]
        status = Path(f"/proc/{robot.pid}/status").read_text()
        assert "SigBlk:\t0000000000000000" in status  # the launcher's blocked SIGINT/SIGTERM are not inherited
        os.killpg(robot.pid, signal.SIGSTOP)
        assert wait_until(lambda: _state(robot.pid) == "T", 5)
        os.killpg(robot.pid, signal.SIGCONT)
        assert wait_until(lambda: _state(robot.pid) != "T", 5)
        os.killpg(robot.pid, signal.SIGTERM)
        assert robot.wait(30) == 0  # a clean stop, as an exec'd robot's

        killed = children.start("robot-4", zenform_argv("robot", "--id", "4", *net))
        os.killpg(killed.pid, signal.SIGKILL)
        assert killed.wait(30) == -signal.SIGKILL  # negative: killed by that signal, as Popen says
    finally:
        children.close()
    assert not processes_matching(swarm)


def test_only_robot_command_lines_are_forked(tmp_path, monkeypatch):
    assert robot_args(zenform_argv("robot", "--id", "1")) == ["robot", "--id", "1"]
    assert robot_args(zenform_argv("router", "--listen", "tcp/127.0.0.1:1")) is None
    monkeypatch.setenv("ZENFORM_SPAWN", "exec")
    assert not ForkingChildren(tmp_path / "a").fork
    monkeypatch.setenv("ZENFORM_SPAWN", "vfork")
    with pytest.raises(BadInput, match="ZENFORM_SPAWN='vfork': expected one of forkserver, exec"):
        ForkingChildren(tmp_path / "b")


@pytest.mark.parametrize("mode", ["forkserver", "exec"])
def test_robots_do_not_outlive_a_supervisor_killed_by_sigkill(procs, tmp_path, swarm, monkeypatch, mode):
    monkeypatch.setenv("ZENFORM_SPAWN", mode)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs.start("router", "--listen", endpoint, name="router")
    sup = procs.start("robots", "--ids", "0-3", "--connect", endpoint, "--swarm", swarm, "--log-dir",
                      str(tmp_path / "rl"), name="robots")

    def robots() -> list[int]:
        """The supervisor's live robots: exec'd ones by their command line, forked ones (which keep
        the fork server's) as the fork server's children, by their log file."""
        if mode == "exec":
            return [int(ln.split()[0]) for ln in processes_matching(swarm) if " robot --id " in ln]
        return list(forked_robots(sup.pid).values())

    def alive(pid: int) -> bool:
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
        except OSError:
            return False

    assert wait_until(lambda: len(robots()) == 4, 60), processes_matching(swarm)
    pids = robots()
    os.kill(sup.pid, signal.SIGKILL)  # no teardown of its own: only PR_SET_PDEATHSIG is left
    assert wait_until(lambda: not any(alive(pid) for pid in pids), 15), [pid for pid in pids if alive(pid)]


def test_a_fork_request_that_fails_reads_as_a_robot_that_failed_at_start(tmp_path, monkeypatch):
    import zenform.host.spawn as spawn

    def broken():
        raise OSError("no fork server here")

    monkeypatch.setattr(spawn, "_forkserver", broken)
    children = ForkingChildren(tmp_path / "logs")
    children.fork = True
    proc = children.start("robot-0", zenform_argv("robot", "--id", "0"))
    assert proc.wait(10) == 1 and proc.poll() == 1 and proc.returncode == 1
    with pytest.raises(ProcessLookupError):
        proc.pid  # noqa: B018 - what os.killpg says of a process that is gone
    assert "the fork server did not start this robot: no fork server here" in children.last_line("robot-0")
    children.close()  # stops nothing, raises nothing
