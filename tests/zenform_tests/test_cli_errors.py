"""What a user sees when an argument, a scenario or an output path is wrong: exit code 2 and one
line, before anything starts or is written. In-process (`zenform.cli.main(argv)`, what the console
script runs); tests/integration/test_cli.py keeps a few of these as subprocesses, the end-to-end
proof that the installed `zenform` exits 2 with that one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import SCENARIOS, free_port
from tests.inproc import one_clean_line, run_main

GOOD = (SCENARIOS / "uniform_circle.toml").read_text()


# Moved from tests/integration/test_cli.py (one `zenform run` subprocess each; the TOML case stays there).
@pytest.mark.parametrize(("edit", "needles"), [
    (lambda s: s.replace('kind = "uniform"\nradius_m = 100.0',
                         'kind = "spacings"\nangles_rad = [0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7]\n'
                         'radii_m = [100.0, 100.0, 100.0, 100.0, 100.0, 100.0, 100.0, 100.0, 100.0]'),
     ["formation.angles_rad", "2π"]),
    (lambda s: s.replace("radius_m = 100.0", "radius_m = -5.0"), ["formation.radius_m"]),
    (lambda s: s.replace('kind = "uniform"', 'kind = "hexagon"'), ["formation.kind", "hexagon"]),
    (lambda s: s.replace('kind = "uniform"\nradius_m = 100.0',
                         'kind = "spacings"\nangles_rad = [3.14159265358979, 3.14159265358979]\n'
                         'radii_m = [100.0, 100.0]'), ["formation", "9"]),
    (lambda s: s.replace("k_r = 1.0", "k_r = \"fast\""), ["control.k_r"]),
    (lambda s: s + "\n[extra]\nfoo = 1\n", ["extra"]),
    (lambda s: s.replace("[robots]", "[robots"), ["TOML"]),
])
def test_bad_scenario_is_one_line_and_exit_2(tmp_path, edit, needles):
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(GOOD))
    code, err = run_main(["run", str(bad), "--out", str(tmp_path / "out"), "--quiet"])
    one_clean_line(code, err, "bad.toml", *needles)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.mcap")), "nothing may start"


def test_missing_scenario_file(tmp_path):
    one_clean_line(*run_main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path)]), "nope.toml")


@pytest.mark.parametrize("argv", [
    ["run"],
    ["run", "x.toml", "--robots", "many"],
    ["run", "x.toml", "--duration", "-3"],
    ["robot"],
    ["robot", "--id", "-1"],
    ["frobnicate"],
])
def test_bad_arguments_are_one_line(argv):
    one_clean_line(*run_main(argv))


def test_bad_endpoint_is_one_line():
    one_clean_line(*run_main(["robot", "--id", "0", "--connect", "tcp/nowhere"]), "tcp/nowhere")


# Moved from tests/integration/test_faults.py (a `zenform run` subprocess each).
@pytest.mark.parametrize(("fault", "needle"), [
    ('kind = "kill"\nrobots = [12]\nstart_s = 1.0', "faults[0].robots: robot 12 does not exist"),
    ('kind = "drop"\nprobability = 0.1\nstart_s = 5.0\nend_s = 2.0', "faults[0].end_s: must be after start_s"),
    ('kind = "gremlin"\nstart_s = 1.0', "faults[0].kind: unknown kind 'gremlin'"),
])
def test_bad_fault_plan_is_refused_before_anything_starts(tmp_path, fault, needle):
    path = tmp_path / "uniform_circle.toml"
    path.write_text(GOOD + f"\n[[faults]]\n{fault}\n")
    code, err = run_main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    one_clean_line(code, err, needle)
    assert not (tmp_path / "out").exists()


# --- output paths: refused before anything connects or starts (moved from test_cli.py) ---------------

def _dead_endpoint() -> list[str]:
    return ["--connect", f"tcp/127.0.0.1:{free_port()}"]  # nobody listens: a connection attempt would wait


@pytest.mark.parametrize("argv", [
    ["record", "-o", "{f}/sub.mcap", "@"],
    ["record", "-o", "{d}", "@"],
    ["world", str(SCENARIOS / "uniform_circle.toml"), "--summary-json", "{f}/s.json", "@"],
    ["world", str(SCENARIOS / "uniform_circle.toml"), "--timing-json", "{f}/t.json", "@"],
    ["replay", "{f}", "--stats-json", "{f}/x.json", "@"],
    ["robots", "--ids", "0-1", "--log-dir", "{f}/logs", "@"],
    ["run", str(SCENARIOS / "uniform_circle.toml"), "--out", "{f}"],
    ["run", str(SCENARIOS / "uniform_circle.toml"), "--out", "{d}/out", "--summary-json", "{f}/s.json"],
    ["plot", "{f}", "--out", "{f}/plots"],
    ["recover", "{f}", "-o", "{f}/fixed.mcap"],
    ["secure", "init", "{f}/sec", "--robots", "2"],
    ["bench", "--json", "{f}/b.json", "--only", "world"],
], ids=lambda argv: " ".join(a for a in argv[:3] if not a.startswith(("{", "/"))))
def test_a_bad_output_path_is_refused_before_anything_starts(tmp_path: Path, argv):
    """A path under a regular file, or a directory where a file goes: one line, exit 2, at once:
    no router is waited for (nobody listens at the endpoint), no run is started."""
    a_file = tmp_path / "a-file"
    a_file.write_text("a regular file\n")
    args = [a.format(f=a_file, d=tmp_path) for a in argv]
    args = [x for a in args for x in (_dead_endpoint() if a == "@" else [a])]
    code, err = run_main(args)
    one_clean_line(code, err, "cannot write")
    assert str(a_file) in err or str(tmp_path) in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"], "nothing may be written"


# --- moved from tests/integration/test_hosts.py ------------------------------------------------

@pytest.mark.parametrize(("argv", "needle"), [
    (["robots", "--ids", "0-2", "--connect", "tcp/nohost"], "expected tcp/HOST:PORT"),
    (["robots", "--ids", "0-2", "--connect", "carrier-pigeon"], "expected PROTO/HOST:PORT"),
    (["robots", "--ids", "2-0"], "argument --ids: range '2-0' runs backwards"),
    (["robots", "--ids", "0-2", "--count", "3", "--join"], "either --ids"),
    (["robots", "--count", "3"], "add --join"),
    (["robots", "--count", "3", "--join", "--relay", "--host", "a.b"], "argument --host: expected 1-64 letters"),
    (["robot"], "one of the arguments --id --join is required"),
    (["robot", "--id", "1", "--join"], "not allowed with argument"),
    (["world", str(SCENARIOS / "uniform_circle.toml"), "--start-after", "0"], "expected a number of robots"),
    (["world", str(SCENARIOS / "uniform_circle.toml"), "--start-after", "soon"], "expected a number of robots"),
    (["world", str(SCENARIOS / "uniform_circle.toml"), "--start-after", "12"], "the scenario has 9 robots"),
    (["relay", "--robots", "x"], "argument --robots: expected robot ids such as 3, 0-4 or 0,2,5-7, got 'x'"),
    (["relay", "--robots", "0-2", "--host", "b"], "--robots and --host"),
    (["relay", "--name", "a/b"], "argument --name: expected 1-64 letters"),
])
def test_bad_arguments_of_the_host_roles(argv, needle):
    one_clean_line(*run_main(argv), needle)


def test_an_output_directory_that_is_a_file_is_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    for argv in (["run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(blocker)],
                 ["robots", "--ids", "0-1", "--log-dir", str(blocker / "logs")]):
        line = one_clean_line(*run_main(argv), "error:")
        assert str(blocker) in line, line


# --- moved from tests/integration/test_models.py -----------------------------------------------

UNICYCLE = (SCENARIOS / "unicycle_circle.toml").read_text()


@pytest.mark.parametrize(("edit", "needles"), [
    (lambda s: s.replace('model = "unicycle"', 'model = "tank"'), ["robots.model", "unknown model 'tank'"]),
    (lambda s: s.replace("offset_m = 1.0", "offset_m = 0.0"), ["robots.offset_m", "> 0"]),
    (lambda s: s.replace("offset_m = 1.0", "offset_m = 80.0"), ["robots.offset_m", "minimum separation", "68.4"]),
    (lambda s: s.replace("max_turn_rate_rad_s = 1.5", "max_turn_rate_rad_s = -1"), ["robots.max_turn_rate_rad_s"]),
    (lambda s: s.replace("max_speed_mps = 40.0", "max_speed_mps = 40.0\nmax_accel_mps2 = 3.0"),
     ["robots.max_accel_mps2", "not a key of model 'unicycle'"]),
    (lambda s: s.replace("k_theta = 1.0", "k_theta = 1.0\nomega0 = 2.0"),
     ["robots.max_speed_mps", "cannot keep up", "200"]),
    (lambda s: s.replace("k_theta = 1.0", "k_theta = 1.0\nomega0 = 0.35"),
     ["robots.max_turn_rate_rad_s", "cannot keep up"]),
])
def test_bad_model_keys_are_one_line_and_exit_2(tmp_path, edit, needles):
    bad = tmp_path / "bad.toml"
    text = edit(UNICYCLE)
    if "omega0 = 0.35" in text:
        text = text.replace("max_turn_rate_rad_s = 1.5", "max_turn_rate_rad_s = 0.3")
    bad.write_text(text)
    code, err = run_main(["run", str(bad), "--out", str(tmp_path / "out"), "--quiet"])
    one_clean_line(code, err, "bad.toml", *needles)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.mcap")), "nothing may start"


def test_a_double_integrator_too_weak_for_its_disturbance_is_refused(tmp_path):
    bad = tmp_path / "weak.toml"
    bad.write_text((SCENARIOS / "double_integrator_disturbed.toml").read_text()
                   .replace("max_accel_mps2 = 20.0", "max_accel_mps2 = 0.5"))
    code, err = run_main(["run", str(bad), "--out", str(tmp_path / "out"), "--quiet"])
    one_clean_line(code, err, "robots.max_accel_mps2: 0.5 m/s² cannot hold the formation: it needs 0.8606 m/s²")


# --- moved from tests/integration/test_small_swarms.py -----------------------------------------

@pytest.mark.parametrize(("args", "says"), [
    (["run", str(SCENARIOS / "kill_and_restart.toml"), "--robots", "1"], "robot 3 does not exist"),
    (["run", str(SCENARIOS / "order_counterexample.toml"), "--robots", "2"], "robots.initial.xy"),
    (["world", str(SCENARIOS / "uniform_circle.toml"), "--robots", "1", "--start-after", "2"], "--start-after 2"),
    (["run", str(SCENARIOS / "uniform_circle.toml"), "--robots", "0"], "robots.count"),
])
def test_a_size_the_scenario_cannot_take_is_refused_in_one_line(tmp_path, args: list[str], says: str) -> None:
    one_clean_line(*run_main([*args, *(["--out", str(tmp_path / "out")] if args[0] == "run" else [])]), says)


# --- moved from tests/integration/test_bench.py ------------------------------------------------

@pytest.mark.parametrize("args", [("--robots", "9,x"), ("--only", "speed"), ("--only", "run,bare"),
                                  ("--rounds", "0"), ("--seconds", "nan")])
def test_bench_refuses_bad_arguments_in_one_line(args) -> None:
    code, err = run_main(["bench", *args])
    one_clean_line(code, err)
    assert err.startswith("zenform bench: error: "), err


def test_bench_refuses_robot_hosts_it_cannot_fill_before_it_starts(tmp_path) -> None:
    out = tmp_path / "bench"
    code, err = run_main(["bench", "--only", "hosts", "--hosts", "2,8", "--hosts-robots", "4,30", "--out", str(out)])
    one_clean_line(code, err, "--hosts-robots 4 cannot fill --hosts 8")
    assert not out.exists()  # refused before anything ran or was written
