"""The deployment files' own commands, run as real processes on loopback: docker/compose.yaml, the
Kubernetes manifests and their secure overlay (deploy/kubernetes/) converge to the loopback run's
figures and leave a whole log, as test_docker.py checks for containers.

No orchestrator runs here, so the test plays its part: every container command is taken from the
files as they are (tests/zenform_tests/test_deploy.py reads them, with their lines), and only what
an orchestrator provides is mapped to this machine: a service's DNS name to the loopback port of
the router behind it, a volume or a Secret to a directory of the test's. Kubernetes is played as
two nodes: the router DaemonSet's command runs twice, each node's pods dial their own node's router
(the Service's internalTrafficPolicy: Local), and both routers link to the hub. Every process
starts at once, in the reverse of a careful order (robots first, routers last), as an orchestrator
starts them.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from protocol.secure import init_secure_dir
from tests.conftest import SCENARIOS, free_port
from tests.integration.mcaplog import events, read_log
from tests.integration.test_docker import assert_same_figures, assert_whole_log, figures, loopback  # noqa: F401
from tests.zenform_tests.test_deploy import IMAGE_SCENARIOS, Command, deployment_commands

pytestmark = pytest.mark.integration

ROBOTS = 9


def _local(cmd: Command, routers: dict[str, int], own_port: int | None, tmp: Path) -> list[str]:
    """A container's arguments on this machine: `routers` maps each DNS name it may dial to a
    loopback port, `own_port` is where a router listens, volumes and the Secret are tmp's."""
    out = []
    for a in cmd.argv:
        for name, port in routers.items():
            a = re.sub(rf"^(tcp|tls)/{re.escape(name)}:7447$", rf"\1/127.0.0.1:{port}", a)
        if own_port is not None:
            a = re.sub(r"^(tcp|tls)/0\.0\.0\.0:7447$", rf"\1/127.0.0.1:{own_port}", a)
        a = a.replace(IMAGE_SCENARIOS, f"{SCENARIOS}/").replace("/data/", f"{tmp}/data/")
        a = a.replace("/run/secrets/zenform", str(tmp / "secret")).replace("/tmp/robots.logs", str(tmp / "robots.logs"))
        assert not (a.endswith(":7447") or a.startswith(("/data", "/run/"))), f"{cmd.where}: {a} not mapped"
        out.append(a)
    return out


def _by_role(cmds: list[Command]) -> dict[str, Command]:
    """hub (a router that dials none), node router (one that dials the hub), and the other verbs."""
    out = {}
    for c in cmds:
        role = c.argv[0]
        if role == "router":
            role = "node-router" if "--connect" in c.argv else "hub"
        assert role not in out, f"{c.where}: a second {role}"
        out[role] = c
    return out


def _run(procs, tmp: Path, starts: list[tuple[str, list[str]]]) -> tuple[dict, Path]:
    """Start everything at once (in the order given), wait for the world, stop the rest; the
    log's summary as `zenform info` recomputes it, and the log."""
    (tmp / "data").mkdir()
    started = {name: procs.start(*argv, name=name) for name, argv in starts}
    world = started["world"]
    assert world.wait(300) == 0, Path(world.log_file.name).read_text()[-3000:]
    for name, p in started.items():
        if name.startswith("robot"):
            assert procs.stop(p) == 0, name
    assert procs.stop(started["recorder"]) == 0
    log = tmp / "data" / "run.mcap"
    res = procs.run("info", str(log), "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["complete"] and info["robots"] == ROBOTS and info["undecodable_messages"] == 0, info
    return info["summary"], log


def _check(what: str, summary: dict, log: Path, loopback: dict) -> None:  # noqa: F811
    lost = [e for e in events(read_log(log), "default") if e.kind == "robot_lost"]
    figures("loopback", loopback)
    figures(what, {**summary, "robots_lost": len(lost)})  # the log's summary has no robots_lost: its events do
    assert_same_figures(summary, loopback)
    assert summary["order_violations"] == 0 and not lost, (summary, lost)
    assert_whole_log(log, summary, ROBOTS)


def test_compose_yaml_commands_converge_and_are_recorded(procs, tmp_path, loopback):  # noqa: F811
    cmd = {c.role: c for c in deployment_commands()["compose.yaml"]}
    assert set(cmd) == {"router", "node-router", "recorder", "world", "robot"}
    ports = {"router": free_port(), "node-router": free_port()}
    starts = [(f"robot{k}", _local(cmd["robot"], ports, None, tmp_path)) for k in range(ROBOTS)]  # replicas: 9
    starts += [(name, _local(cmd[name], ports, ports.get(name), tmp_path))
               for name in ("world", "recorder", "node-router", "router")]
    summary, log = _run(procs, tmp_path, starts)
    assert json.loads((tmp_path / "data" / "summary.json").read_text())["ticks"] == summary["ticks"]
    _check("compose.yaml as processes", summary, log, loopback)


@pytest.mark.parametrize("overlay", ["kubernetes", "kubernetes-secure"])
def test_kubernetes_commands_on_two_nodes_converge_and_are_recorded(procs, tmp_path, loopback, overlay):  # noqa: F811
    cmd = _by_role(deployment_commands()[overlay])
    secure = overlay.endswith("secure")
    assert set(cmd) == {"hub", "node-router", "record", "world", "robots" if secure else "robot"}
    if secure:  # the Secret: a DIR of `zenform secure init` without the CA's key (../README.md)
        init_secure_dir(tmp_path / "secret", robots=ROBOTS)
        (tmp_path / "secret" / "ca.key").unlink()
    hub, node = free_port(), [free_port(), free_port()]

    def on(n: int, c: Command, own: int | None = None) -> list[str]:  # a pod on node n
        return _local(c, {"zenform-hub": hub, "zenform-router": node[n]}, own, tmp_path)

    if secure:  # one pod: `zenform robots --ids 0-8`, a process a slot
        starts = [("robots", on(1, cmd["robots"]))]
    else:  # 9 replicas, spread over the two nodes
        starts = [(f"robot{k}", on(k % 2, cmd["robot"])) for k in range(ROBOTS)]
    starts += [("world", on(1, cmd["world"])), ("recorder", on(0, cmd["record"])),
               ("node-router-1", on(1, cmd["node-router"], node[1])),
               ("node-router-0", on(0, cmd["node-router"], node[0])),
               ("hub", on(0, cmd["hub"], hub))]
    summary, log = _run(procs, tmp_path, starts)
    if not secure:
        joined = sorted(int(s) for f in tmp_path.glob("robot*.log")
                        for s in re.findall(r"joined as robot (\d+)", f.read_text()))
        assert joined == list(range(ROBOTS)), joined
    _check(f"{overlay} manifests as processes, 2 nodes", summary, log, loopback)
