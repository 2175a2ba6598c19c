"""The deployment files on paper: docker/compose*.yaml and deploy/kubernetes/ (base and the secure
overlay) parse, validate against real schemas, and every container command in them is one that
zenform's own parser takes.

- Compose files: the compose-spec JSON schema (tests/schemas/compose-spec.json, vendored from
  github.com/compose-spec/compose-spec, schema/compose-spec.json at commit 170098ba07d9, 2026-06-23),
  and, where the docker CLI is installed, `docker stack config`: the loader and schema of
  `docker stack deploy` itself, which needs no engine.
- Kubernetes manifests: kubernetes-validate's bundled OpenAPI-derived schemas, strict (an unknown
  field fails), for the oldest and newest Kubernetes it ships that the manifests need. The secure
  overlay is rendered here with its JSON 6902 patches (jsonpatch) and, where kubectl is installed,
  compared with `kubectl kustomize`.
- Commands: the entrypoint and arguments of every compose service and every container, with
  ${VAR:-default} at its default, parsed by `zenform.cli.build_parser()`; the endpoints checked as
  a session would check them. A refused value is reported as FILE:LINE and the parser's line (a
  deliberately broken copy shows it).

tests/integration/test_deploy.py runs the same commands as processes on loopback.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shlex
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import jsonpatch
import jsonschema
import kubernetes_validate
import pytest
import yaml

from protocol.errors import BadInput
from protocol.secure import SecureProfile, init_secure_dir
from protocol.session import check_endpoint
from zenform.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
KUBE = ROOT / "deploy" / "kubernetes"
COMPOSE_SCHEMA = ROOT / "tests" / "schemas" / "compose-spec.json"
COMPOSE_FILES = ("compose.yaml", "compose.robots.yaml", "compose.secure.yaml")
# internalTrafficPolicy (the router Service) is GA since 1.26; kubernetes-validate 1.37.0 ships up to 1.37.
K8S_VERSIONS = ("1.26.0", "1.37.0")
# Manifests applied by hand, outside the kustomizations (deploy/kubernetes/*.yaml).
EXTRA_MANIFESTS = "*.yaml"
WORKLOADS = {"Deployment", "DaemonSet", "StatefulSet", "Job"}
# What `docker stack deploy` takes in these fields (the JSON schemas leave them free strings).
DEPLOY_MODES = {"replicated", "global", "replicated-job", "global-job"}
RESTART_CONDITIONS = {"none", "on-failure", "any"}
# The image copies scenarios/ to /opt/zenform/scenarios (docker/Dockerfile).
IMAGE_SCENARIOS = "/opt/zenform/scenarios/"


# --- reading the files, with the line of every value -------------------------------------------

@dataclass(frozen=True)
class Command:
    """One container's command line as a deployment file gives it."""

    file: Path
    line: int  # of the command (args) list
    role: str  # the compose service or the Kubernetes workload/container
    argv: tuple[str, ...]  # the entrypoint (zenform) left out
    lines: tuple[int, ...]  # each argument's own line

    @property
    def where(self) -> str:
        return f"{_rel(self.file)}:{self.line}"


def _rel(path: Path) -> str:
    try:
        return str(path.relative_to(ROOT))
    except ValueError:
        return str(path)


def _get(node: yaml.Node | None, key: str) -> yaml.Node | None:
    """A mapping node's value for `key`, merge keys (<<: *anchor) followed."""
    if not isinstance(node, yaml.MappingNode):
        return None
    found = None
    for k, v in node.value:
        if k.value == key:
            return v
        if k.value == "<<" and found is None:
            for m in v.value if isinstance(v, yaml.SequenceNode) else [v]:
                found = found or _get(m, key)
    return found


def _scalars(node: yaml.Node) -> tuple[tuple[str, ...], tuple[int, ...]]:
    assert isinstance(node, yaml.SequenceNode), f"line {node.start_mark.line + 1}: expected a list"
    return tuple(str(n.value) for n in node.value), tuple(n.start_mark.line + 1 for n in node.value)


