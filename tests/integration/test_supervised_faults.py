"""Process faults carried out where the robot lives, on loopback: `zenform robots` supervisors
act on their own robots only (by slot, also for `--join`), an unsupervised robot kills itself,
chaos acts on its host's unsupervised robots and keeps what it starts only while the run lasts,
and a fault nobody can carry out is said so."""

from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import pytest

from tests.conftest import SCENARIOS, free_port, processes_matching, wait_until, zenform_children
from tests.integration.mcaplog import events, read_log
from tests.integration.test_hosts import log_text, realtime_scenario

pytestmark = pytest.mark.integration


def start_world(procs, tmp: Path, common: list[str], *extra: str, duration_s: float = 30.0, robots: int = 9,
                faults: str = ""):
    """A realtime world (20 Hz) with a recorder (and the scenario's `faults`, TOML); returns (world,
    log path, summary path)."""
    log, summary = tmp / "run.mcap", tmp / "summary.json"
    recorder = procs.start("record", *common, "-o", str(log), name="recorder")
    scenario = realtime_scenario(tmp, duration_s)
    scenario.write_text(scenario.read_text() + faults)
    world = procs.start("world", str(scenario), *common, "--robots", str(robots),
                        "--wait-recorder", "--progress", "--summary-json", str(summary), *extra, name="world")
    assert wait_until(lambda: '{"tick"' in log_text(world), 60), log_text(world)
    world.recorder = recorder  # type: ignore[attr-defined]
    return world, log, summary


def joined_slots(logs: Path, count: int) -> dict[int, int]:
    """joiner k -> the slot it joined, for those that have."""
    out = {}
    for k in range(count):
        p = logs / f"joiner-{k}.log"
        m = re.search(r"joined as robot (\d+)", p.read_text()) if p.exists() else None
        if m:
            out[k] = int(m.group(1))
    return out


def robot_reports(endpoint: str, swarm: str) -> list:
    """The RobotReports the swarm's robots answer a query with (what supervisors and chaos find them by)."""
    from protocol import Keys, open_session, zenoh_config
    from protocol.bus import ZenohBus
    from protocol.control import RobotReport

    found: list = []
    with ZenohBus(open_session(zenoh_config(mode="client", connect=[endpoint]))) as bus:
        def ask() -> bool:  # a just-connected session may not know the robots' queryables yet
            found[:] = sorted((RobotReport.decode(p) for _k, p in bus.query(Keys(swarm).robot_reports, 3.0, every_reply=True)),
                              key=lambda r: r.robot)
            return len(found) >= 3

        wait_until(ask, 30)
    return found


class EventWatch:
    """The swarm's events as they are put, live, in a client session of this test's own (in secure
    mode as the `operator`, who may watch everything): what a test waits for before it stops a world
    that was started with more time than it needs. Only a wait: what a test checks is read from the
    log afterwards, and a wait that never ends leaves the world its whole duration, as before."""

    def __init__(self, endpoint: str, swarm: str, secure: Path | None = None) -> None:
        from protocol import Keys, decode_event, open_session, zenoh_config
        from protocol.bus import ZenohBus

        profile = None
        if secure is not None:
            from protocol.secure import SecureProfile

            profile = SecureProfile.load(secure, "operator", swarm)
        self.events: list = []
        self.bus = ZenohBus(open_session(zenoh_config(mode="client", connect=[endpoint], connect_timeout_ms=60_000,
                                                      secure=profile), secure=profile is not None))
        self.bus.subscribe_typed(Keys(swarm).events, decode_event, lambda k, ev: self.events.append(ev),
                                 lambda k, error: None)
        self.closed = False

    def wait(self, predicate, timeout: float = 60) -> bool:
        """Whether `predicate(events so far)` came true within `timeout` s."""
        return wait_until(lambda: predicate(list(self.events)), timeout, interval=0.1)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.bus.close()


@pytest.fixture
def watch_events(procs):
    """EventWatch(endpoint, swarm[, secure]) for a test, each closed at its end whatever happens (before
    its processes are stopped)."""
    opened: list[EventWatch] = []

    def watch(*args, **kwargs) -> EventWatch:
        opened.append(EventWatch(*args, **kwargs))
        return opened[-1]

    yield watch
    for w in opened:
        w.close()


def sim_time_s(world) -> float:
    """How far the world's run has got (s of sim time), from its last progress line."""
    lines = re.findall(r'^\{"tick".*$', log_text(world), re.M)
    return json.loads(lines[-1])["sim_time_s"] if lines else 0.0


