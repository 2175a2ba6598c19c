"""docker/: what can be checked without a Docker engine (none runs here).

The files parse; the Dockerfile builds from a slim Python image as a non-root user and
copies only what exists; and every service's command in compose.yaml is run, as real
processes outside docker, with the same arguments (only the router's host name, the
volume path and the scenario path are mapped to this machine): the swarm that
`docker compose up --scale robot=9` starts converges and is recorded.
"""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest
import yaml

from protocol import Keys
from tests.conftest import ROOT, free_port
from tests.integration.mcaplog import summary_counts
from zenform.cli import build_parser

pytestmark = pytest.mark.integration

DOCKER = ROOT / "docker"
ROLES = {"router", "record", "world", "robot", "robots", "relay"}


def compose() -> dict:
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())


def dockerfile() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    text = re.sub(r"\\\n", " ", (DOCKER / "Dockerfile").read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def test_dockerfile_is_slim_non_root_and_copies_what_exists():
    steps = dockerfile()
    known = {"FROM", "ENV", "WORKDIR", "COPY", "RUN", "USER", "ENTRYPOINT", "CMD", "ARG", "LABEL", "EXPOSE"}
    assert {w for w, _ in steps} <= known
    assert steps[0][0] == "FROM" and re.fullmatch(r"python:3\.\d+-slim", steps[0][1])
    users = [arg for w, arg in steps if w == "USER"]
    assert users and users[-1] not in ("root", "0")
    assert any(w == "RUN" and "useradd" in arg and users[-1] in arg for w, arg in steps)
    for w, arg in steps:
        if w == "COPY":
            *sources, _dest = shlex.split(arg)
            for src in sources:
                assert (ROOT / src).exists(), f"COPY {src}: not in the repository"
    entry = json.loads(next(arg for w, arg in steps if w == "ENTRYPOINT"))
    assert entry == ["zenform"]
    assert any(w == "RUN" and "pip install ." in arg for w, arg in steps)


def test_compose_services_are_real_zenform_invocations():
    c = compose()
    services = c["services"]
    assert set(services) == {"router", "recorder", "world", "robot"}
    parser = build_parser()
    for name, svc in services.items():
        argv = [a.replace("${ROBOTS:-9}", "9") for a in svc["command"]]
        assert argv[0] in ROLES, name
        args = parser.parse_args(argv)  # exits (fails the test) on an argument zenform does not take
        if argv[0] != "router":
            assert args.connect == ["tcp/router:7447"], f"{name}: explicit endpoint expected"
        assert "--zenoh-config" not in argv  # no hidden config: multicast stays off (zenform's default)
    assert services["router"]["command"][:3] == ["router", "--listen", "tcp/0.0.0.0:7447"]
    assert "--join" in services["robot"]["command"]
    assert any(v.endswith(":/data") for v in services["recorder"]["volumes"])
    assert "runs" in c["volumes"]


def _local(argv: list[str], port: int, data: Path) -> list[str]:
    """A service's arguments with the container names mapped to this machine."""
    out = []
    for a in argv:
        a = a.replace("tcp/router:7447", f"tcp/127.0.0.1:{port}").replace("tcp/0.0.0.0:7447", f"tcp/127.0.0.1:{port}")
        a = a.replace("/opt/zenform/scenarios", str(ROOT / "scenarios")).replace("/data/", f"{data}/")
        out.append(a.replace("${ROBOTS:-9}", "9"))
    return out


def test_compose_commands_run_a_swarm_outside_docker(procs, tmp_path):
    services = compose()["services"]
    port = free_port()
    cmd = {name: _local(svc["command"], port, tmp_path) for name, svc in services.items()}
    procs.start(*cmd["router"], name="router")
    recorder = procs.start(*cmd["recorder"], name="recorder")
    robots = [procs.start(*cmd["robot"], name=f"robot{k}") for k in range(9)]  # --scale robot=9
    world = procs.start(*cmd["world"], name="world")
    assert world.wait(180) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["robots"] == 9 and summary["order_violations"] == 0
    assert summary["radial_error_max_m"] <= 0.07 and summary["spacing_error_max_rad"] <= 0.10, summary
    for r in robots:
        assert procs.stop(r) == 0
    assert procs.stop(recorder) == 0
    counts = summary_counts(tmp_path / "run.mcap")
    keys = Keys("default")
    assert all(counts[keys.cmd(i)] == summary["ticks"] for i in range(9))


def test_compose_file_is_valid_for_docker_compose_where_installed(tmp_path):
    import shutil
    import subprocess

    docker = shutil.which("docker")
    if docker is None or subprocess.run([docker, "compose", "version"], capture_output=True).returncode != 0:
        pytest.skip("the docker compose plugin is not installed here (no engine either): checked by the tests above")
    res = subprocess.run([docker, "compose", "-f", str(DOCKER / "compose.yaml"), "config", "--quiet"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