def compose_env_default(arg: str) -> str:
    """A compose value with every ${VAR:-default} at its default (${VAR:?...}: a stand-in)."""
    arg = re.sub(r"\$\{(\w+):-([^}]*)\}", r"\2", arg)
    return re.sub(r"\$\{(\w+):\?[^}]*\}", "tcp/10.0.0.1:7447", arg)


def compose_commands(path: Path) -> list[Command]:
    root = yaml.compose(path.read_text())
    data = yaml.safe_load(path.read_text())
    out = []
    for name_node, svc in _get(root, "services").value:
        name = name_node.value
        entry = data["services"][name].get("entrypoint")
        assert entry in (None, ["zenform"]), f"{_rel(path)}: service {name}: entrypoint {entry!r}, not the image's zenform"
        node = _get(svc, "command")
        argv, lines = _scalars(node)
        out.append(Command(path, node.start_mark.line + 1, name, tuple(map(compose_env_default, argv)), lines))
    return out


def _containers(doc: yaml.Node) -> list[yaml.Node]:
    kind = _get(doc, "kind").value
    spec = _get(doc, "spec")
    if kind in WORKLOADS:
        spec = _get(_get(spec, "template"), "spec")
    elif kind != "Pod":
        return []
    return list(_get(spec, "containers").value)


def manifest_commands(path: Path) -> list[Command]:
    out = []
    for doc in yaml.compose_all(path.read_text()):
        if doc is None or _get(doc, "kind") is None:
            continue
        workload = f"{_get(doc, 'kind').value}/{_get(_get(doc, 'metadata'), 'name').value}"
        for c in _containers(doc):
            command = _get(c, "command")
            args = _get(c, "args")
            entry, _ = _scalars(command) if command is not None else ((), ())
            assert entry == ("zenform",), f"{_rel(path)}:{c.start_mark.line + 1}: {workload}: command {list(entry)}, expected [zenform]"
            argv, lines = _scalars(args)
            out.append(Command(path, args.start_mark.line + 1, f"{workload} {_get(c, 'name').value}", argv, lines))
    return out


def patch_commands(kdir: Path) -> list[Command]:
    """The arguments an overlay's JSON 6902 patches put in (the entrypoint stays the base's)."""
    k = yaml.safe_load((kdir / "kustomization.yaml").read_text())
    out = []
    for patch in k.get("patches", []):
        path = kdir / patch["path"]
        for op in yaml.compose(path.read_text()).value:
            if _get(op, "path").value.endswith("/args"):
                node = _get(op, "value")
                argv, lines = _scalars(node)
                out.append(Command(path, node.start_mark.line + 1, f"{patch['target']['kind']}/{patch['target']['name']}",
                                   argv, lines))
    return out


def manifests(kdir: Path) -> list[Path]:
    """The resource files a kustomization names (recursively), in order."""
    k = yaml.safe_load((kdir / "kustomization.yaml").read_text())
    out = []
    for r in k["resources"]:
        p = (kdir / r).resolve()
        out += manifests(p) if p.is_dir() else [p]
    return out


def render(kdir: Path) -> list[dict]:
    """A kustomization's output: its resources, its `labels` (metadata only, as kustomize adds
    them without includeSelectors) and its JSON 6902 patches applied to their targets."""
    k = yaml.safe_load((kdir / "kustomization.yaml").read_text())
    assert set(k) <= {"apiVersion", "kind", "labels", "resources", "patches"}, f"{kdir}: a field render() does not apply"
    out: list[dict] = []
    for r in k["resources"]:
        p = (kdir / r).resolve()
        out += render(p) if p.is_dir() else [d for d in yaml.safe_load_all(p.read_text()) if d]
    for entry in k.get("labels", []):
        assert set(entry) == {"pairs"}, entry
        for d in out:
            d["metadata"].setdefault("labels", {}).update(entry["pairs"])
    for patch in k.get("patches", []):
        t = patch["target"]
        api = f"{t['group']}/{t['version']}" if t.get("group") else t["version"]
        hits = [i for i, d in enumerate(out)
                if (d["apiVersion"], d["kind"], d["metadata"]["name"]) == (api, t["kind"], t["name"])]
        assert len(hits) == 1, f"{kdir / patch['path']}: target {t} matches {len(hits)} resources"
        ops = yaml.safe_load((kdir / patch["path"]).read_text())
        out[hits[0]] = jsonpatch.apply_patch(out[hits[0]], ops)
    return out


