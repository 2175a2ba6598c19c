"""What a user sees when something is wrong, and how a run ends when it is interrupted or loses a robot."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from tests.conftest import (
    SCENARIOS,
    forked_robots,
    processes_matching,
    wait_until,
    zenform_children,
)
from tests.integration.mcaplog import events, read_log

pytestmark = pytest.mark.integration

GOOD = (SCENARIOS / "uniform_circle.toml").read_text()


def _one_clean_line(res, *needles: str) -> None:
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


# The console script end to end: the installed `zenform` exits 2 with one line and no traceback. Every
# case of each kind is checked in-process in tests/zenform_tests/test_cli_errors.py (`cli.main`).
def test_bad_scenario_is_one_line_and_exit_2(procs, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD.replace("[robots]", "[robots"))
    res = procs.run("run", str(bad), "--out", str(tmp_path / "out"), "--quiet", timeout=60)
    _one_clean_line(res, "bad.toml", "TOML")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.mcap")), "nothing may start"


def test_missing_scenario_file(procs, tmp_path):
    res = procs.run("run", str(tmp_path / "nope.toml"), "--out", str(tmp_path), timeout=60)
    _one_clean_line(res, "nope.toml")


@pytest.mark.parametrize("argv", [
    ["run", "x.toml", "--robots", "many"],
    ["frobnicate"],
])
def test_bad_arguments_are_one_line(procs, argv):
    res = procs.run(*argv, timeout=60)
    _one_clean_line(res)


def test_bad_endpoint_is_one_line(procs):
    res = procs.run("robot", "--id", "0", "--connect", "tcp/nowhere", timeout=60)
    _one_clean_line(res, "tcp/nowhere")


def test_ctrl_c_stops_everything_and_keeps_the_log(procs, tmp_path, swarm):
    out = tmp_path / "out"
    run = procs.start("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(out), "--duration", "600",
                      "--swarm", swarm, "--quiet", name="run")
    log = out / "uniform-circle.mcap"
    assert wait_until(lambda: log.exists() and log.stat().st_size > 20_000, 90), "the run never got going"
    # Every role it started runs on one BLAS thread (zenform.cli.one_blas_thread; none was set here).
    roles = {name: pid for name, pid in zenform_children(run.pid).items() if name in ("world", "record")}
    assert sorted(roles) == ["record", "world"], roles
    for name, pid in roles.items():
        environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        assert b"OPENBLAS_NUM_THREADS=1" in environ, (name, [v for v in environ if b"THREADS" in v])
    os.killpg(run.pid, signal.SIGINT)  # what a terminal's Ctrl-C does to the foreground group
    assert run.wait(60) == 130
    assert wait_until(lambda: not processes_matching(swarm), 5), processes_matching(swarm)
    msgs = read_log(log)  # closed cleanly: the standard reader opens it with its summary
    kinds = [e.kind for e in events(msgs, swarm)]
    assert "run_start" in kinds and "run_end" in kinds


def test_a_robot_that_crashes_takes_nothing_else_down(procs, tmp_path, swarm):
    out = tmp_path / "out"
    summary_path = tmp_path / "summary.json"
    run = procs.start("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(out), "--duration", "30",
                      "--summary-json", str(summary_path), "--swarm", swarm, "--quiet", name="run")
    victim: list[int] = []

    def robot_4_running() -> bool:
        victim[:] = [pid for name, pid in forked_robots(run.pid).items() if name == "robot-4"]
        return bool(victim)

    assert wait_until(robot_4_running, 60)
    # Kill it once the run is under way (the log grows): before, the world would still be
    # waiting for it to come up, and rightly give up.
    mcap = out / "uniform-circle.mcap"
    assert wait_until(lambda: mcap.exists() and mcap.stat().st_size > 200_000, 120)
    os.kill(victim[0], signal.SIGKILL)
    assert run.wait(180) == 0
    summary = json.loads(summary_path.read_text())
    msgs = read_log(Path(summary["log_path"]))
    lost = [e for e in events(msgs, swarm) if e.kind == "robot_lost"]
    assert [e.robot for e in lost] == [4]
    assert summary["ticks"] == 3000  # the world went on to the end
    assert not processes_matching(swarm)


@pytest.mark.parametrize("after_s", [0.0, 0.7])
def test_ctrl_c_during_start_up_even_with_sigint_ignored_by_the_caller(tmp_path, swarm, after_s):
    """CI runners and background jobs start us with SIGINT ignored; Ctrl-C must still stop the run.

    The signal is sent once the launcher has begun (its log folder exists): a signal that
    arrives while Python is still starting, with SIGINT ignored, is lost by any program."""
    import subprocess

    from tests.conftest import ROOT, zenform

    p = subprocess.Popen(zenform("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(tmp_path / "out"),
                                 "--duration", "600", "--swarm", swarm, "--quiet"),
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT,
                         start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert wait_until(lambda: (tmp_path / "out" / "uniform-circle.logs").exists(), 60)
        time.sleep(after_s)
        os.killpg(p.pid, signal.SIGINT)
        assert p.wait(60) == 130
        assert "Traceback" not in p.stderr.read().decode()
        assert wait_until(lambda: not processes_matching(swarm), 10), processes_matching(swarm)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        for line in processes_matching(swarm):
            os.kill(int(line.split()[0]), signal.SIGKILL)


# --- output paths: refused before anything connects or starts --------------------------------------

def _dead_endpoint() -> list[str]:
    from tests.conftest import free_port

    return ["--connect", f"tcp/127.0.0.1:{free_port()}"]  # nobody listens: a connection attempt would wait


@pytest.mark.parametrize("argv", [
    ["record", "-o", "{f}/sub.mcap", "@"],
    ["run", str(SCENARIOS / "uniform_circle.toml"), "--out", "{f}"],
], ids=lambda argv: " ".join(a for a in argv[:3] if not a.startswith(("{", "/"))))
def test_a_bad_output_path_is_refused_before_anything_starts(procs, tmp_path, argv):
    """A path under a regular file: one line, exit 2, at once: no router is waited for (nobody
    listens at the endpoint), no run is started. Every verb's case: tests/zenform_tests/test_cli_errors.py."""
    a_file = tmp_path / "a-file"
    a_file.write_text("a regular file\n")
    args = [a.format(f=a_file, d=tmp_path) for a in argv]
    args = [x for a in args for x in (_dead_endpoint() if a == "@" else [a])]
    res = procs.run(*args, timeout=30)
    _one_clean_line(res, "cannot write")
    assert str(a_file) in res.stderr or str(tmp_path) in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"], "nothing may be written"


