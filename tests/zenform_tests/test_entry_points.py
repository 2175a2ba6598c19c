"""The roles' own entry points (`zenform.roles`, `zenform.host.robots`, `zenform.host.chaos`) and
the CLI over them: a forked robot starts from its role without the parser of every verb, the
robot's own parser is the `zenform robot` verb's, each role takes a frozen typed config, the
host and bench packages never import the CLI, and no module is over 700 lines."""

from __future__ import annotations

import ast
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from zenform import cli
from zenform.host import chaos, robots
from zenform.roles import recorder, relay, robot, world
from zenform.roles.common import ZenohOptions

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "zenform"
# What only the CLI's parser of every verb imports: none of it may be in a robot that was forked.
VERB_MODULES = ["zenform.cli", "zenform.cli.roles", "zenform.cli.swarm", "zenform.cli.logs", "zenform.cli.live",
                "zenform.host.chaos", "zenform.host.soak", "zenform.host.robots", "zenform.bench.measure",
                "zenform.logs.recover", "zenform.study.cli", "zenform.secure", "zenform.roles.world",
                "zenform.roles.recorder"]


def _modules_after(code: str) -> dict:
    """sys.modules' names, and what `code` printed as JSON, in a fresh interpreter."""
    probe = f"import json, sys\n{code}\nprint(json.dumps({{'modules': sorted(sys.modules), 'out': out}}))"
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.splitlines()[-1])


def test_a_forked_robot_starts_from_its_role_not_from_the_cli():
    """What the fork server imports before it forks (its PRELOAD, robot_entry last, which builds
    the robot's parser) holds no module of the CLI or of another verb; the parser it built is
    `zenform robot`'s and parses a robot's arguments."""
    got = _modules_after("from zenform.host.spawn import PRELOAD\n"
                         "import importlib\n"
                         "for name in PRELOAD: importlib.import_module(name)\n"
                         "from zenform.host import robot_entry\n"
                         "a = robot_entry.PARSER.parse_args(['--id', '3', '--connect', 'tcp/127.0.0.1:7447'])\n"
                         "out = [PRELOAD, robot_entry.PARSER.prog, a.id, a.connect]")
    preload, prog, rid, connect = got["out"]
    assert "zenform.roles.robot" in preload and "zenform.cli" not in preload
    assert (prog, rid, connect) == ("zenform robot", 3, ["tcp/127.0.0.1:7447"])
    assert "zenform.host.robot_entry" in got["modules"] and "agents.robot" in got["modules"]
    assert not [m for m in VERB_MODULES if m in got["modules"]]


def test_the_cli_still_loads_everything_a_verb_needs():
    """The check above can fail: building the CLI's parser imports those verb modules."""
    got = _modules_after("from zenform.cli import build_parser\nbuild_parser()\nout = None")
    assert {"zenform.cli", "zenform.host.chaos", "zenform.host.robots", "zenform.bench.measure"} <= set(got["modules"])


def _verbs(parser) -> dict:
    return next(a for a in parser._actions if a.dest == "verb").choices


def test_each_verb_alone_is_parsed_as_by_the_whole_parser():
    """`zenform VERB ...` builds VERB's subcommand alone: the same flags, defaults and help as in
    the whole parser, and REGISTRARS names every verb once, in `zenform --help`'s order."""
    whole = _verbs(cli.build_parser())
    named = [v for verbs, _m, _f in cli.REGISTRARS for v in verbs]
    assert named == list(whole)
    for verbs, _module, _function in cli.REGISTRARS:
        for verb in verbs:
            alone = _verbs(cli.build_parser(verb))
            assert set(alone) == set(verbs), verb
            assert alone[verb].format_help() == whole[verb].format_help(), verb
    assert list(_verbs(cli.build_parser("frobnicate"))) == list(whole)  # an unknown verb: told the real ones


@pytest.mark.parametrize("argv", [["world", "scenarios/uniform_circle.toml", "--help"], ["robot", "--help"],
                                  ["record", "--help"], ["frobnicate"]])
