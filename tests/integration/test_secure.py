"""Secure mode with real processes: who cannot connect, what the ACL stops, and that the law still converges."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from protocol import Cmd, Keys
from protocol.secure import init_secure_dir
from tests.conftest import ROOT, SCENARIOS, free_port, wait_until
from tests.integration.mcaplog import read_log
from tests.integration.test_recorder_faults import scenario_file, tmpfs  # noqa: F401
from tests.integration.test_run import assert_paper_bounds, run_scenario
from world import load_scenario, reference_run

pytestmark = pytest.mark.integration


def _refused(res: subprocess.CompletedProcess) -> bool:
    return (res.returncode == 1 and "Traceback" not in res.stderr
            and re.search(r"^zenform: error: cannot open zenoh session: .*secure mode", res.stderr, re.M) is not None)


def test_only_the_swarms_own_certificates_and_passwords_connect(procs, tmp_path, swarm):
    d = init_secure_dir(tmp_path / "sec", robots=2, swarm=swarm)
    other = init_secure_dir(tmp_path / "other-ca", robots=2, swarm=swarm)  # same names, another CA
    wrong_pw = tmp_path / "wrong-pw"
    shutil.copytree(d, wrong_pw)
    (wrong_pw / "operator.password").write_text("not-the-password\n")
    # The router's CA but no client certificate of its own (a plain client that merely trusts the router).
    no_cert = tmp_path / "no-cert.json5"
    no_cert.write_text(json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(d / "ca.crt")}}}}))
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = procs.start("router", "--listen", endpoint, "--swarm", swarm, "--secure", str(d), name="router")
    common = ["monitor", "--plain", "--duration", "1", "--connect", endpoint, "--swarm", swarm,
              "--connect-timeout", "4"]
    # In parallel: each refused client costs its whole connect timeout.
    attempts = {
        "own": [*common, "--secure", str(d)],
        "another CA": [*common, "--secure", str(other)],
        "wrong password": [*common, "--secure", str(wrong_pw)],
        "no certificate": [*common, "--zenoh-config", str(no_cert)],
    }
    running = {name: subprocess.Popen([sys.executable, "-m", "zenform", *argv], stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True, cwd=ROOT, start_new_session=True)
               for name, argv in attempts.items()}
    procs.procs.extend(running.values())
    results = {}
    for name, p in running.items():
        out, err = p.communicate(timeout=90)
        results[name] = subprocess.CompletedProcess(p.args, p.returncode, out, err)
    assert results["own"].returncode == 0, results["own"].stderr
    for name in ("another CA", "wrong password"):
        assert _refused(results[name]), (name, results[name].stderr)
    res = results["no certificate"]
    # Its own config (no --secure): refused by TLS, it sees no router at all within its timeout.
    assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "no router answered" in res.stderr or "cannot open zenoh session" in res.stderr, res.stderr
    assert router.poll() is None, "a refused client must not take the router down"


def _attacker(procs, endpoint: str, swarm: str, secure: Path | None, log: Path) -> subprocess.Popen:
    argv = [sys.executable, "-m", "tests.integration.secure_attacker", endpoint, "2", "5"]
    if secure:
        argv += ["--secure", str(secure)]
    out = open(log, "w")  # noqa: SIM115 - closed with the process
    p = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True,
                         env={**os.environ, "PYTHONUNBUFFERED": "1", "ZENFORM_ATTACK_SWARM": swarm})
    p.log_file = out  # type: ignore[attr-defined]
    procs.procs.append(p)
    return p


def _sent(log: Path) -> int:
    counts = [int(m) for m in re.findall(r"^sent (\d+)$", log.read_text(), re.M)]
    return max(counts, default=0)


def _compared_topics(log: dict[str, list[bytes]], keys: Keys) -> dict[str, list[bytes]]:
    return {t: v for t, v in log.items() if t == keys.world_state or t.endswith(("/cmd", "/sense"))}


def test_secure_uniform_circle_converges_and_robot_2_cannot_command_robot_5(procs, tmp_path, swarm):
    keys = Keys(swarm)
    d = init_secure_dir(tmp_path / "sec", robots=9, swarm=swarm)
    (tmp_path / "clean").mkdir()
    clean, clean_log = run_scenario(procs, tmp_path / "clean", "uniform_circle.toml", swarm, "--secure", str(d))
    # The paper's bounds hold in secure mode, and it is exactly the one-process computation.
    assert_paper_bounds(clean)
    reference, _ = reference_run(load_scenario(SCENARIOS / "uniform_circle.toml"))
    for key, value in reference.items():
        assert clean[key] == value, key
    clean_msgs = read_log(clean_log)
    assert all(len(clean_msgs[keys.cmd(i)]) == 1000 for i in range(9)), "the recorder must see every command"

    # The same run, with robot 2's credentials (a second process) forging robot 5's commands.
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    attack_log = tmp_path / "attacker.log"
    attacker = _attacker(procs, endpoint, swarm, d, attack_log)
    (tmp_path / "attacked").mkdir()
    attacked, attacked_log = run_scenario(procs, tmp_path / "attacked", "uniform_circle.toml", swarm,
                                          "--secure", str(d), "--listen", endpoint)
    procs.stop(attacker)
    assert "connected" in attack_log.read_text()
    assert _sent(attack_log) >= 100, attack_log.read_text()[-500:]  # it did attack, for most of the run
    # The world never received one: nothing rejected, nothing late, and not in the recording either.
    assert attacked["rejected_messages"] == 0 and attacked.get("late_commands", 0) == 0, attacked
    attacked_msgs = read_log(attacked_log)
    assert all(Cmd.decode(p).inc == "5.0" and Cmd.decode(p).u != (50.0, -50.0)
               for p in attacked_msgs[keys.cmd(5)])
    # Robot 5's trajectory, and everyone's, is the clean run's, bit for bit.
    a, b = _compared_topics(clean_msgs, keys), _compared_topics(attacked_msgs, keys)
    assert sorted(a) == sorted(b)
    for topic in a:
        assert a[topic] == b[topic], f"{topic} differs from the run without the attack"
    assert sum(len(v) for v in a.values()) == 9 * 1000 * 2 + 1001


def test_without_secure_mode_the_same_attack_moves_robot_5(procs, tmp_path, swarm):
    """The control experiment: the attack above is real, and only the ACL stops it."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    attack_log = tmp_path / "attacker.log"
    attacker = _attacker(procs, endpoint, swarm, None, attack_log)
    summary, log = run_scenario(procs, tmp_path, "uniform_circle.toml", swarm, "--duration", "2",
                                "--listen", endpoint)
    procs.stop(attacker)
    assert wait_until(lambda: _sent(attack_log) > 0, 5)
    forged = [p for p in read_log(log)[Keys(swarm).cmd(5)] if Cmd.decode(p).u == (50.0, -50.0)]
    assert forged, "the forged commands should reach the world without access control"
    assert summary["late_commands"] > 0  # robot 5's own answers came second and were not applied
    reference, _ = reference_run(load_scenario(SCENARIOS / "uniform_circle.toml", duration_s=2.0))
    assert summary["radial_error_max_m"] != reference["radial_error_max_m"]


