"""docker/: the image and the compose files, run for real wherever a container engine is.

On paper everywhere: the files parse, the Dockerfile copies only what exists, and every
service's command is a real zenform invocation (run as processes outside any container too).

With an engine (podman with podman-compose, or docker with its compose plugin; ZENFORM_ENGINE
picks one), the image is built once and compose runs the real thing: 9 joining robots converge to
exactly the loopback run's figures and leave a log that `zenform info` reads and `zenform resim`
reproduces; a robot whose process dies is brought back by the restart policy and the world logs
the loss and the return; a second project, a robot host with its own router linked to the first
project's, fills the world's slots; the secure file does the same run under mutual TLS; and a
user's law (examples/mylaw) runs in the image the LAWS build argument made, with this host's
figures, and mounted by compose.law.yaml without a rebuild. Every project has a unique name and is
taken down with its containers, networks and volumes, pass or fail; the images (zenform-test:full,
zenform-test:slim, zenform-test:mylaw) stay.
"""

from __future__ import annotations

import functools
import io
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import tarfile
import uuid
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from protocol import Keys
from tests.conftest import ROOT, SCENARIOS, Procs, free_port, wait_until
from tests.integration.mcaplog import events, read_log, summary_counts
from world import load_scenario, reference_run
from zenform.cli import build_parser

pytestmark = pytest.mark.integration

DOCKER = ROOT / "docker"
ROLES = {"router", "record", "world", "robot", "robots", "relay"}
FULL, SLIM = "zenform-test:full", "zenform-test:slim"
# A robot's process, killed from inside its container (the entrypoint, the init's child), as a crash.
CRASH = ("import os, signal\n"
         "for p in filter(str.isdigit, os.listdir('/proc')):\n"
         "    try: stat = open(f'/proc/{p}/stat').read()\n"
         "    except OSError: continue\n"
         "    if stat.rsplit(')', 1)[1].split()[1] == '1': os.kill(int(p), signal.SIGKILL)\n")
# The run summary's figures the loopback run must match (test_run.py compares the same ones).
COUNTS = ["robots", "ticks", "deadline_misses", "rejected_messages"]


def compose_file(name: str = "compose.yaml") -> dict:
    return yaml.safe_load((DOCKER / name).read_text())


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


def _defaults(arg: str) -> str:
    """A compose argument with every ${VAR:-default} at its default (${VAR:?...}: a stand-in)."""
    arg = re.sub(r"\$\{(\w+):-([^}]*)\}", r"\2", arg)
    return re.sub(r"\$\{(\w+):\?[^}]*\}", "tcp/10.0.0.1:7447", arg)


# --- on paper ----------------------------------------------------------------------------------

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
    assert ("ARG", "EXTRAS=plot") in steps  # the full image by default; EXTRAS= is the slim one
    assert any(w == "RUN" and 'pip install --no-deps ".${EXTRAS:+[$EXTRAS]}"' in arg for w, arg in steps)


@pytest.mark.parametrize("name", ["compose.yaml", "compose.secure.yaml", "compose.robots.yaml"])
def test_compose_services_are_real_zenform_invocations(name):
    c = compose_file(name)
    services = c["services"]
    parser = build_parser()
    secure = name == "compose.secure.yaml"
    router = "host-router" if name == "compose.robots.yaml" else "router"
    scheme = "tls" if secure else "tcp"
    for svc_name, svc in services.items():
        argv = [_defaults(a) for a in svc["command"]]
        assert argv[0] in ROLES, svc_name
        args = parser.parse_args(argv)  # exits (fails the test) on an argument zenform does not take
        # compose.yaml's robots dial the router of their node, which dials the world host's router
        dials = "node-router" if name == "compose.yaml" and svc_name == "robot" else router
        if svc_name != router:
            assert args.connect == [f"{scheme}/{dials}:7447"], f"{svc_name}: explicit endpoint expected"
        assert "--zenoh-config" not in argv  # no hidden config: multicast stays off (zenform's default)
        assert (args.secure == "/run/secrets/zenform") == secure, svc_name
        assert svc["image"].startswith("${IMAGE:-")  # a registry image instead of a local one
    assert services[router]["command"][:3] == ["router", "--listen", f"{scheme}/0.0.0.0:7447"]
    if name == "compose.yaml":
        assert set(services) == {"router", "node-router", "recorder", "world", "robot"}
        assert services["node-router"]["command"][3:5] == ["--connect", "tcp/router:7447"]
        assert "--join" in services["robot"]["command"] and services["robot"]["restart"] == "on-failure"
        assert any(v.endswith(":/data") for v in services["recorder"]["volumes"])
        assert "runs" in c["volumes"]
    elif secure:
        assert set(services) == {"router", "recorder", "world", "robots"}
        assert "zenform" in c["secrets"] and all(s["secrets"] == ["zenform"] for s in services.values())
    else:
        assert set(services) == {"host-router", "robot"} and "--join" in services["robot"]["command"]
        assert services["robot"]["build"]["args"]["EXTRAS"] == ""  # a robot host: the slim image