def of_kind(evs: list, kind: str, robot: int | None = None) -> list:
    return [e for e in evs if e.kind == kind and (robot is None or e.robot == robot)]


# After the last event a test waits for, the world runs this long more before it is stopped: two
# leases, in which a second loss, a second incarnation or a second acknowledgement would still show.
SETTLE_S = 2.0


# The realtime circle (realtime_scenario, 20 Hz) has converged by then, with a margin (its radial
# error is 0.07 m at 10 s and 0.0008 m at 15 s in the reference run, seed 1): a world whose summary's
# safety and order are checked runs at least this long.
CONVERGED_S = 15.0


def stop_world(procs, world) -> int:
    """After SETTLE_S, SIGTERM: the world ends its run at its next tick, writes its summary and exits
    0 (or has already ended, at its duration); its exit code."""
    time.sleep(SETTLE_S)
    return procs.stop(world, timeout=60)


def end_run_early(run) -> None:
    """After SETTLE_S, SIGTERM the world of a `zenform run` (its child, in a process group of its
    own): it ends its run at its next tick, writes its summary and says it has finished, as at the
    end of its duration, and the run stops its swarm and exits as it then does. (SIGTERM to the run
    itself would be an interrupted run, exit code 130.)"""
    time.sleep(SETTLE_S)
    world = zenform_children(run.pid).get("world")
    if world is not None:
        try:
            os.killpg(world, signal.SIGTERM)
        except ProcessLookupError:
            pass  # gone already: the run is ending at its own duration


def chaos(procs, common: list[str], *args: str):
    res = procs.run("chaos", *common, "--timeout", "30", *args, timeout=120)
    assert res.returncode == 0, res.stderr
    return res.stdout


def logged_events(procs, world, log: Path, swarm: str) -> list:
    """The run's events, once the recorder has closed its file."""
    assert procs.stop(world.recorder) == 0
    return events(read_log(log), swarm)


def test_each_supervisor_acts_on_its_own_robots_only(procs, tmp_path, swarm, watch_events):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, name="router")
    sup = {h: procs.start("robots", "--ids", ids, "--restart", "on-failure", "--log-dir", str(tmp_path / h),
                          *common, name=f"robots-{h}") for h, ids in (("b", "0-4"), ("c", "5-8"))}
    watch = watch_events(endpoint, swarm)
    world, log, summary = start_world(procs, tmp_path, common, duration_s=60.0)
    out = chaos(procs, common, "--kill", "6")
    assert re.search(rf"fault_start kill robot 6: SIGKILL by zenform robots pid {sup['c'].pid}\b", out), out
    out = chaos(procs, common, "--freeze", "1", "--for", "1s")
    assert re.search(rf"fault_start freeze robot 1: SIGSTOP by zenform robots pid {sup['b'].pid}\b", out), out
    assert re.search(rf"fault_end freeze robot 1: SIGCONT by zenform robots pid {sup['b'].pid}\b", out), out
    # Stopped once the new robot 6 is ready and the freeze is over, and not before the swarm has had
    # the time to converge (the circle's, 10-12 s): its safety and order are checked over the whole
    # reaction to the faults.
    watch.wait(lambda evs: len(of_kind(evs, "robot_ready", 6)) >= 2 and len(of_kind(evs, "fault_carried_out")) >= 3)
    wait_until(lambda: sim_time_s(world) >= CONVERGED_S, 60, interval=0.2)
    watch.close()
    assert stop_world(procs, world) == 0, log_text(world)
    assert "robot-6 exited with code -9; restarting" in log_text(sup["c"]), log_text(sup["c"])
    evs = logged_events(procs, world, log, swarm)
    done = [(e.data["fault_kind"], e.data["phase"], e.robot, e.data["by"]) for e in evs
            if e.kind == "fault_carried_out"]
    # Each robot's share once, by the supervisor that has it.
    assert sorted(done) == sorted([("kill", "start", 6, f"zenform robots pid {sup['c'].pid}"),
                                   ("freeze", "start", 1, f"zenform robots pid {sup['b'].pid}"),
                                   ("freeze", "end", 1, f"zenform robots pid {sup['b'].pid}")]), done
    assert not [e for e in evs if e.kind == "fault_unhandled"]
    lost = [e.robot for e in evs if e.kind == "robot_lost"]
    assert 6 in lost and lost.count(6) == 1
    incs = [e.data["inc"] for e in evs if e.kind == "robot_ready" and e.robot == 6]
    assert len(incs) == 2 and incs[0] != incs[1], incs  # the supervisor's new process took the slot
    s = json.loads(summary.read_text())
    assert s["safety_violations"] == 0 and s["order_violations"] == 0, s