def test_two_routers_link_over_mtls_and_each_enforces_the_acl(procs, tmp_path, swarm):
    """Multi-host shape on one machine: world and recorder on router A, robots on router B."""
    d = init_secure_dir(tmp_path / "sec", robots=4, swarm=swarm)
    a, b = (f"tls/127.0.0.1:{free_port()}" for _ in range(2))
    sec = ["--swarm", swarm, "--secure", str(d)]
    procs.start("router", "--listen", a, *sec, name="router-a")
    # B dials A by name: the router certificate carries every --hosts entry as a SAN.
    procs.start("router", "--listen", b, "--connect", a.replace("127.0.0.1", "localhost"), *sec, name="router-b")
    recorder = procs.start("record", "-o", str(tmp_path / "two.mcap"), "--connect", a, *sec, name="recorder")
    robots = [procs.start("robot", "--id", str(i), "--connect", b, *sec, name=f"robot{i}") for i in range(4)]
    attack_log = tmp_path / "attacker.log"
    argv = [sys.executable, "-m", "tests.integration.secure_attacker", b, "2", "1", "--secure", str(d)]
    with open(attack_log, "w") as out:
        attacker = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True,
                                    env={**os.environ, "PYTHONUNBUFFERED": "1", "ZENFORM_ATTACK_SWARM": swarm})
    procs.procs.append(attacker)
    assert wait_until(lambda: "connected" in attack_log.read_text(), 30)
    res = procs.run("world", str(SCENARIOS / "uniform_circle.toml"), "--robots", "4", "--duration", "2",
                    "--wait-recorder", "--connect", a, *sec, "--summary-json", str(tmp_path / "s.json"), timeout=120)
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    procs.stop(attacker)
    assert _sent(attack_log) >= 50
    assert summary["rejected_messages"] == 0 and summary["late_commands"] == 0 and summary["deadline_misses"] == 0
    reference, _ = reference_run(load_scenario(SCENARIOS / "uniform_circle.toml", robots=4, duration_s=2.0))
    for key, value in reference.items():
        assert summary[key] == value, key
    for p in robots:
        assert procs.stop(p) == 0
    assert procs.stop(recorder) == 0
    log = read_log(tmp_path / "two.mcap")
    assert all(len(log[Keys(swarm).cmd(i)]) == 200 for i in range(4))


