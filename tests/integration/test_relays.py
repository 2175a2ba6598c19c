"""Relays that learn their robots, on loopback: robots that `--join` under `zenform robots
--relay` on two "hosts" (two host names), a robot killed and restarted under its relay, and a
relay on a host with no robots.

Each robot's sensing must come exactly once a tick, from the world or from one relay, and be
byte for byte what the world computes: the joined run equals `zenform run` of the same
scenario message for message, and `zenform resim` reproduces it bit for bit.
"""

from __future__ import annotations

import json
import os
import signal
from collections import Counter
from pathlib import Path

import pytest

from protocol import Keys, Sense
from tests.conftest import SCENARIOS, forked_robots, free_port, processes_matching, wait_until
from tests.integration.mcaplog import events, read_log
from tests.integration.test_hosts import log_text

pytestmark = pytest.mark.integration

HOSTS = {"hb": 5, "hc": 4}  # host name -> robots that join there


def start_hosts(procs, tmp: Path, swarm: str, endpoint: str, *extra: str) -> dict:
    """A `zenform robots --count N --join --relay` supervisor per host name."""
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    return {h: procs.start("robots", "--count", str(n), "--join", "--relay", "--host", h, *extra,
                           "--log-dir", str(tmp / f"{h}.logs"), *common, name=f"robots-{h}")
            for h, n in HOSTS.items()}


def test_joined_robots_under_relays_equal_the_plain_run_and_resim_bit_for_bit(procs, tmp_path, swarm):
    # Seeded drops and delays on the sensing links: the relays must replay the world's streams,
    # whichever slots their robots were granted.
    scenario, duration = SCENARIOS / "lossy_links.toml", "3"
    plain_out = tmp_path / "plain"
    res = procs.run("run", str(scenario), "--out", str(plain_out), "--swarm", swarm, "--quiet", "--duration",
                    duration, "--summary-json", str(plain_out / "s.json"))
    assert res.returncode == 0, res.stderr[-3000:]
    plain = json.loads((plain_out / "s.json").read_text())
    plain_log = read_log(Path(plain["log_path"]))

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, "--lease-ms", "1000", name="router")
    log = tmp_path / "relayed.mcap"
    recorder = procs.start("record", *common, "-o", str(log), name="recorder")
    sups = start_hosts(procs, tmp_path, swarm, endpoint)
    world = procs.start("world", str(scenario), "--duration", duration, *common, "--relays", "2", "--wait-recorder",
                        "--summary-json", str(tmp_path / "s.json"), name="world")
    assert world.wait(180) == 0, log_text(world)
    for sup in sups.values():
        procs.stop(sup, 30)
    assert procs.stop(recorder) == 0
    relayed = json.loads((tmp_path / "s.json").read_text())
    relay_log = read_log(log)
    keys = Keys(swarm)
    for i in range(9):
        assert relay_log[keys.sense(i)] == plain_log[keys.sense(i)], f"robot {i}: sensing differs"
        assert relay_log[keys.cmd(i)] == plain_log[keys.cmd(i)], f"robot {i}: commands differ"
    assert relay_log[keys.world_state] == plain_log[keys.world_state]
    for key in ("radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m", "order_violations",
                "deadline_misses"):
        assert relayed[key] == plain[key], key
    evs = events(relay_log, swarm)
    exits = {e.source: e for e in evs if e.kind == "relay_exit"}
    assert set(exits) == {"relay-hb", "relay-hc"}
    served = {h: set(exits[f"relay-{h}"].data["robots"]) for h in HOSTS}
    assert served["hb"] | served["hc"] == set(range(9)) and not served["hb"] & served["hc"], served
    assert [len(served[h]) for h in HOSTS] == list(HOSTS.values())
    from_relays = sum(e.data["published"]["sense"] for e in exits.values())
    from_world = next(e for e in evs if e.kind == "run_end").data["published"]["sense"]
    total = sum(len(relay_log[keys.sense(i)]) for i in range(9))
    assert from_relays + from_world == total and from_relays > 0.9 * total, (from_relays, from_world, total)
    handovers = [e for e in evs if e.kind == "sensing_handover"]
    assert {i for e in handovers if e.data["relay"] for i in e.data["robots"]} == set(range(9))
    print(f"\njoined under relays: {from_relays} sensing messages from the relays, {from_world} from the world; "
          f"radial {relayed['radial_error_max_m']:.4f} m, spacing {relayed['spacing_error_max_rad']:.4f} rad")
    res = procs.run("resim", str(log), timeout=120)
    assert res.returncode == 0 and "reproduces bit for bit" in res.stdout, res.stdout + res.stderr