def deployment_commands(root: Path = ROOT) -> dict[str, list[Command]]:
    """Every container command of every deployment, by deployment."""
    kube = root / "deploy" / "kubernetes"
    out = {name: compose_commands(root / "docker" / name) for name in COMPOSE_FILES}
    out["kubernetes"] = [c for f in manifests(kube / "base") for c in manifest_commands(f)]
    out["kubernetes-secure"] = patch_commands(kube / "secure")
    out["kubernetes-tools"] = [c for f in sorted(kube.glob(EXTRA_MANIFESTS)) for c in manifest_commands(f)]
    return out


# --- checking a command ------------------------------------------------------------------------

def problems(cmd: Command, parser, data_dir: Path) -> list[str]:
    """What is wrong with one command, each as `FILE:LINE: what` (empty: zenform takes it).

    Container paths are mapped to this machine first: /data (a volume) to `data_dir`, since the
    parser checks that an output path is writable here, and the image's scenarios to the repository's.
    """
    argv = [a.replace("/data/", f"{data_dir}/").replace(IMAGE_SCENARIOS, f"{ROOT}/scenarios/") for a in cmd.argv]
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            args = parser.parse_args(argv)
    except SystemExit as exc:
        message = err.getvalue().strip().splitlines()[-1] if err.getvalue().strip() else f"exit {exc.code}"
        return [f"{_locate(cmd, message)}: {cmd.role}: {message}"]
    found = []
    for ep in [*getattr(args, "connect", []), *getattr(args, "listen", [])]:
        try:
            check_endpoint(ep)
            if getattr(args, "secure", None) and not ep.startswith("tls/"):
                raise BadInput(f"endpoint {ep!r}: secure mode links are TLS only")
        except BadInput as exc:
            found.append(f"{_locate(cmd, ep)}: {cmd.role}: {exc}")
    if args.verb == "world" and not Path(args.scenario).is_file():
        found.append(f"{_locate(cmd, args.scenario)}: {cmd.role}: scenario {args.scenario} is not in the image")
    return found


def _locate(cmd: Command, text: str) -> str:
    """FILE:LINE of the argument the message is about (the list's line if none is named)."""
    text = text.partition("error: ")[2] or text  # past "zenform world: error: "
    for value, line in zip(cmd.argv, cmd.lines, strict=True):
        if value and re.search(rf"(?<![\w/.-]){re.escape(value)}(?![\w/.-])", text):
            return f"{_rel(cmd.file)}:{line}"
    return cmd.where


def all_problems(root: Path, data_dir: Path) -> list[str]:
    parser = build_parser()
    return [p for cmds in deployment_commands(root).values() for c in cmds for p in problems(c, parser, data_dir)]


# --- the tests ---------------------------------------------------------------------------------

def test_every_container_command_is_one_zenform_takes(tmp_path):
    found = all_problems(ROOT, tmp_path)
    assert not found, "\n".join(found)
    cmds = deployment_commands()
    assert {len(v) for v in cmds.values()} and all(cmds.values())
    roles = {name: sorted(c.argv[0] for c in v) for name, v in cmds.items()}
    assert roles["compose.yaml"] == ["record", "robot", "router", "router", "world"]
    assert roles["kubernetes"] == ["record", "robot", "router", "router", "world"]
    assert roles["kubernetes-secure"] == ["record", "robots", "router", "router", "world"]
    assert roles["kubernetes-tools"] == ["info"]


def _bad_copy(tmp_path: Path, rel: str, old: str, new: str) -> tuple[Path, int]:
    """The repository's deployment files copied, with one value changed; the changed line."""
    root = tmp_path / "repo"
    shutil.copytree(DOCKER, root / "docker")
    shutil.copytree(KUBE, root / "deploy" / "kubernetes")
    path = root / rel
    lines = path.read_text().splitlines(keepends=True)
    [at] = [i for i, ln in enumerate(lines) if old in ln][:1]
    lines[at] = lines[at].replace(old, new, 1)
    path.write_text("".join(lines))
    return path, at + 1