def test_the_sensing_relay_works_under_the_acl(procs, tmp_path, swarm):
    """The relay identity may read the state and publish sensing: a secure relay run is the
    plain computation, and every robot got its sensing from the relay."""
    keys = Keys(swarm)
    d = init_secure_dir(tmp_path / "sec", robots=4, swarm=swarm)
    s, log_path = run_scenario(procs, tmp_path, "uniform_circle.toml", swarm, "--secure", str(d), "--relay",
                               "--robots", "4", "--duration", "2")
    reference, _ = reference_run(load_scenario(SCENARIOS / "uniform_circle.toml", robots=4, duration_s=2))
    for key in ("radial_error_max_m", "spacing_error_max_rad", "order_violations"):
        assert s[key] == reference[key], key
    msgs = read_log(log_path)
    assert all(len(msgs[keys.sense(i)]) == 200 and len(msgs[keys.cmd(i)]) == 200 for i in range(4))


def test_a_secure_recorders_failure_reaches_the_world_which_stops_the_run(procs, tmp_path, tmpfs, swarm):  # noqa: F811
    """The recorder's one put under the ACL: its recorder_failed event. The recording fills a
    400 kB tmpfs a third of the way in; with `[recorder] on_failure = "stop"` the world, told
    through the router's access rules, ends the run early (before, the put was denied and the
    swarm ran on to the end without a log)."""
    d = init_secure_dir(tmp_path / "sec", robots=9, swarm=swarm)
    out = tmpfs("400k")
    logs = tmp_path / "logs"
    logs.mkdir()
    (out / "uniform-circle.logs").symlink_to(logs)  # only the MCAP file on the small disk
    res = procs.run("run", str(scenario_file(tmp_path, on_failure="stop")), "--out", str(out), "--swarm", swarm,
                    "--secure", str(d), "--quiet", timeout=240)
    assert res.returncode == 1 and "disk full" in res.stderr.splitlines()[-1], res.stderr
    world_said = [line for line in (logs / "world.log").read_text().splitlines() if "recorder failed" in line]
    assert world_said == ["zenform world: the recorder failed (disk full); recorder.on_failure = stop: "
                          "the run ends at the next tick"], (logs / "world.log").read_text()[-2000:]
    ticks = json.loads((logs / "summary.json").read_text())["ticks"]
    assert ticks < 1000, ticks  # ended early, as if stopped
    print(f"\nsecure, disk full, on_failure = stop: the world stopped the run at tick {ticks} of 1000")
