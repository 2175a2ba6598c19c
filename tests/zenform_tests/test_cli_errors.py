"""What a user sees when an argument, a scenario or an output path is wrong: exit code 2 and one
line, before anything starts or is written. In-process (`zenform.cli.main(argv)`, what the console
script runs); tests/integration/test_cli.py keeps a few of these as subprocesses, the end-to-end
proof that the installed `zenform` exits 2 with that one line."""

from __future__ import annotations

import contextlib
import io
import signal
from pathlib import Path

import pytest

from tests.conftest import SCENARIOS, free_port
from zenform import cli

GOOD = (SCENARIOS / "uniform_circle.toml").read_text()


class _Hung(Exception):
    pass


def run_main(argv: list[str]) -> tuple[int, str]:
    """`zenform ARGV` in this process: (exit code, stderr). An alarm turns a verb that got past its
    checks and would wait or run (a regression) into a failure instead of a hang."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM)}

    def hung(signum, frame):
        raise _Hung(f"zenform {' '.join(argv)} did not stop within 20 s: it got past its checks")

    signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)
    err, out = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                code = cli.main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 2
    finally:
        signal.alarm(0)
        for s, h in saved.items():  # verbs install their own SIGINT/SIGTERM handlers
            signal.signal(s, h)
    return code, err.getvalue()


def one_clean_line(code: int, stderr: str, *needles: str) -> str:
    assert code == 2, (code, stderr)
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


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