@pytest.mark.parametrize(("rel", "old", "new", "why"), [
    ("deploy/kubernetes/base/robots.yaml", '"--lease-ms", "1000"', '"--lease-ms", "0"', "--lease-ms"),
    ("deploy/kubernetes/secure/robots.yaml", '"--ids", "0-8"', '"--ids", "08"', "--ids"),
    ("docker/compose.yaml", '"--wait-recorder"', '"--wait-for-recorder"', "unrecognized arguments"),
    ("deploy/kubernetes/base/world.yaml", '"tcp/zenform-router:7447"', '"tcp/zenform-router"', "expected tcp/HOST:PORT"),
])
def test_a_value_zenforms_parser_refuses_fails_with_its_file_and_line(tmp_path, rel, old, new, why):
    path, line = _bad_copy(tmp_path, rel, old, new)
    found = all_problems(tmp_path / "repo", tmp_path)
    assert len(found) == 1, found
    assert found[0].startswith(f"{path}:{line}: ") and why in found[0], found[0]


def test_the_counts_agree_world_robots_and_slots():
    cmds = deployment_commands()
    parser = build_parser()

    def world(name):
        [w] = [parser.parse_args(c.argv) for c in cmds[name] if c.argv[0] == "world"]
        return w.robots

    assert world("compose.yaml") == 9  # and `robot` replicas are ${ROBOTS:-9}, the same variable
    robot = yaml.safe_load((DOCKER / "compose.yaml").read_text())["services"]["robot"]
    assert robot["deploy"]["replicas"] == "${ROBOTS:-9}"
    assert "${ROBOTS:-9}" in yaml.safe_load((DOCKER / "compose.yaml").read_text())["services"]["world"]["command"]
    [robots] = [d for d in render(KUBE / "base") if d["metadata"]["name"] == "zenform-robots"]
    assert robots["spec"]["replicas"] == world("kubernetes") == world("kubernetes-secure")
    [sup] = [parser.parse_args(c.argv) for c in cmds["kubernetes-secure"] if c.argv[0] == "robots"]
    assert list(sup.ids.ids) == list(range(world("kubernetes-secure")))


# compose ----------------------------------------------------------------------------------------

def compose_validator() -> jsonschema.Validator:
    schema = json.loads(COMPOSE_SCHEMA.read_text())
    assert schema["$schema"].startswith("https://json-schema.org/draft-07/")  # the URI lacks the '#' jsonschema looks up
    jsonschema.Draft7Validator.check_schema(schema)
    return jsonschema.Draft7Validator(schema)


@pytest.mark.parametrize("name", COMPOSE_FILES)
def test_compose_files_validate_against_the_compose_spec(name):
    data = yaml.safe_load((DOCKER / name).read_text())
    errors = [f"{'.'.join(map(str, e.absolute_path))}: {e.message}" for e in compose_validator().iter_errors(data)]
    assert not errors, errors
    for svc_name, svc in data["services"].items():
        deploy = svc.get("deploy", {})
        assert deploy.get("mode", "replicated") in DEPLOY_MODES, svc_name
        assert deploy.get("restart_policy", {}).get("condition", "any") in RESTART_CONDITIONS, svc_name


def test_the_compose_spec_schema_refuses_what_it_should():
    data = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    data["services"]["robot"]["deploy"]["replica"] = 9
    data["services"]["world"]["deploy"]["restart_policy"]["max_attempts"] = [1]
    messages = sorted(e.message for e in compose_validator().iter_errors(data))
    assert len(messages) == 2 and "'replica' does not match" in messages[0], messages