def test_a_verb_imports_no_other_verbs_modules(argv):
    """`main` parses with the verb's parser alone: `zenform world` pays for none of the soak,
    the bench or the recorder (the whole parser imports them: the test above)."""
    got = _modules_after("from zenform import cli\n"
                         f"try:\n    cli.main({argv!r})\nexcept SystemExit as e:\n    code = e.code\n"
                         "out = code")
    others = {"zenform.host.soak", "zenform.bench.measure", "zenform.host.chaos", "zenform.study.cli",
              "zenform.logs.recover", "zenform.secure", "zenform.cli.live"}
    if argv[0] == "frobnicate":
        assert got["out"] == 2 and others <= set(got["modules"])
    else:
        assert got["out"] == 0 and not others & set(got["modules"]), others & set(got["modules"])


def _robot_subparser():
    sub = next(a for a in cli.build_parser()._actions if a.dest == "verb")
    return sub.choices["robot"]


def test_the_robots_own_parser_is_the_robot_verbs():
    assert robot.parser().format_help() == _robot_subparser().format_help()


@pytest.mark.parametrize("argv", [["--id", "x"], [], ["--id", "3", "--join"], ["--id", "3", "--lease-ms", "0"],
                                  ["--id", "3", "--host", "a b"], ["--id", "3", "--bogus"]])
def test_a_robot_refuses_bad_arguments_as_the_robot_verb_does(argv, capsys):
    with pytest.raises(SystemExit) as by_cli:
        cli.main(["robot", *argv])
    from_cli = capsys.readouterr()
    with pytest.raises(SystemExit) as by_role:
        robot.run_argv(argv)
    from_role = capsys.readouterr()
    assert by_cli.value.code == by_role.value.code == 2
    assert from_role.err == from_cli.err and "error: " in from_role.err
    assert from_role.err.count("\n") == 1


def test_a_robot_refuses_a_bad_option_pair_in_one_line_before_any_session(capsys):
    """Refused by the role's main (exit 2, one line), the same through the verb and without it."""
    argv = ["--id", "3", "--domain-id", "4", "--connect", "tcp/127.0.0.1:1"]
    assert cli.main(["robot", *argv]) == 2
    from_cli = capsys.readouterr().err
    assert robot.run_argv(argv) == 2
    assert capsys.readouterr().err == from_cli == "zenform: error: --domain-id: only with --ros2-controller\n"


def _parse(verb: str, *argv: str):
    return cli.build_parser().parse_args([verb, *argv])


def test_each_role_takes_a_frozen_typed_config_made_from_its_verbs_flags(tmp_path):
    zenoh = ["--connect", "tcp/127.0.0.1:7000", "--swarm", "s1", "--lease-ms", "500"]
    want_zenoh = ZenohOptions(connect=("tcp/127.0.0.1:7000",), swarm="s1", lease_ms=500)
    configs = {
        world: world.config_from(_parse("world", "sc.toml", "--start-after", "5", "--start-after", "30s",
                                        "--start-after", "3", "--listen", "tcp/127.0.0.1:7001", *zenoh)),
        robot: robot.config_from(_parse("robot", "--join", "--host", "h1", *zenoh)),
        robots: robots.config_from(_parse("robots", "--ids", "0-2", "--log-dir", str(tmp_path), *zenoh)),
        relay: relay.config_from(_parse("relay", "--robots", "0,2", *zenoh)),
        recorder: recorder.config_from(_parse("record", "-o", str(tmp_path / "r.mcap"), "--skip-sensing",
                                              "--split-size", "2kB", *zenoh)),
    }
    for role, config in configs.items():
        assert dataclasses.is_dataclass(config) and type(config).__dataclass_params__.frozen, role  # type: ignore[attr-defined]
        assert callable(role.main)
        with pytest.raises(dataclasses.FrozenInstanceError):
            config.zenoh = ZenohOptions()  # type: ignore[misc]
    w = configs[world]
    assert (w.start_after_robots, w.start_after_s) == (3, 30.0)  # the last of each kind, as before
    assert w.zenoh == dataclasses.replace(want_zenoh, listen=("tcp/127.0.0.1:7001",))
    assert configs[robot].join and configs[robot].id is None and configs[robot].host == "h1"
    assert configs[robot].zenoh == want_zenoh
    assert configs[robots].ids is not None and configs[robots].ids.ids == (0, 1, 2)
    assert configs[relay].robots == (0, 2)
    rec = configs[recorder]
    assert (rec.sensing, rec.split_size, rec.split()) == (False, 2000, True)
    plan = tmp_path / "plan.toml"
    plan.write_text('[[faults]]\nkind = "kill"\nrobots = "1"\nstart_s = 0.5\n')
    c = chaos.config_from(_parse("chaos", str(plan), "--timeout", "3", *zenoh))
    assert dataclasses.is_dataclass(c) and c.timeout_s == 3.0 and c.zenoh == want_zenoh
    assert [dict(f) for f in c.plan] == [{"kind": "kill", "robots": "1", "start_s": 0.5}]