def test_a_joined_robot_is_restarted_by_its_slot(procs, tmp_path, swarm, watch_events):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, name="router")
    sup = procs.start("robots", "--count", "4", "--join", "--log-dir", str(tmp_path / "j"), *common, name="robots")
    watch = watch_events(endpoint, swarm)
    world, log, _summary = start_world(procs, tmp_path, common, duration_s=60.0, robots=4)
    logs = tmp_path / "j"
    assert wait_until(lambda: len(joined_slots(logs, 4)) == 4, 60), joined_slots(logs, 4)
    k, slot = 2, joined_slots(logs, 4)[2]
    out = chaos(procs, common, "--restart", str(slot))
    assert re.search(rf"fault_start restart robot {slot}: killed and started anew by zenform robots pid {sup.pid}",
                     out), out
    watch.wait(lambda evs: len(of_kind(evs, "robot_ready")) >= 5
               and (logs / f"joiner-{k}.log").read_text().count("joined as robot") >= 2)
    watch.close()
    assert stop_world(procs, world) == 0, log_text(world)
    evs = logged_events(procs, world, log, swarm)
    done = [e for e in evs if e.kind == "fault_carried_out"]
    assert [(e.robot, e.data["action"]) for e in done] == [(slot, "killed and started anew")]
    ready = [e for e in evs if e.kind == "robot_ready"]
    assert len(ready) == 5 and sorted({e.robot for e in ready}) == [0, 1, 2, 3]  # the new joiner took a slot
    assert (logs / f"joiner-{k}.log").read_text().count("joined as robot") == 2


def test_unsupervised_robots_chaos_fallback_and_no_orphan(procs, tmp_path, swarm, watch_events):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, name="router")
    robots = [procs.start("robot", "--id", str(i), *common, name=f"robot-{i}") for i in range(4)]
    # Five slots, four robots: slot 4 is nobody's.
    watch = watch_events(endpoint, swarm)
    world, log, _summary = start_world(procs, tmp_path, common, "--start-after", "4", duration_s=60.0, robots=5)
    out = chaos(procs, common, "--kill", "1")
    assert re.search(r"fault_start kill robot 1: killed itself by zenform robot pid \d+", out), out
    assert robots[1].wait(10) == -9  # as a killed process dies
    out = chaos(procs, common, "--freeze", "2", "--for", "1s")
    assert re.search(r"fault_start freeze robot 2: SIGSTOP by zenform chaos pid \d+", out), out
    assert re.search(r"fault_end freeze robot 2: SIGCONT by zenform chaos pid \d+", out), out
    out = chaos(procs, common, "--freeze", "4", "--for", "1s")
    assert "fault_start freeze robot 4: nobody carried it out" in out, out
    # A restart: chaos kills the robot and starts its replacement as its own child, which lives as
    # long as the run and no longer.
    with open(tmp_path / "chaos-restart.out", "wb") as stdout:
        res = procs.start("chaos", *common, "--timeout", "30", "--restart", "0", name="chaos-restart", stdout=stdout)
    assert wait_until(lambda: "keeping robot-0 until the run ends" in log_text(res), 30), log_text(res)
    assert robots[0].wait(10) == -9
    assert res.poll() is None
    watch.wait(lambda evs: len(of_kind(evs, "robot_ready", 0)) >= 2 and len(of_kind(evs, "fault_unhandled")) >= 2)
    watch.close()
    assert stop_world(procs, world) == 0, log_text(world)
    assert res.wait(30) == 0, log_text(res)
    assert "fault_start restart robot 0: killed and started anew by zenform chaos" in (
        tmp_path / "chaos-restart.out").read_text()
    assert wait_until(lambda: not [ln for ln in processes_matching(swarm) if " robot --id 0 " in ln], 10)
    evs = logged_events(procs, world, log, swarm)
    unhandled = [e for e in evs if e.kind == "fault_unhandled"]
    assert [(e.data["fault_kind"], e.data["phase"], e.data["robots"]) for e in unhandled] == [
        ("freeze", "start", [4]), ("freeze", "end", [4])]
    assert [e.robot for e in evs if e.kind == "robot_lost"].count(1) == 1
    incs = [e.data["inc"] for e in evs if e.kind == "robot_ready" and e.robot == 0]
    assert len(incs) == 2, incs