def test_compose_yaml_has_a_stack_deploy_section_a_router_per_node_and_robot_replicas():
    services = yaml.safe_load((DOCKER / "compose.yaml").read_text())["services"]
    assert services["node-router"]["deploy"]["mode"] == "global"
    assert services["robot"]["deploy"]["mode"] == "replicated"  # podman-compose reads replicas only then
    world_side = {"router", "recorder", "world"}  # the `runs` volume is per node: they share one
    for name in world_side:
        assert services[name]["deploy"]["placement"]["constraints"] == ["node.labels.zenform == world"]
    assert services["world"]["deploy"]["restart_policy"]["condition"] == "none"
    assert "placement" not in services["robot"]["deploy"] and "placement" not in services["node-router"]["deploy"]


def _docker_stack_config(path: Path, home: Path) -> subprocess.CompletedProcess:
    docker = shutil.which("docker")
    if docker is None:
        pytest.skip("no docker CLI here: `docker stack config` (stack deploy's loader) not run")
    # stack config loads and checks the file client-side: no engine, no swarm is asked
    return subprocess.run([docker, "stack", "config", "-c", path.name], cwd=path.parent, capture_output=True,
                          text=True, timeout=60, env={"PATH": "/usr/bin:/bin", "HOME": str(home)})


def test_docker_stack_deploy_takes_compose_yaml(tmp_path):
    res = _docker_stack_config(DOCKER / "compose.yaml", tmp_path)
    assert res.returncode == 0, res.stderr
    stack = yaml.safe_load(res.stdout)
    assert stack["services"]["node-router"]["deploy"]["mode"] == "global"
    assert stack["services"]["robot"]["deploy"]["replicas"] == 9
    broken = tmp_path / "broken" / "compose.yaml"  # and it refuses what stack deploy would
    broken.parent.mkdir()
    broken.write_text((DOCKER / "compose.yaml").read_text().replace("replicas: 1", "replicas: one", 1))
    res = _docker_stack_config(broken, tmp_path)
    assert res.returncode != 0 and "replicas must be a integer" in res.stderr, res.stderr


# kubernetes ---------------------------------------------------------------------------------------

def _k8s_errors(docs: list[dict], where: str) -> list[str]:
    out = []
    for d in docs:
        for version in K8S_VERSIONS:
            try:
                kubernetes_validate.validate(d, version, strict=True)
            except kubernetes_validate.ValidationError as e:
                out.append(f"{where}: {d['kind']}/{d['metadata']['name']} (Kubernetes {e.version}): "
                           f"{'.'.join(map(str, e.path))}: {e.message}")
    return out


def test_every_manifest_parses_and_validates_strictly():
    files = manifests(KUBE / "base")
    assert {f.name for f in files} == {"router.yaml", "recorder.yaml", "world.yaml", "robots.yaml"}
    errors = []
    for f in files:
        docs = [d for d in yaml.safe_load_all(f.read_text()) if d]
        assert docs, f
        errors += _k8s_errors(docs, _rel(f))
    errors += _k8s_errors(render(KUBE / "secure"), "deploy/kubernetes/secure (rendered)")
    for f in sorted(KUBE.glob(EXTRA_MANIFESTS)):
        errors += _k8s_errors([d for d in yaml.safe_load_all(f.read_text()) if d], _rel(f))
    assert not errors, "\n".join(errors)


def test_no_yaml_file_under_deploy_escapes_the_checks():
    k = yaml.safe_load((KUBE / "secure" / "kustomization.yaml").read_text())
    checked = {*manifests(KUBE / "base"), *KUBE.glob(EXTRA_MANIFESTS), KUBE / "base" / "kustomization.yaml",
               KUBE / "secure" / "kustomization.yaml", *((KUBE / "secure" / p["path"]).resolve() for p in k["patches"])}
    assert set(KUBE.rglob("*.y*ml")) == {p.resolve() for p in checked}


def test_the_log_reader_mounts_the_recorders_claim():
    [pod] = [d for d in yaml.safe_load_all((KUBE / "read-log.yaml").read_text()) if d]
    [sts] = [d for d in render(KUBE / "base") if d["kind"] == "StatefulSet"]
    [tpl] = sts["spec"]["volumeClaimTemplates"]
    claim = f"{tpl['metadata']['name']}-{sts['metadata']['name']}-0"  # how a StatefulSet names its claims
    assert pod["spec"]["volumes"][0]["persistentVolumeClaim"]["claimName"] == claim
    [rec] = [c for c in deployment_commands()["kubernetes"] if c.argv[0] == "record"]
    assert pod["spec"]["containers"][0]["args"][1] == rec.argv[rec.argv.index("-o") + 1]