def test_a_supervisor_forwards_its_zenoh_options_to_its_robots():
    z = ZenohOptions(connect=("tcp/10.0.0.1:7447",), swarm="s2", lease_ms=300, secure="sec", connect_timeout=2.5)
    assert z.forward() == ["--connect", "tcp/10.0.0.1:7447", "--swarm", "s2", "--lease-ms", "300",
                           "--connect-timeout", "2.5", "--secure", "sec"]
    assert ZenohOptions().forward() == ["--connect", "tcp/127.0.0.1:7447", "--swarm", "default"]
    assert ZenohOptions(secure="sec").forward()[:2] == ["--connect", "tls/127.0.0.1:7447"]


def _imports(path: Path) -> set[str]:
    """Every module `path` imports, at its top or inside a function (relative ones resolved)."""
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts)
    if path.name == "__init__.py":
        package = package.rsplit(".", 1)[0] + ".__init__"
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[:-node.level]
                base = ".".join(parent + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return names


@pytest.mark.parametrize("package", ["host", "bench", "roles"])
def test_the_host_bench_and_roles_packages_never_import_the_cli(package):
    """No import circle zenform.cli <-> host <-> bench: below the CLI nothing imports it, lazy
    imports included."""
    files = sorted((PACKAGE / package).rglob("*.py"))
    assert files
    bad = {str(f.relative_to(ROOT)): sorted(m for m in _imports(f) if m == "zenform.cli" or m.startswith("zenform.cli."))
           for f in files}
    assert not {f: m for f, m in bad.items() if m}


def test_the_import_scan_sees_the_cli_where_it_is_imported():
    assert "zenform.cli" in _imports(PACKAGE / "__main__.py")
    assert "zenform.roles.robot" in _imports(PACKAGE / "host" / "robot_entry.py")


def test_no_module_is_over_700_lines():
    """Every module of every package (protocol, agents, world, zenform) is at most 700 lines."""
    modules = [f for pkg in ("protocol", "agents", "world", "zenform") for f in (ROOT / pkg).rglob("*.py")]
    assert len(modules) > 100  # the scan sees the packages
    long = {str(f.relative_to(ROOT)): n for f in modules if (n := len(f.read_text().splitlines())) > 700}
    assert long == {}


def test_a_zenform_process_takes_one_blas_thread_unless_the_user_chose_a_count():
    environ: dict[str, str] = {"PATH": "/bin"}
    assert cli.one_blas_thread(environ) and environ["OPENBLAS_NUM_THREADS"] == "1"
    for name in cli.BLAS_THREAD_VARIABLES:
        chosen = {name: "3"}
        assert not cli.one_blas_thread(chosen) and chosen == {name: "3"}, name
    empty = {"OMP_NUM_THREADS": ""}  # set but empty: no choice (OpenBLAS ignores it too)
    assert cli.one_blas_thread(empty) and empty["OPENBLAS_NUM_THREADS"] == "1"