def test_a_fault_for_a_robot_beyond_the_swarm_is_one_line(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, name="router")
    sup = procs.start("robots", "--ids", "0-2", "--log-dir", str(tmp_path / "r"), *common, name="robots")
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), *common, "--robots", "3",
                        "--duration", "60", "--progress", name="world")
    assert wait_until(lambda: '{"tick"' in log_text(world), 60), log_text(world)
    for flag in ("--kill", "--restart", "--freeze"):
        bad = procs.run("chaos", *common, "--timeout", "30", flag, "3", *(["--for", "1s"] if flag == "--freeze" else []),
                        timeout=60)
        assert bad.returncode == 2 and "robot 3 does not exist" in bad.stderr, bad.stderr
        assert bad.stderr.strip().count("\n") == 0 and "Traceback" not in bad.stderr
    assert "zenform robots: fault" not in log_text(sup)  # nothing was done
    # Its three forked robots still run, each found by the report it answers (no command line read).
    reports = robot_reports(endpoint, swarm)
    assert [(r.robot, r.supervised) for r in reports] == [(0, True), (1, True), (2, True)], reports
    assert all(Path(f"/proc/{r.pid}").exists() for r in reports) and len({r.pid for r in reports}) == 3


def test_in_secure_mode_zenform_run_carries_out_a_chaos_kill(procs, tmp_path, swarm, watch_events):
    from protocol.secure import init_secure_dir

    d = init_secure_dir(tmp_path / "sec", robots=9, swarm=swarm)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    out = tmp_path / "out"
    run = procs.start("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(out), "--listen", endpoint,
                      "--swarm", swarm, "--secure", str(d), "--duration", "60", "--summary-json",
                      str(tmp_path / "s.json"), "--quiet", name="run")
    assert wait_until(lambda: (out / "uniform-circle.mcap").exists(), 60), log_text(run)
    watch = watch_events(endpoint, swarm, secure=d)
    res = procs.run("chaos", "--connect", endpoint, "--swarm", swarm, "--secure", str(d), "--timeout", "30",
                    "--kill", "3", timeout=90)
    assert res.returncode == 0, res.stderr
    assert re.search(r"fault_start kill robot 3: SIGKILL by zenform run pid \d+", res.stdout), res.stdout
    # A refused plan comes back as a Zenoh reply error, which the access rules let through as the ok reply.
    bad = procs.run("chaos", "--connect", endpoint, "--swarm", swarm, "--secure", str(d), "--timeout", "30",
                    "--kill", "42", timeout=90)
    assert bad.returncode == 2 and "robot 42 does not exist" in bad.stderr, bad.stderr
    # Its world stopped early (SIGTERM: it writes its summary and says it has finished, as at its
    # end) once the loss is logged, and the run ends as at the end of its duration.
    watch.wait(lambda evs: of_kind(evs, "robot_lost", 3) and of_kind(evs, "fault_carried_out"))
    watch.close()
    end_run_early(run)
    assert run.wait(180) == 0, log_text(run)
    evs = events(read_log(Path(json.loads((tmp_path / "s.json").read_text())["log_path"])), swarm)
    assert [e.robot for e in evs if e.kind == "robot_lost"] == [3]
    assert [(e.source, e.robot, e.data["by"].split(" pid")[0]) for e in evs if e.kind == "fault_carried_out"] == [
        ("world", 3, "zenform run")]
    assert not [e for e in evs if e.kind == "fault_unhandled"]