def test_strict_validation_refuses_an_unknown_field_and_a_wrong_type():
    [robots] = [d for d in yaml.safe_load_all((KUBE / "base" / "robots.yaml").read_text()) if d]
    robots["spec"]["template"]["spec"]["containers"][0]["argz"] = ["robot"]
    assert _k8s_errors([robots], "x") and "argz" in _k8s_errors([robots], "x")[0]
    del robots["spec"]["template"]["spec"]["containers"][0]["argz"]
    robots["spec"]["replicas"] = "9"
    assert _k8s_errors([robots], "x") and "is not of type 'integer'" in _k8s_errors([robots], "x")[0]


def test_the_manifests_are_the_asked_ones():
    docs = {(d["kind"], d["metadata"]["name"]): d for d in render(KUBE / "base")}
    assert set(docs) == {("Deployment", "zenform-hub"), ("Service", "zenform-hub"), ("DaemonSet", "zenform-router"),
                         ("Service", "zenform-router"), ("Service", "zenform-recorder"),
                         ("StatefulSet", "zenform-recorder"), ("Job", "zenform-world"), ("Deployment", "zenform-robots")}
    assert docs["Service", "zenform-router"]["spec"]["internalTrafficPolicy"] == "Local"
    rec = docs["StatefulSet", "zenform-recorder"]["spec"]
    assert [t["metadata"]["name"] for t in rec["volumeClaimTemplates"]] == ["runs"]
    assert rec["template"]["spec"]["containers"][0]["volumeMounts"] == [{"name": "runs", "mountPath": "/data"}]
    assert rec["template"]["spec"]["securityContext"]["fsGroup"] == 10001  # the image's user writes the volume
    assert "--join" in docs["Deployment", "zenform-robots"]["spec"]["template"]["spec"]["containers"][0]["args"]
    assert docs["Job", "zenform-world"]["spec"]["template"]["spec"]["restartPolicy"] == "Never"
    for d in docs.values():
        for c in _pod(d).get("containers", []):
            assert c["image"] == "zenform:latest" and c["command"] == ["zenform"]
            assert _pod(d)["securityContext"]["runAsUser"] == 10001


def _pod(d: dict) -> dict:
    return d["spec"]["template"]["spec"] if d["kind"] in WORKLOADS else d.get("spec", {})