@pytest.mark.parametrize("argv", [["record", "-o", "{ro}/run.mcap", "@"],
                                  ["run", str(SCENARIOS / "uniform_circle.toml"), "--out", "{ro}/runs"]])
def test_an_output_path_on_a_read_only_mount_is_refused(tmp_path, argv):
    """Root may write anywhere the permission bits say no, but not on a read-only mount: one made for
    this test only, in a mount namespace of its own (it goes with the process)."""
    import shutil
    import subprocess

    from tests.conftest import ROOT, zenform

    ro = tmp_path / "ro"
    ro.mkdir()
    args = [x for a in argv for x in (_dead_endpoint() if a == "@" else [a.format(ro=ro)])]
    namespace = ["unshare", "--mount", "--propagation", "private", "sh", "-c",
                 'mount -t tmpfs -o ro,size=1m tmpfs "$0" && exec "$@"', str(ro)]
    if shutil.which("unshare") is None:
        pytest.skip("no unshare here")
    probe = subprocess.run([*namespace, "true"], capture_output=True, text=True, timeout=30)
    if probe.returncode != 0:
        pytest.skip(f"cannot make a read-only mount in a namespace here: {probe.stderr.strip()}")
    res = subprocess.run([*namespace, *zenform(*args)], capture_output=True, text=True, cwd=ROOT, timeout=30)
    _one_clean_line(res, "cannot write", "read-only file system")
