"""Process faults across hosts: `zenform chaos` on host A kills a robot that lives on host C,
and C's `zenform robots --restart on-failure` supervisor carries the kill out and restarts it;
a freeze of a robot on host B is carried out by B's supervisor. Three Linux network namespaces
on a bridge, a router on each (see test_netns.py, whose `Net` this reuses):

    host A: router A, world, recorder, chaos
    host B: router B, robots 0-4 (zenform robots)
    host C: router C, robots 5-8 (zenform robots --restart on-failure)

Needs root (CAP_NET_ADMIN); skipped with the reason otherwise.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from protocol import Event
from tests.conftest import SCENARIOS, wait_until
from tests.integration import test_netns
from tests.integration.test_hosts import log_text
from tests.integration.test_netns import HOSTS, ROBOTS, stop_all

pytestmark = pytest.mark.integration
net = test_netns.net  # the namespaces on their bridge: the same fixture (and skip) as test_netns.py


def timed_events(path: Path, swarm: str) -> list[tuple[float, Event]]:
    """(the recorder's receive time in s, the event) for every event of the run, in log order."""
    out = []
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.topic == f"zenform/{swarm}/events":
                out.append((message.log_time * 1e-9, Event.decode(message.data)))
    return out


def chaos_on_a(procs, net, tmp: Path, ep: dict, swarm: str, *args: str, name: str):
    """`zenform chaos ARGS` run on host A to its end: (exit code, stdout, stderr)."""
    with open(tmp / f"{name}.out", "wb") as out:
        p = procs.start("chaos", "--connect", ep["a"], "--swarm", swarm, "--timeout", "30", *args, name=name,
                        stdout=out, netns=net.ns["a"])
    code = p.wait(90)
    return code, (tmp / f"{name}.out").read_text(), log_text(p)


def test_chaos_on_host_a_kills_a_robot_on_host_c_whose_supervisor_restarts_it(procs, net, tmp_path, swarm):
    ep = {h: f"tcp/{net.addr[h]}:7447" for h in HOSTS}
    lease = ["--lease-ms", "1000"]
    procs.start("router", "--listen", ep["a"], *lease, name="router-a", netns=net.ns["a"])
    for h in ("b", "c"):
        procs.start("router", "--listen", ep[h], "--connect", ep["a"], *lease, name=f"router-{h}", netns=net.ns[h])
    log = tmp_path / f"{swarm}.mcap"
    recorder = procs.start("record", "--connect", ep["a"], "--swarm", swarm, *lease, "-o", str(log),
                           name="recorder", netns=net.ns["a"])
    sup = {h: procs.start("robots", "--ids", ids, "--connect", ep[h], "--swarm", swarm, *lease,
                          *(["--restart", "on-failure"] if h == "c" else []),
                          "--log-dir", str(tmp_path / f"{h}.logs"), name=f"robots-{h}", netns=net.ns[h])
           for h, ids in ROBOTS.items()}
    summary = tmp_path / "summary.json"
    # The faults start at 5 s of sim time and were over by 9-11.2 s in every run measured (a wall
    # second is 1-3 s of sim time here): a run of 25 s leaves the chaos more than 13 s of sim time
    # (several wall seconds) to finish, and the swarm as long to converge again (errors under 1e-2
    # within 4 s of the last fault, for bounds of 0.1).
    duration = 25
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), "--duration", str(duration), "--connect", ep["a"],
                        "--swarm", swarm, *lease, "--wait-recorder", "--progress", "--summary-json", str(summary),
                        name="world", netns=net.ns["a"])

    def sim_time() -> float:
        lines = [ln for ln in log_text(world).splitlines() if ln.startswith('{"tick"')]
        return json.loads(lines[-1])["sim_time_s"] if lines else -1.0

    assert wait_until(lambda: sim_time() >= 5.0, 120), log_text(world)
    # A robot id beyond the swarm: one line, exit code 2, nothing done.
    code, out, err = chaos_on_a(procs, net, tmp_path, ep, swarm, "--kill", "9", name="chaos-bad")
    assert code == 2 and "robot 9 does not exist" in err and err.strip().count("\n") == 0, err
    code, out, err = chaos_on_a(procs, net, tmp_path, ep, swarm, "--kill", "7", name="chaos-kill")
    assert code == 0, err
    assert f"fault_start kill robot 7: SIGKILL by zenform robots pid {sup['c'].pid}" in out, out
    code, out, err = chaos_on_a(procs, net, tmp_path, ep, swarm, "--freeze", "2", "--for", "1s", name="chaos-freeze")
    assert code == 0, err
    assert f"fault_start freeze robot 2: SIGSTOP by zenform robots pid {sup['b'].pid}" in out, out
    assert f"fault_end freeze robot 2: SIGCONT by zenform robots pid {sup['b'].pid}" in out, out
    assert world.wait(240) == 0, log_text(world)
    s = json.loads(summary.read_text())
    assert procs.stop(recorder) == 0
    assert "robot-7 restarted" in log_text(sup["c"]), log_text(sup["c"])
    stop_all(procs)

    evs = timed_events(log, swarm)
    done = [(t, e) for t, e in evs if e.kind == "fault_carried_out"]
    assert [(e.robot, e.data["fault_kind"], e.data["phase"], e.data["action"], e.data["by"]) for _t, e in done] == [
        (7, "kill", "start", "SIGKILL", f"zenform robots pid {sup['c'].pid}"),
        (2, "freeze", "start", "SIGSTOP", f"zenform robots pid {sup['b'].pid}"),
        (2, "freeze", "end", "SIGCONT", f"zenform robots pid {sup['b'].pid}")]
    assert not [e for _t, e in evs if e.kind == "fault_unhandled"]
    kill_at = next(t for t, e in done if e.robot == 7)
    start_at = next(t for t, e in evs if e.kind == "fault_start" and e.data["fault_kind"] == "kill")
    lost_at = next(t for t, e in evs if e.kind == "robot_lost" and e.robot == 7)
    ready = [(t, e) for t, e in evs if e.kind == "robot_ready" and e.robot == 7]
    assert len(ready) == 2 and ready[0][1].data["inc"] != ready[1][1].data["inc"], ready  # a new incarnation
    alive_at = next(t for t, e in evs if e.kind == "robot_alive" and e.robot == 7 and t > lost_at)
    faults_over = max(e.t_ns * 1e-9 for _t, e in done)
    # The supervisor's report is published after its SIGKILL and crosses from host C, so the world's
    # robot_lost (on host A) may be received first: times are measured from the fault_start.
    print(f"\nkill across hosts, from the world's fault_start: supervisor's SIGKILL reported {kill_at - start_at:.3f} s, "
          f"world's robot_lost {lost_at - start_at:.3f} s, restarted robot's robot_ready {ready[1][0] - start_at:.3f} s, "
          f"robot_alive {alive_at - start_at:.3f} s; the last fault over at {faults_over:.2f} s of sim time; "
          f"at {duration} s radial {s['radial_error_max_m']:.2g} m, "
          f"spacing {s['spacing_error_max_rad']:.2g} rad")
    assert start_at <= lost_at < min(ready[1][0], alive_at) and kill_at < ready[1][0]  # alive and ready: either first
    # The swarm converges again around the restarted robot.
    assert s["radial_error_max_m"] <= 0.1 and s["spacing_error_max_rad"] <= 0.1, s
    assert s["order_violations"] == 0 and s["safety_violations"] == 0, s