def _local(argv: list[str], ports: dict[str, int], listen: str, data: Path) -> list[str]:
    """A service's arguments with the container names mapped to this machine: each router
    service (`ports`: name -> a free port) on a loopback port, `listen` the one this service is."""
    out = []
    for a in argv:
        a = _defaults(a)
        for name, port in ports.items():
            a = a.replace(f"tcp/{name}:7447", f"tcp/127.0.0.1:{port}")
        if listen:
            a = a.replace("tcp/0.0.0.0:7447", f"tcp/127.0.0.1:{ports[listen]}")
        out.append(a.replace("/opt/zenform/scenarios", str(SCENARIOS)).replace("/data/", f"{data}/"))
    return out


def test_compose_commands_run_a_swarm_outside_containers(procs, tmp_path):
    if _find_engine() is not None:
        pytest.skip("a container engine is here: the tests below run these commands in containers")
    services = compose_file()["services"]
    ports = {"router": free_port(), "node-router": free_port()}
    cmd = {name: _local(svc["command"], ports, name if name in ports else "", tmp_path)
           for name, svc in services.items()}
    procs.start(*cmd["router"], name="router")
    procs.start(*cmd["node-router"], name="node-router")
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


# --- the real thing ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Engine:
    name: str  # podman or docker
    exe: str
    compose: tuple[str, ...]  # podman-compose, or docker compose

    def run(self, *args: str, timeout: float = 120, check: bool = True, **kw) -> subprocess.CompletedProcess:
        return _run([self.exe, *args], timeout=timeout, check=check, **kw)


def _run(argv: list[str], *, timeout: float, check: bool = True, env: dict | None = None,
         cwd: Path = ROOT, binary: bool = False) -> subprocess.CompletedProcess:
    """A command in its own process group (killed whole on timeout)."""
    p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         start_new_session=True, cwd=cwd, env=env)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        pytest.fail(f"{shlex.join(argv)} timed out after {timeout:g} s; stderr: {err.decode(errors='replace')[-2000:]}")
    res = subprocess.CompletedProcess(argv, p.returncode, out if binary else out.decode(errors="replace"),
                                      err.decode(errors="replace"))
    if check and res.returncode != 0:
        pytest.fail(f"{shlex.join(argv)} exited {res.returncode}:\n{res.stderr[-3000:]}\n{str(res.stdout)[-2000:]}")
    return res


@functools.cache
def _find_engine() -> Engine | None:
    wanted = os.environ.get("ZENFORM_ENGINE")
    for name in [wanted] if wanted else ["podman", "docker"]:
        exe = shutil.which(name)
        if exe is None or subprocess.run([exe, "info"], capture_output=True, timeout=60).returncode != 0:
            continue
        candidates = [[exe, "compose"]] + ([[c] for c in (shutil.which(f"{name}-compose"),) if c])
        if name == "podman":
            candidates.reverse()  # `podman compose` (podman >= 4.7) hands over to podman-compose anyway
        for cmd in candidates:
            if subprocess.run([*cmd, "version"], capture_output=True, timeout=60).returncode == 0:
                return Engine(name, exe, tuple(cmd))
    return None


