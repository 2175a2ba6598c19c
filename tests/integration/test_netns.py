"""Three hosts on one machine: Linux network namespaces on a bridge, a router on each.

    host A 10.213.x.1: router A, world, recorder
    host B 10.213.x.2: router B (connects to A), robots 0-4 (or 5 robots that join)
    host C 10.213.x.3: router C (connects to A), robots 5-8 (or 4 robots that join)

The bridge lives in a fourth namespace (the "switch"), so nothing touches the machine's own
network (`zenform.bench.hosts.Net`, which `zenform bench --only hosts` uses too). Host C's
link is taken down and up on that switch to make a partition. Needs root (CAP_NET_ADMIN);
skipped with the reason otherwise.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from protocol import Keys
from tests.conftest import SCENARIOS, wait_until
from tests.integration.mcaplog import events, read_log, summary_counts
from tests.integration.test_hosts import log_text
from zenform.bench.hosts import Net

pytestmark = pytest.mark.integration

HOSTS = ("a", "b", "c")
ROBOTS = {"b": "0-4", "c": "5-8"}
JOINERS = {"b": 5, "c": 4}  # robots that join a free slot, per host (with --join)


@pytest.fixture(scope="module")
def net():
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CAP_NET_ADMIN)")
    n = Net(HOSTS)
    try:
        n.up()
    except (subprocess.CalledProcessError, FileNotFoundError) as err:
        n.down()
        pytest.skip(f"cannot make network namespaces here: {getattr(err, 'stderr', err)}")
    try:
        yield n
    finally:
        n.down()


def start_swarm(procs, net: Net, tmp: Path, swarm: str, *, relay: bool = False, skip_sensing: bool = False,
                join: bool = False) -> dict:
    """Routers on every host, recorder on A, robots (and relays) on B and C; returns endpoints.
    With `join`, B's and C's robots join free slots (`--count N --join`), and their relays learn
    which (the namespaces share one host name: each host is named by `--host host-<h>`)."""
    ep = {h: f"tcp/{net.addr[h]}:7447" for h in HOSTS}
    lease = ["--lease-ms", "1000"]
    procs.start("router", "--listen", ep["a"], *lease, name="router-a", netns=net.ns["a"])
    for h in ("b", "c"):
        procs.start("router", "--listen", ep[h], "--connect", ep["a"], *lease, name=f"router-{h}",
                    netns=net.ns[h])
    procs.start("record", "--connect", ep["a"], "--swarm", swarm, *lease, "-o", str(tmp / f"{swarm}.mcap"),
                *(["--skip-sensing"] if skip_sensing else []), name="recorder", netns=net.ns["a"])
    for h, ids in ROBOTS.items():
        who = ["--count", str(JOINERS[h]), "--join", "--host", f"host-{h}"] if join else ["--ids", ids]
        procs.start("robots", *who, "--connect", ep[h], "--swarm", swarm, *lease,
                    *(["--relay", "--relay-name", f"host-{h}"] if relay else []),
                    "--log-dir", str(tmp / f"{swarm}-{h}.logs"), name=f"robots-{h}", netns=net.ns[h])
    return ep


def _verb(p: subprocess.Popen) -> str:
    args = list(p.args)  # ip netns exec NS python -m zenform VERB …
    return args[args.index("zenform") + 1] if "zenform" in args else ""


def stop_all(procs) -> None:
    """Stop every process in three stages, each stage's processes at once: the robots (and relays,
    chaos, whatever else), whose exit events must reach the recorder; then the recorder, which
    completes its file; then the routers those events went through."""
    stages = [[p for p in procs.procs if _verb(p) not in ("record", "router")],
              [p for p in procs.procs if _verb(p) == "record"],
              [p for p in procs.procs if _verb(p) == "router"]]
    with ThreadPoolExecutor(max_workers=max(1, len(procs.procs))) as pool:
        for stage in stages:
            list(pool.map(procs.stop, stage))  # each: SIGTERM its group, wait, SIGKILL after 10 s


def run_world(procs, net: Net, tmp: Path, swarm: str, ep: dict, scenario: Path, *extra: str) -> dict:
    out = tmp / f"{swarm}.json"
    world = procs.start("world", str(scenario), "--connect", ep["a"], "--swarm", swarm, "--lease-ms", "1000",
                        "--wait-recorder", "--summary-json", str(out), *extra, name="world", netns=net.ns["a"])
    assert world.wait(240) == 0, log_text(world)
    return json.loads(out.read_text())


def test_three_hosts_converge_like_loopback_and_the_relay_cuts_cross_host_traffic(procs, net, tmp_path, swarm):
    # plain: the world sends each robot's sensing; relay: relays on B and C compute it from the
    # state; relay-skip: the same with a recorder that leaves sensing out (otherwise every
    # relayed message crosses back to host A, for the recorder alone).
    results = measure_cases(procs, net, tmp_path, swarm, join=False)
    plain, plain_log, plain_tick, psw = results["plain"]
    # Same bounds as on loopback, in order, and one file with every robot's messages.
    assert plain["radial_error_max_m"] <= 0.07 and plain["spacing_error_max_rad"] <= 0.10, plain
    assert plain["order_violations"] == 0 and plain["deadline_misses"] == 0, plain
    pkeys = Keys(psw)
    counts = summary_counts(tmp_path / f"{psw}.mcap")
    for i in range(9):
        assert counts[pkeys.cmd(i)] == plain["ticks"] and counts[pkeys.sense(i)] == plain["ticks"], i
    exits = [e for e in events(plain_log, psw) if e.kind == "robot_exit"]
    assert sorted(e.robot for e in exits) == list(range(9))
    assert all(e.data["published"]["cmd"] == plain["ticks"] for e in exits)

    for case in ("relay", "relay-skip"):
        relayed, relay_log, _tick, rsw = results[case]
        rkeys = Keys(rsw)
        for key in ("radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m", "order_violations"):
            assert relayed[key] == plain[key], (case, key)
        for i in range(9):  # byte for byte the same sensing, hence the same commands
            if case == "relay":
                assert relay_log[rkeys.sense(i)] == plain_log[pkeys.sense(i)], i
            else:
                assert rkeys.sense(i) not in relay_log
            assert relay_log[rkeys.cmd(i)] == plain_log[pkeys.cmd(i)], (case, i)
    # What crosses to a robot host: a state a tick instead of a sensing message a robot. The
    # link counts packets (Zenoh batches messages), so the drop in bytes is what is asserted.
    skip_tick = results["relay-skip"][2]
    for h in ("b", "c"):
        assert skip_tick[h][1] < plain_tick[h][1], (h, plain_tick, skip_tick)


def measure_cases(procs, net: Net, tmp: Path, swarm: str, *, join: bool) -> dict:
    """The three cases of the traffic table (the world senses; relays, recorder logs sensing;
    relays, `record --skip-sensing`): (summary, log, per-tick (packets, bytes) per host, swarm)."""
    results = {}
    for case in ("plain", "relay", "relay-skip"):
        sw = f"{swarm}{'j' if join else ''}{case.replace('-', '')}"
        ep = start_swarm(procs, net, tmp, sw, relay=case != "plain", skip_sensing=case == "relay-skip", join=join)
        time.sleep(1.0)  # let the routers' links settle before counting what crosses them
        before = {h: net.counters(h) for h in ("b", "c")}
        s = run_world(procs, net, tmp, sw, ep, SCENARIOS / "uniform_circle.toml",
                      *([] if case == "plain" else ["--relays", "2"]))
        after = {h: net.counters(h) for h in ("b", "c")}
        stop_all(procs)
        procs.procs.clear()
        log = read_log(tmp / f"{sw}.mcap")
        per_tick = {h: tuple((after[h][i] - before[h][i]) / s["ticks"] for i in (0, 1)) for h in ("b", "c")}
        results[case] = (s, log, per_tick, sw)
        print(f"\n{'joined ' if join else ''}{case}: packets/tick through B {per_tick['b'][0]:.1f}, "
              f"C {per_tick['c'][0]:.1f}; bytes/tick B {per_tick['b'][1]:.0f}, C {per_tick['c'][1]:.0f}; "
              f"radial {s['radial_error_max_m']:.4f} m, spacing {s['spacing_error_max_rad']:.4f} rad, "
              f"wall {s['wall_time_s']:.2f} s")
    return results


def test_joined_robots_under_relays_converge_the_same_and_the_relays_cut_cross_host_traffic(procs, net, tmp_path,
                                                                                            swarm):
    """Hosts B and C run `zenform robots --count N --join --relay`: the relays learn which slots
    their robots were granted, and the run is the one where the world senses every robot."""
    results = measure_cases(procs, net, tmp_path, swarm, join=True)
    plain, plain_log, plain_tick, psw = results["plain"]
    assert plain["radial_error_max_m"] <= 0.07 and plain["spacing_error_max_rad"] <= 0.10, plain
    assert plain["order_violations"] == 0 and plain["deadline_misses"] == 0, plain
    pkeys = Keys(psw)
    for case in ("relay", "relay-skip"):
        relayed, relay_log, _tick, rsw = results[case]
        rkeys = Keys(rsw)
        for key in ("radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m", "order_violations"):
            assert relayed[key] == plain[key], (case, key)
        for i in range(9):  # whichever host a slot's robot joined on: the same sensing, the same commands
            if case == "relay":
                assert relay_log[rkeys.sense(i)] == plain_log[pkeys.sense(i)], i
            assert relay_log[rkeys.cmd(i)] == plain_log[pkeys.cmd(i)], (case, i)
        evs = events(relay_log, rsw)
        exits = {e.source: e for e in evs if e.kind == "relay_exit"}
        served = {h: set(exits[f"relay-host-{h}"].data["robots"]) for h in ("b", "c")}
        assert served["b"] | served["c"] == set(range(9)) and not served["b"] & served["c"], served
        assert (len(served["b"]), len(served["c"])) == (JOINERS["b"], JOINERS["c"]), served
        world_sent = next(e for e in evs if e.kind == "run_end").data["published"]["sense"]
        relay_sent = sum(e.data["published"]["sense"] for e in exits.values())
        assert relay_sent >= 0.99 * (relay_sent + world_sent), (case, relay_sent, world_sent)
        print(f"{case}: B's relay served {sorted(served['b'])}, C's {sorted(served['c'])}; sensing messages "
              f"from the relays {relay_sent}, from the world {world_sent}")
    skip_tick = results["relay-skip"][2]
    for h in ("b", "c"):
        assert skip_tick[h][1] < plain_tick[h][1], (h, plain_tick, skip_tick)


def test_a_partitioned_host_is_lost_and_returns_and_the_formation_recovers(procs, net, tmp_path, swarm):
    ep = start_swarm(procs, net, tmp_path, swarm)
    # Lockstep: the world waits for host C's robots until their leases run out, then goes on
    # with the others; the link comes back 2 s of wall time after it went. The partition starts
    # at 10 s of sim time and C's robots were back by 12-16 s in every run measured (a wall second
    # is 1-5 s of sim time here): a run of 30 s leaves them 14 s of sim time more (several wall
    # seconds) to return, and the formation as long to converge again (errors under 1e-2 within
    # 5 s of the return, for bounds of 0.1).
    duration = 30
    out = tmp_path / "partition.json"
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), "--duration", str(duration), "--connect", ep["a"],
                        "--swarm", swarm, "--lease-ms", "1000", "--wait-recorder", "--progress",
                        "--summary-json", str(out), name="world", netns=net.ns["a"])

    def sim_time() -> float:
        lines = [ln for ln in log_text(world).splitlines() if ln.startswith('{"tick"')]
        return json.loads(lines[-1])["sim_time_s"] if lines else -1.0

    assert wait_until(lambda: sim_time() >= 10.0, 120), log_text(world)
    net.link("c", up=False)
    time.sleep(2.0)  # the partition: host C's link is down for 2 s of wall time
    net.link("c", up=True)
    assert world.wait(120) == 0, log_text(world)
    s = json.loads(out.read_text())
    stop_all(procs)
    evs = events(read_log(tmp_path / f"{swarm}.mcap"), swarm)
    lost = {e.robot for e in evs if e.kind == "robot_lost"}
    back = {e.robot for e in evs if e.kind == "robot_alive"}
    back_at = max((e.t_ns * 1e-9 for e in evs if e.kind == "robot_alive"), default=float("nan"))
    print(f"\npartition: lost {sorted(lost)}, back {sorted(back)} (the last at {back_at:.2f} s of sim time); "
          f"at {duration} s radial {s['radial_error_max_m']:.2g} m, spacing {s['spacing_error_max_rad']:.2g} rad; "
          f"deadline misses {s['deadline_misses']}")
    assert lost == {5, 6, 7, 8} and back == {5, 6, 7, 8}, (lost, back)
    assert s["radial_error_max_m"] <= 0.1 and s["spacing_error_max_rad"] <= 0.1, s
    assert s["order_violations"] == 0, s