def test_a_joined_robot_killed_under_its_relay_comes_back_and_is_sensed_once_a_tick(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, "--lease-ms", "1000", name="router")
    log = tmp_path / "kill.mcap"
    recorder = procs.start("record", *common, "-o", str(log), name="recorder")
    sups = start_hosts(procs, tmp_path, swarm, endpoint, "--restart", "on-failure")
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), "--duration", "20", *common,
                        "--relays", "2", "--wait-recorder", "--progress", "--summary-json", str(tmp_path / "s.json"),
                        name="world")
    assert wait_until(lambda: log_text(world).count('{"tick"') >= 3, 120), log_text(world)
    victim = next(pid for name, pid in forked_robots(sups["hc"].pid).items() if name.startswith("joiner-"))
    os.kill(victim, signal.SIGKILL)
    assert wait_until(lambda: "restarted" in log_text(sups["hc"]), 30), log_text(sups["hc"])
    assert world.wait(240) == 0, log_text(world)
    for sup in sups.values():
        procs.stop(sup, 30)
    assert procs.stop(recorder) == 0
    s = json.loads((tmp_path / "s.json").read_text())
    keys = Keys(swarm)
    msgs = read_log(log)
    evs = events(msgs, swarm)
    lost = [e.robot for e in evs if e.kind == "robot_lost"]
    assert len(lost) == 1, lost
    victim_slot = lost[0]
    assert any(e.kind == "robot_alive" and e.robot == victim_slot for e in evs)
    for i in range(9):  # no link faults: one sensing message a tick, never two, from whoever sent it
        ticks = Counter(Sense.decode(p).tick for p in msgs[keys.sense(i)])
        assert max(ticks.values()) == 1, (i, [t for t, c in ticks.items() if c > 1][:10])
        if i != victim_slot:
            assert len(ticks) == s["ticks"], (i, len(ticks))
    # The victim's sensing went back to the world when it died, and to host c's relay when it was back.
    moves = [(e.data["relay"], e.data["tick"]) for e in evs if e.kind == "sensing_handover"
             and victim_slot in e.data["robots"]]
    assert [r for r, _ in moves][:3] == ["hc", "", "hc"], moves
    assert s["order_violations"] == 0 and s["radial_error_max_m"] < 0.1, s
    print(f"\nkill under a relay: robot {victim_slot}'s sensing moves {moves}; at 20 s radial "
          f"{s['radial_error_max_m']:.2g} m, spacing {s['spacing_error_max_rad']:.2g} rad")