def test_in_secure_mode_a_robots_supervisor_carries_out_a_chaos_kill(procs, tmp_path, swarm, watch_events):
    """As the `supervisor` identity: it may hear the world's announcements and acknowledge, nothing else."""
    from protocol.secure import init_secure_dir

    d = init_secure_dir(tmp_path / "sec", robots=4, swarm=swarm)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000", "--secure", str(d)]
    procs.start("router", "--listen", endpoint, "--swarm", swarm, "--secure", str(d), name="router")
    sup = procs.start("robots", "--ids", "0-3", "--restart", "on-failure", "--log-dir", str(tmp_path / "r"),
                      *common, name="robots")
    watch = watch_events(endpoint, swarm, secure=d)
    world, log, _summary = start_world(procs, tmp_path, common, duration_s=60.0, robots=4)
    out = chaos(procs, common, "--kill", "2")
    assert re.search(rf"fault_start kill robot 2: SIGKILL by zenform robots pid {sup.pid}\b", out), out
    watch.wait(lambda evs: len(of_kind(evs, "robot_ready", 2)) >= 2)
    watch.close()
    assert stop_world(procs, world) == 0, log_text(world)
    assert "robot-2 exited with code -9; restarting" in log_text(sup), log_text(sup)
    evs = logged_events(procs, world, log, swarm)
    assert [(e.source, e.robot, e.data["by"]) for e in evs if e.kind == "fault_carried_out"] == [
        ("world", 2, f"zenform robots pid {sup.pid}")]
    assert not [e for e in evs if e.kind == "fault_unhandled"]
    incs = [e.data["inc"] for e in evs if e.kind == "robot_ready" and e.robot == 2]
    assert len(incs) == 2 and incs[0] != incs[1], incs


KILL_0 = """
[[faults]]
kind = "kill"
robots = [0]
start_s = 1.0
"""


class _OwnsRobot0:
    """This test process as robot 0's supervisor (it started it): a RobotProcesses for ProcessFaults."""

    def __init__(self, proc) -> None:
        self.proc = proc

    def owns(self, rid: int) -> bool:
        return rid == 0

    def find(self, rid: int) -> list:
        return [self.proc] if self.proc.poll() is None else []

    def kill(self, process) -> None:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()

    def signal(self, process, sig: int) -> None:
        os.killpg(process.pid, sig)

    def start_robot(self, rid: int) -> None:
        raise AssertionError("a kill starts nothing")

    start_babbler = stop_babbler = start_robot


def test_a_late_joining_supervisor_gets_the_announcement_from_the_history(procs, tmp_path, swarm, watch_events):
    """A supervisor whose session opens after the world announced a kill of its robot still carries it
    out: it asks the world's announcements key, which answers with those nobody acknowledged yet, and
    its acknowledgement is what the world logs; nothing ends fault_unhandled."""
    from protocol import Keys, open_session, zenoh_config
    from protocol.bus import ZenohBus
    from protocol.control import FaultAnnouncement
    from zenform.host.faults import FaultListener, ProcessFaults, client_bus

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, name="router")
    # Robot 0 is "supervised" (it leaves its kill to its supervisor: this test), robot 1 is on its own.
    robot0 = procs.start("robot", "--id", "0", *common, name="robot-0", env={**os.environ, "ZENFORM_SUPERVISED": "1"})
    procs.start("robot", "--id", "1", *common, name="robot-1")
    keys = Keys(swarm)
    heard: list[FaultAnnouncement] = []
    watch = watch_events(endpoint, swarm)
    with ZenohBus(open_session(zenoh_config(mode="client", connect=[endpoint]))) as bus:
        bus.subscribe_typed(keys.fault_announcements, FaultAnnouncement.decode, lambda k, a: heard.append(a),
                            lambda k, e: None)
        world, log, _summary = start_world(procs, tmp_path, common, duration_s=30.0, robots=2, faults=KILL_0)
        assert wait_until(lambda: heard, 60), log_text(world)
    assert [(a.fault_kind, a.phase, a.robots) for a in heard] == [("kill", "start", (0,))]
    assert robot0.poll() is None  # nobody has carried it out yet
    listener = FaultListener(lambda: client_bus([endpoint], 1000), keys, ProcessFaults(_OwnsRobot0(robot0)),
                             "robots", "robots")
    try:
        assert wait_until(lambda: robot0.poll() is not None, 30), "the late supervisor did not kill robot 0"
        assert robot0.returncode == -signal.SIGKILL
        watch.wait(lambda evs: of_kind(evs, "robot_lost", 0) and of_kind(evs, "fault_carried_out"))
        watch.close()
        assert stop_world(procs, world) == 0, log_text(world)
    finally:
        listener.close()
    evs = logged_events(procs, world, log, swarm)
    done = [(e.robot, e.data["action"], e.data["by"]) for e in evs if e.kind == "fault_carried_out"]
    assert done == [(0, "SIGKILL", f"zenform robots pid {os.getpid()}")], done
    assert not [e for e in evs if e.kind == "fault_unhandled"]
    assert [e.robot for e in evs if e.kind == "robot_lost"] == [0]