@pytest.fixture(scope="session")
def engine() -> Engine:
    found = _find_engine()
    if found is None:
        pytest.skip("no container engine here (podman with podman-compose, or docker with compose): "
                    "the compose files were checked on paper; see docs/containers.md")
    return found


def _build(engine: Engine, tag: str, *args: str) -> str:
    engine.run("build", "-f", str(DOCKER / "Dockerfile"), "-t", tag, *args, str(ROOT), timeout=900)
    return tag


@pytest.fixture(scope="session")
def image(engine) -> str:
    """The full image (every role, `zenform plot` included), built once for the session."""
    return _build(engine, FULL)


@pytest.fixture(scope="session")
def slim_image(engine) -> str:
    """The robot host's image: the core alone (EXTRAS= leaves out matplotlib)."""
    return _build(engine, SLIM, "--build-arg", "EXTRAS=")


@pytest.fixture(scope="module")
def loopback(tmp_path_factory) -> dict:
    """The same scenario and seed as the compose file's world, run with `zenform run` on loopback."""
    tmp = tmp_path_factory.mktemp("loopback")
    ps = Procs(tmp)
    try:
        res = ps.run("run", str(SCENARIOS / "uniform_circle.toml"), "--seed", "1", "--out", str(tmp / "out"),
                     "--summary-json", str(tmp / "summary.json"), "--swarm", "t" + uuid.uuid4().hex[:10],
                     "--quiet")
        assert res.returncode == 0, res.stderr[-3000:]
    finally:
        ps.cleanup()
    return json.loads((tmp / "summary.json").read_text())


def compared_keys() -> list[str]:
    reference, _ = reference_run(load_scenario(SCENARIOS / "uniform_circle.toml", seed=1, duration_s=0.02))
    return [*reference, *COUNTS]


def figures(what: str, s: dict) -> None:
    """One line a run, for the record (pytest -rP shows it)."""
    print(f"{what}: radial {s['radial_error_max_m']:.4f} m, spacing {s['spacing_error_max_rad']:.4f} rad, "
          f"{s['ticks']} ticks in {s['wall_time_s']:.2f} s, lost {s.get('robots_lost')}, "
          f"deadline misses {s['deadline_misses']}, order violations {s['order_violations']}")


def assert_same_figures(summary: dict, loopback: dict) -> None:
    """Every compared figure equal; on a difference, both summaries whole (a lockstep run that
    differed once under load gave only its first differing key, which named no cause)."""
    differ = {key: (summary[key], loopback[key]) for key in compared_keys() if summary[key] != loopback[key]}
    assert not differ, f"differs (this, loopback): {differ}\nthis: {json.dumps(summary)}\nloopback: {json.dumps(loopback)}"