def test_a_slot_that_moves_to_another_host_moves_to_that_hosts_relay(procs, tmp_path, swarm):
    """A robot on host b dies; an unsupervised `zenform robot --join --host hc` takes its slot:
    host c's relay learns it from its token, the slot's sensing goes b -> world -> c, never twice."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, "--lease-ms", "1000", name="router")
    log = tmp_path / "move.mcap"
    recorder = procs.start("record", *common, "-o", str(log), name="recorder")
    sups = start_hosts(procs, tmp_path, swarm, endpoint)
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), "--duration", "20", *common,
                        "--relays", "2", "--wait-recorder", "--progress", "--summary-json", str(tmp_path / "s.json"),
                        name="world")
    assert wait_until(lambda: log_text(world).count('{"tick"') >= 3, 120), log_text(world)
    victim = next(pid for name, pid in forked_robots(sups["hb"].pid).items() if name.startswith("joiner-"))
    os.kill(victim, signal.SIGKILL)
    mover = procs.start("robot", "--join", "--host", "hc", *common, name="mover")
    assert wait_until(lambda: "joined as robot" in log_text(mover), 30), log_text(mover)
    assert world.wait(240) == 0, log_text(world)
    for p in (mover, *sups.values()):
        procs.stop(p, 30)
    assert procs.stop(recorder) == 0
    slot = int(log_text(mover).split("joined as robot ")[1].split()[0])
    s = json.loads((tmp_path / "s.json").read_text())
    keys = Keys(swarm)
    msgs = read_log(log)
    evs = events(msgs, swarm)
    for i in range(9):
        ticks = Counter(Sense.decode(p).tick for p in msgs[keys.sense(i)])
        assert max(ticks.values()) == 1, (i, [t for t, c in ticks.items() if c > 1][:10])
    moves = [(e.data["relay"], e.data["tick"]) for e in evs if e.kind == "sensing_handover" and slot in e.data["robots"]]
    assert [r for r, _ in moves] == ["hb", "", "hc"], moves
    exits = {e.source: e for e in evs if e.kind == "relay_exit"}
    assert slot in exits["relay-hb"].data["robots"] and slot in exits["relay-hc"].data["robots"]
    assert s["order_violations"] == 0 and s["radial_error_max_m"] < 0.1, s
    print(f"\nmoved: slot {slot}'s sensing {moves}; at 20 s radial {s['radial_error_max_m']:.2g} m")


def test_a_relay_on_a_host_with_no_robots_waits_and_says_so_once(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm]
    procs.start("router", "--listen", endpoint, name="router")
    relay = procs.start("relay", "--host", "empty", *common, name="relay")
    assert wait_until(lambda: "no world answers" in log_text(relay), 30), log_text(relay)
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), *common, "--relays", "1",
                        "--start-timeout", "120", name="world")
    assert wait_until(lambda: "no robots on host empty yet" in log_text(relay), 30), log_text(relay)
    wait_until(lambda: False, 3)  # it keeps waiting, quietly
    assert relay.poll() is None and world.poll() is None
    assert procs.stop(relay) == 0
    lines = log_text(relay).strip().splitlines()
    assert [ln for ln in lines if "no robots" in ln] == [
        f"zenform relay: no robots on host empty yet (a robot declares zenform/{swarm}/alive/host/empty/<id> when "
        "started with --host empty); waiting"], lines
    assert len([ln for ln in lines if "no world answers" in ln]) == 1, lines
    assert "Traceback" not in log_text(relay)
    assert lines[-1].startswith("zenform relay: relay empty for host empty (robots served: [])"), lines


def test_a_relay_killed_and_restarted_under_the_same_name_never_doubles_a_robots_sensing(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--lease-ms", "1000"]
    procs.start("router", "--listen", endpoint, "--lease-ms", "1000", name="router")
    log = tmp_path / "relaykill.mcap"
    recorder = procs.start("record", *common, "-o", str(log), name="recorder")
    sup = procs.start("robots", "--count", "9", "--join", "--relay", "--host", "hb", "--restart", "on-failure",
                      "--log-dir", str(tmp_path / "hb.logs"), *common, name="robots-hb")
    # No seeded sensing: a relay restarted mid-run may serve (its sensing is a function of the state).
    world = procs.start("world", str(SCENARIOS / "uniform_circle.toml"), "--duration", "20", *common,
                        "--relays", "1", "--wait-recorder", "--progress", "--summary-json", str(tmp_path / "s.json"),
                        name="world")
    assert wait_until(lambda: log_text(world).count('{"tick"') >= 3, 120), log_text(world)
    relay = next(ln for ln in processes_matching(swarm) if " relay --host hb " in ln)
    os.kill(int(relay.split()[0]), signal.SIGKILL)
    assert wait_until(lambda: "relay-hb restarted" in log_text(sup), 30), log_text(sup)
    assert world.wait(240) == 0, log_text(world)
    procs.stop(sup, 30)
    assert procs.stop(recorder) == 0
    s = json.loads((tmp_path / "s.json").read_text())
    keys = Keys(swarm)
    msgs = read_log(log)
    evs = events(msgs, swarm)
    for i in range(9):
        ticks = Counter(Sense.decode(p).tick for p in msgs[keys.sense(i)])
        assert max(ticks.values()) == 1, (i, [t for t, c in ticks.items() if c > 1][:10])
    moves = {i: [(e.data["relay"], e.data["tick"]) for e in evs if e.kind == "sensing_handover" and i in e.data["robots"]]
             for i in range(9)}  # each robot's: to the relay, back to the world when it died, to its successor
    assert all([r for r, _ in moves[i]] == ["hb", "", "hb"] for i in range(9)), moves
    served_by_new = [e for e in evs if e.kind == "relay_exit"]
    assert len(served_by_new) == 1 and served_by_new[0].data["published"]["sense"] > 0  # the killed one said nothing
    assert s["order_violations"] == 0 and s["radial_error_max_m"] < 0.1, s
    lost = sum(s["ticks"] - len(msgs[keys.sense(i)]) for i in range(9))
    print(f"\nrelay killed: robot 0's sensing moves {moves[0]}; {lost} robot-ticks without sensing, "
          f"{s['deadline_misses']} deadline misses; at 20 s radial {s['radial_error_max_m']:.2g} m")


def test_a_relay_learns_its_robots_under_the_acl(procs, tmp_path, swarm):
    """Secure mode: a robot may declare its host token, and a relay may watch them and ask the
    world for their sensing; the world then sends none."""
    from protocol.secure import init_secure_dir

    d = init_secure_dir(tmp_path / "sec", robots=4, swarm=swarm)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    common = ["--connect", endpoint, "--swarm", swarm, "--secure", str(d)]
    procs.start("router", "--listen", endpoint, "--swarm", swarm, "--secure", str(d), name="router")
    log = tmp_path / "secure.mcap"
    recorder = procs.start("record", *common, "-o", str(log), name="recorder")
    sup = procs.start("robots", "--ids", "0-3", "--host", "hs", "--log-dir", str(tmp_path / "hs.logs"), *common,
                      name="robots")
    relay = procs.start("relay", "--host", "hs", *common, name="relay")
    res = procs.run("world", str(SCENARIOS / "uniform_circle.toml"), "--robots", "4", "--duration", "2", *common,
                    "--relays", "1", "--wait-recorder", "--summary-json", str(tmp_path / "s.json"), timeout=180)
    assert res.returncode == 0, res.stderr[-3000:]
    for p in (relay, sup):
        procs.stop(p, 30)
    assert procs.stop(recorder) == 0
    evs = events(read_log(log), swarm)
    assert next(e for e in evs if e.kind == "run_end").data["published"]["sense"] == 0
    exit_ = next(e for e in evs if e.kind == "relay_exit")
    assert exit_.data["robots"] == [0, 1, 2, 3] and exit_.data["published"]["sense"] == 4 * 200, exit_.data