def test_the_secure_overlay_mounts_the_secret_everywhere_and_is_what_kustomize_renders():
    docs = render(KUBE / "secure")
    for d in docs:
        if d["kind"] not in WORKLOADS:
            continue
        pod = _pod(d)
        assert {"name": "secure", "secret": {"secretName": "zenform-secure", "defaultMode": 0o440}} in pod["volumes"]
        assert pod["securityContext"]["fsGroup"] == 10001
        c = pod["containers"][0]
        assert {"name": "secure", "mountPath": "/run/secrets/zenform", "readOnly": True} in c["volumeMounts"]
        args = build_parser().parse_args(c["args"])
        assert args.secure == "/run/secrets/zenform" and all(e.startswith("tls/") for e in args.connect), c["args"]
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        pytest.skip("no kubectl here: the overlay was rendered by this test alone")
    for kdir in ("base", "secure"):
        res = subprocess.run([kubectl, "kustomize", str(KUBE / kdir)], capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr

        def key(d):
            return d["kind"], d["metadata"]["name"]

        theirs = sorted((d for d in yaml.safe_load_all(res.stdout) if d), key=key)
        assert theirs == sorted(render(KUBE / kdir), key=key), kdir


def test_the_secret_the_docs_make_holds_every_file_the_secure_roles_read(tmp_path):
    """`zenform secure init` with the hosts the README names, its CA key moved off, made into a Secret
    as the README says: each secure role finds its files there, and the names it dials are in
    the router certificate."""
    readme = (KUBE / "README.md").read_text()
    [init] = re.findall(r"zenform secure init sec/ --robots (\d+) --hosts ([\w,.-]+)", readme)
    assert "kubectl create secret generic zenform-secure --from-file=sec/" in readme
    sec = init_secure_dir(tmp_path / "sec", robots=int(init[0]), hosts=init[1].split(","))
    (sec / "ca.key").unlink()
    assert all(re.fullmatch(r"[-._a-zA-Z0-9]+", f.name) for f in sec.iterdir())  # valid Secret keys
    assert sum(f.stat().st_size for f in sec.iterdir()) < 1 << 20  # a Secret holds at most 1 MiB
    parser = build_parser()
    for cmd in deployment_commands()["kubernetes-secure"]:
        args = parser.parse_args(cmd.argv)
        for ep in [*args.connect, *getattr(args, "listen", [])]:
            host = ep.partition("/")[2].rpartition(":")[0]
            assert host == "0.0.0.0" or host in init[1].split(","), (cmd.where, ep)
        idents = ([f"robot-{i}" for i in args.ids.ids] if args.verb == "robots"
                  else [{"router": "router", "world": "world", "record": "recorder"}[args.verb]])
        for ident in idents:
            SecureProfile.load(sec, ident, args.swarm)  # one line (BadInput) on a missing or foreign file
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        pytest.skip("no kubectl here: the Secret itself was not made")
    res = subprocess.run([kubectl, "create", "secret", "generic", "zenform-secure", f"--from-file={sec}/",
                          "--dry-run=client", "-o", "json"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert sorted(json.loads(res.stdout)["data"]) == sorted(f.name for f in sec.iterdir())


# the docs' command sets ----------------------------------------------------------------------------

DOCS = ROOT / "docs" / "across-machines.md"


def _doc_commands() -> list[tuple[int, list[str]]]:
    """(line, argv) of every command in the page's sh blocks, env assignments left out."""
    out, in_block = [], False
    for n, line in enumerate(DOCS.read_text().splitlines(), 1):
        if line.startswith("```"):
            in_block = line.strip() == "```sh"
            continue
        if in_block and line.strip() and not line.startswith("#"):
            for part in re.split(r"\s&&\s", line.split("  #")[0]):
                argv = shlex.split(part)
                while argv and re.fullmatch(r"[A-Z_]+=\S*", argv[0]):
                    argv.pop(0)
                out.append((n, argv))
    return out


def test_every_command_of_the_per_host_sets_is_one_the_tools_take(tmp_path):
    parser = build_parser()
    services = {name: set(yaml.safe_load((DOCKER / name).read_text())["services"]) for name in COMPOSE_FILES}
    k8s = {(d["kind"].lower(), d["metadata"]["name"]) for d in render(KUBE / "base")} | {("pod", "zenform-read-log")}
    seen = set()
    for n, argv in _doc_commands():
        where = f"docs/across-machines.md:{n}: {shlex.join(argv)}"
        seen.add(argv[0])
        if argv[0] == "zenform":
            local = [a.replace("runs/", f"{tmp_path}/runs/") for a in argv[1:]]
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                try:
                    parser.parse_args(local)
                except SystemExit:
                    pytest.fail(f"{where}: {err.getvalue().strip()}")
        elif argv[0] == "kubectl":
            for a in argv:
                if a.startswith("deploy/"):
                    assert (ROOT / a).exists(), where
                m = re.fullmatch(r"(?:job|pod|deployment|daemonset|statefulset)/([\w-]+)", a)
                if m:
                    assert (a.split("/")[0], m.group(1)) in k8s, where
        elif argv[0] == "docker" and "compose" in argv:
            file = argv[argv.index("-f") + 1]
            assert file.startswith("docker/") and (ROOT / file).exists(), where
            verb = next(a for a in argv if a in ("build", "up", "stop", "down"))
            named = [a for a in argv[argv.index(verb) + 1:] if not a.startswith("-") and "=" not in a]
            assert set(named) <= services[Path(file).name], where
    assert {"zenform", "kubectl", "docker"} <= seen