class Project:
    """One compose project: unique name, its own env; `down` removes all it made, pass or fail."""

    def __init__(self, engine: Engine, files: list[Path], env: dict[str, str]) -> None:
        self.engine = engine
        self.name = "zft" + uuid.uuid4().hex[:10]
        self.files = files
        self.env = {**os.environ, "ROUTER_PORT": f"127.0.0.1:{free_port()}", **env}

    def compose(self, *args: str, timeout: float = 240, check: bool = True) -> subprocess.CompletedProcess:
        argv = [*self.engine.compose, "-p", self.name]
        for f in self.files:
            argv += ["-f", str(f)]
        return _run([*argv, *args], timeout=timeout, check=check, env=self.env)

    def containers(self, service: str) -> list[str]:
        out = self.engine.run("ps", "-a", "--filter", f"label=com.docker.compose.project={self.name}",
                              "--filter", f"label=com.docker.compose.service={service}",
                              "--format", "{{.Names}}").stdout
        return sorted(out.split())

    def logs(self, container: str) -> str:
        res = self.engine.run("logs", container, check=False)
        return res.stdout + res.stderr

    def wait(self, container: str, timeout: float) -> int:
        return int(self.engine.run("wait", container, timeout=timeout).stdout.split()[0])

    @property
    def volume(self) -> str:
        return f"{self.name}_runs"

    def data(self, dest: Path) -> dict:
        """The `runs` volume's files, copied out to dest (the image's python, no other tool); the summary."""
        pack = ("import sys, tarfile\n"
                "with tarfile.open(fileobj=sys.stdout.buffer, mode='w|') as t: t.add('/data', arcname='.')\n")
        res = self.engine.run("run", "--rm", "-v", f"{self.volume}:/data:ro", "--entrypoint", "python",
                              self.env["IMAGE"], "-c", pack, binary=True)
        dest.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=io.BytesIO(res.stdout), mode="r|") as t:
            t.extractall(dest, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
        return json.loads((dest / "summary.json").read_text())

    def zenform_on_volume(self, *args: str) -> subprocess.CompletedProcess:
        """A zenform verb inside the image, on the volume's files."""
        return self.engine.run("run", "--rm", "-v", f"{self.volume}:/data:ro", self.env["IMAGE"], *args)

    def down(self) -> None:
        # podman-compose 1.6's stop and down act on a scaled service's first replica alone: every
        # container with the project's label goes first, the routers last (a client whose router
        # vanished without a word takes seconds to close), then compose down -v, then whatever a
        # failed `up` may have left.
        label = f"label=com.docker.compose.project={self.name}"
        force = ["-f", "-t", "3"] if self.engine.name == "podman" else ["-f"]
        for attempt in range(4):  # again while one is refused for a dependent (depends_on) still there
            listed = self.engine.run("ps", "-a", "--filter", label, "--format", "{{.Names}} {{.Labels}}",
                                     check=False).stdout.splitlines()
            names = [ln.split()[0] for ln in listed if ln.strip() and (attempt or "router" not in _service(ln))]
            if names:
                self.engine.run("rm", *force, *names, check=False, timeout=120)
            elif attempt:
                break
        self.compose("down", "-v", "-t", "3", timeout=120, check=False)
        for kind in ("network", "volume"):
            listed = self.engine.run(kind, "ls", "-q", "--filter", label, check=False).stdout.split()
            if listed:
                self.engine.run(kind, "rm", *listed, check=False)


def _service(ps_line: str) -> str:
    m = re.search(r"com\.docker\.compose\.service[=:]([\w-]+)", ps_line)
    return m.group(1) if m else ""


@pytest.fixture
def projects(engine):
    made: list[Project] = []

    def make(files: list[str | Path], **env: str) -> Project:
        p = Project(engine, [f if isinstance(f, Path) else DOCKER / f for f in files], env)
        made.append(p)
        return p

    yield make
    for p in reversed(made):  # a robot host before the world's host: its router is on that network
        p.down()


def assert_whole_log(log: Path, summary: dict, robots: int = 9) -> None:
    counts = summary_counts(log)
    keys = Keys("default")
    assert counts[keys.world_state] == summary["ticks"] + 1
    for i in range(robots):
        assert counts[keys.cmd(i)] == summary["ticks"], i
        assert counts[keys.sense(i)] == summary["ticks"], i


def test_compose_up_converges_to_the_loopback_figures_and_the_log_resims(projects, image, loopback, tmp_path):
    p = projects(["compose.yaml"], IMAGE=image, ROBOTS="9")
    p.compose("up", "--scale", "robot=9", "--abort-on-container-exit", "--exit-code-from", "world")
    summary = p.data(tmp_path / "data")
    figures("loopback", loopback)
    figures("compose", summary)
    assert_same_figures(summary, loopback)
    assert summary["order_violations"] == 0 and summary["robots_lost"] == 0, summary
    assert_whole_log(tmp_path / "data" / "run.mcap", summary)
    info = json.loads(p.zenform_on_volume("info", "/data/run.mcap", "--json").stdout)
    assert info["complete"] and info["robots"] == 9 and info["undecodable_messages"] == 0, info
    assert_same_figures(info["summary"], loopback)  # recomputed from the log alone
    resim = p.zenform_on_volume("resim", "/data/run.mcap")
    assert "reproduces bit for bit" in resim.stdout, resim.stdout


def test_a_crashed_robot_container_is_restarted_and_the_world_logs_its_loss_and_return(
        projects, image, tmp_path):
    # The compose file's world with progress lines, and no end of its own: it is stopped (SIGTERM)
    # once the crashed robot is back and has run a while, however slow this machine is. It runs
    # the uniform circle in real time at 50 Hz: the restarted container may take a minute to find
    # its router (podman 4.3's DNS, below), and a lockstep world would spend that minute taking
    # every core it can get, from whatever else runs on the machine.
    scenario = tmp_path / "realtime.toml"
    scenario.write_text((SCENARIOS / "uniform_circle.toml").read_text()
                        .replace('mode = "lockstep"', 'mode = "realtime"').replace("tick_hz = 100", "tick_hz = 50"))
    assert 'mode = "realtime"' in scenario.read_text() and "tick_hz = 50" in scenario.read_text()
    scenario.chmod(0o644)  # read by the image's user
    world = compose_file()["services"]["world"]["command"] + ["--duration", "3600", "--progress"]
    override = tmp_path / "endless.yaml"
    override.write_text(yaml.safe_dump({"services": {"world": {
        "command": world, "volumes": [f"{scenario}:/opt/realtime.toml:ro"]}}}))
    p = projects(["compose.yaml", override], IMAGE=image, ROBOTS="9", SCENARIO="/opt/realtime.toml")
    p.compose("up", "-d", "--scale", "robot=9")
    [world_ctr] = p.containers("world")

    def sim_time() -> float:
        ticks = [ln for ln in p.logs(world_ctr).splitlines() if ln.startswith('{"tick"')]
        return json.loads(ticks[-1])["sim_time_s"] if ticks else -1.0

    def joined(ctr: str) -> list[int]:
        return [int(s) for s in re.findall(r"joined as robot (\d+)", p.logs(ctr))]

    assert wait_until(lambda: sim_time() >= 2.0, 120, interval=0.2), p.logs(world_ctr)[-3000:]
    victim = p.containers("robot")[0]
    [slot] = joined(victim)
    # `podman kill` / `docker kill` count as a stop by the user: no restart policy fires after them.
    # A crash does: the robot's process dies (SIGKILL) inside its container.
    p.engine.run("exec", victim, "python", "-c", CRASH, check=False)  # dies with its container: 137
    # Back in under a second when the project has run a minute. Sooner after its start, podman
    # 4.3 here takes 10-45 s: the restarted container's lookups of node-router (aardvark-dns 1.4)
    # time out for that long (getaddrinfo inside it, measured), and Zenoh's retries wait them out.
    assert wait_until(lambda: len(joined(victim)) >= 2, 150, interval=0.5), p.logs(victim)
    assert joined(victim) == [slot, slot]  # the one free slot: its own
    assert int(p.engine.run("inspect", victim, "--format", "{{.RestartCount}}").stdout) >= 1
    back_at = sim_time()
    # 10 s of sim time after its return: the bounds below hold there by 50 times (radial 0.0013 m).
    assert wait_until(lambda: sim_time() >= back_at + 10.0, 240, interval=0.5), p.logs(world_ctr)[-3000:]
    p.engine.run("stop", world_ctr, timeout=60)
    assert p.wait(world_ctr, 60) == 0, p.logs(world_ctr)[-3000:]
    p.compose("stop", timeout=120)  # the recorder closes its file
    summary = p.data(tmp_path / "data")
    evs = [e for e in events(read_log(tmp_path / "data" / "run.mcap"), "default") if e.robot == slot]
    kinds = [(e.kind, e.data.get("inc")) for e in evs if e.kind in ("robot_ready", "robot_lost", "robot_alive")]
    figures(f"robot {slot} crashed after 2 s simulated, back by {back_at:.1f} s", summary)
    print(f"slot {slot}'s events:", kinds)
    # lost once, then back: its liveliness (robot_alive) and its slot's next incarnation (robot_ready)
    assert kinds[:2] == [("robot_ready", f"{slot}.0"), ("robot_lost", None)], kinds
    assert sorted(kinds[2:]) == [("robot_alive", None), ("robot_ready", f"{slot}.1")], kinds
    assert summary["robots_lost"] == 1 and summary["order_violations"] == 0, summary
    assert summary["radial_error_max_m"] <= 0.07 and summary["spacing_error_max_rad"] <= 0.10, summary


def test_a_second_project_is_a_robot_host_whose_robots_fill_the_worlds_slots(
        projects, image, slim_image, loopback, tmp_path):
    """Project A: router, recorder, world and 5 robots. Project B, a second "host": its own router,
    linked to A's, and 4 robots from the slim image that join A's world. The two routers share a
    network (as two hosts would share a LAN); B's robots reach A only through B's router."""
    a = projects(["compose.yaml"], IMAGE=image, ROBOTS="9")
    a.compose("up", "-d", "--scale", "robot=5")
    lan = tmp_path / "lan.yaml"
    lan.write_text(yaml.safe_dump({
        "services": {"host-router": {"networks": ["default", "lan"]}},
        "networks": {"default": {}, "lan": {"external": True, "name": f"{a.name}_default"}}}))
    b = projects(["compose.robots.yaml", lan], IMAGE=slim_image, UPSTREAM="tcp/router:7447")
    b.compose("up", "-d", "--scale", "robot=4")
    [world_ctr] = a.containers("world")
    assert a.wait(world_ctr, 240) == 0, a.logs(world_ctr)[-3000:]
    a.compose("stop", timeout=120)

    def slots(p: Project) -> list[int]:
        return sorted(int(s) for c in p.containers("robot") for s in re.findall(r"joined as robot (\d+)", p.logs(c)))

    assert len(slots(b)) == 4 and sorted(slots(a) + slots(b)) == list(range(9)), (slots(a), slots(b))
    summary = a.data(tmp_path / "data")
    figures(f"two projects, slots {slots(a)} + {slots(b)}", summary)
    assert_same_figures(summary, loopback)
    assert_whole_log(tmp_path / "data" / "run.mcap", summary)


def test_the_secure_compose_file_converges_and_is_recorded(projects, image, loopback, tmp_path, procs):
    made = tmp_path / "sec"
    res = procs.run("secure", "init", str(made), "--robots", "9", "--hosts", "router")
    assert res.returncode == 0, res.stderr
    # What a host gets: the DIR without the CA's key, readable by the image's user (10001).
    mounted = tmp_path / "mounted"
    shutil.copytree(made, mounted)
    (mounted / "ca.key").unlink()
    for path in [mounted, *mounted.iterdir()]:
        if os.geteuid() == 0:
            os.chown(path, 10001, 10001)
        else:  # a rootless engine: the keys of this test only, made readable to the container's user
            path.chmod(0o755 if path.is_dir() else 0o644)
    p = projects(["compose.secure.yaml"], IMAGE=image, ROBOTS="9", SECURE_DIR=str(mounted))
    p.compose("up", "--abort-on-container-exit", "--exit-code-from", "world")
    summary = p.data(tmp_path / "data")
    figures("secure", summary)
    assert_same_figures(summary, loopback)
    assert_whole_log(tmp_path / "data" / "run.mcap", summary)


MYLAW = ROOT / "examples" / "mylaw"


@pytest.fixture(scope="session")
def law_image(engine) -> str:
    """The slim image with a user's law installed by the build argument: examples/mylaw, a path
    in the build context."""
    return _build(engine, "zenform-test:mylaw", "--build-arg", "EXTRAS=", "--build-arg", "LAWS=examples/mylaw")


def test_an_image_built_with_laws_runs_the_users_law_as_a_run_on_this_host_does(
        engine, law_image, slim_image, procs, tmp_path):
    """`zenform run` of examples/mylaw's ring (law = "mylaw:make") inside the image the LAWS
    build argument made: the figures of the same run on this host (the package on PYTHONPATH),
    the log names the law and the version installed; the image without LAWS refuses it."""
    work = tmp_path / "work"
    work.mkdir()
    work.chmod(0o777)  # the image's user (uid 10001) writes the log here
    shutil.copy(MYLAW / "scenarios" / "ring.toml", work / "ring.toml")
    args = ["--robots", "4", "--duration", "3", "--quiet"]
    engine.run("run", "--rm", "-v", f"{work}:/work", law_image, "run", "/work/ring.toml", *args,
               "--out", "/work/out", "--summary-json", "/work/summary.json", timeout=300)
    inside = json.loads((work / "summary.json").read_text())
    res = procs.run("run", str(work / "ring.toml"), *args, "--out", str(tmp_path / "host"),
                    "--summary-json", str(tmp_path / "host.json"), "--swarm", "t" + uuid.uuid4().hex[:10],
                    env={**os.environ, "PYTHONPATH": str(MYLAW)})
    assert res.returncode == 0, res.stderr[-3000:]
    host = json.loads((tmp_path / "host.json").read_text())
    figures("mylaw in the image", inside)
    figures("mylaw on this host", host)
    assert inside["ticks"] == 300 and inside["robots"] == 4 and inside["deadline_misses"] == 0, inside
    assert_same_figures(inside, host)
    info = engine.run("run", "--rm", "-v", f"{work}:/work:ro", law_image, "info", inside["log_path"]).stdout
    assert "law: mylaw:make (mylaw 0.2.0); its failures (robot_exit): none" in info, info
    res = engine.run("run", "--rm", "-v", f"{work}:/work:ro", slim_image, "run", "/work/ring.toml", *args,
                     check=False)
    assert res.returncode == 2 and "control.law: law 'mylaw:make': no module named 'mylaw'" in res.stderr, res.stderr


def test_the_law_override_mounts_a_package_into_the_world_and_the_robots_only():
    law = compose_file("compose.law.yaml")["services"]
    assert set(law) == {"world", "robot"}
    for svc in law.values():
        [mount] = svc["volumes"]
        assert mount.startswith("${LAW_DIR:?") and mount.endswith(":/opt/law:ro")
        assert svc["environment"] == {"PYTHONPATH": "/opt/law"}
    for name in ("compose.yaml", "compose.robots.yaml", "compose.secure.yaml"):
        assert all(s["build"]["args"]["LAWS"] == "${LAWS:-}" for s in compose_file(name)["services"].values())
    assert ("ARG", "LAWS=") in dockerfile()


def test_a_law_mounted_by_the_override_runs_in_compose_without_a_rebuild(projects, image, tmp_path):
    """compose.yaml + compose.law.yaml: examples/mylaw's directory mounted, its ring scenario run
    by 4 joining robots in the full image, which does not have the package installed."""
    # 10 s of the ring's 40: it converges at 5.9 s (its reference run), which is what is checked.
    short = tmp_path / "short.yaml"
    short.write_text(yaml.safe_dump({"services": {"world": {
        "command": compose_file()["services"]["world"]["command"] + ["--duration", "10"]}}}))
    p = projects(["compose.yaml", "compose.law.yaml", short], IMAGE=image, ROBOTS="4", LAW_DIR=str(MYLAW),
                 SCENARIO="/opt/law/scenarios/ring.toml")
    p.compose("up", "--scale", "robot=4", "--abort-on-container-exit", "--exit-code-from", "world", timeout=600)
    summary = p.data(tmp_path / "data")
    figures("mylaw mounted", summary)
    assert summary["robots"] == 4 and summary["robots_lost"] == 0 and summary["order_violations"] == 0, summary
    assert summary["convergence_time_s"] is not None and summary["ticks"] == 1000, summary
    assert_whole_log(tmp_path / "data" / "run.mcap", summary, robots=4)
    info = p.zenform_on_volume("info", "/data/run.mcap").stdout  # info needs only the law's name
    assert "law: mylaw:make; its failures (robot_exit): none" in info, info
