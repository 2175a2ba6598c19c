"""Progress bars: on a terminal every long verb draws one (rich, on stderr) with its real total;
on a pipe, or with --quiet, none; stdout stays the verb's own lines."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT, SCENARIOS, free_port, on_a_terminal

pytestmark = pytest.mark.integration

BAR = "━"  # rich's bar character


def _on_a_terminal(procs, *args: str, cols: int = 120, rows: int = 40, timeout: float = 180):
    """`zenform ARGS` with stderr on a pseudo-terminal (pyte plays the terminal) and stdout on a pipe:
    (exit code, the screen's lines, stdout, every byte the terminal got)."""
    p, raw, screen = on_a_terminal(procs, list(args), cols=cols, rows=rows, timeout=timeout, cwd=ROOT)
    out = p.stdout.read().decode() if p.stdout else ""
    return p.wait(30), screen, out, raw


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    """A short real run, and the bar `zenform run` drew for it on a terminal."""
    from tests.conftest import Procs

    tmp = tmp_path_factory.mktemp("progress")
    ps = Procs(tmp)
    try:
        swarm = "bars" + str(free_port())
        code, screen, out, raw = _on_a_terminal(ps, "run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(tmp),
                                                "--duration", "3", "--robots", "4", "--swarm", swarm)
        assert code == 0, raw.decode(errors="replace")[-2000:]
        yield tmp / "uniform-circle.mcap", screen, out
    finally:
        ps.cleanup()


def _bar_lines(screen: list[str], label: str) -> list[str]:
    return [ln for ln in screen if ln.lstrip().startswith(label) and BAR in ln]


def test_run_draws_a_rich_bar_of_its_ticks(run_log):
    log, screen, out = run_log
    assert log.exists()
    bars = _bar_lines(screen, "run: t =")
    assert bars and "100%" in bars[-1] and "300/300" in bars[-1], screen
    assert BAR not in out and "\x1b" not in out  # the summary on stdout is plain


@pytest.mark.parametrize(("verb", "extra", "label", "total"), [
    ("info", [], "info: reading", None),
    ("resim", [], "resim: ticks", "301/301"),
    ("plot", ["--out", "PLOTS"], "plot: figures", "4/4"),
    ("recover", ["-o", "FIXED"], "recover", None),
])
def test_a_log_verb_draws_a_bar_on_a_terminal_only(procs, run_log, tmp_path, verb, extra, label, total):
    log, _, _ = run_log
    extra = [str(tmp_path / "plots") if a == "PLOTS" else str(tmp_path / "fixed.mcap") if a == "FIXED" else a
             for a in extra]
    code, screen, out, raw = _on_a_terminal(procs, verb, str(log), *extra)
    assert code == 0, raw.decode(errors="replace")
    bars = _bar_lines(screen, label)
    assert bars and "100%" in bars[-1], screen
    if total:
        assert total in bars[-1]
    assert BAR not in out and "\x1b" not in out
    # on a terminal with --quiet, and on a pipe: no bar, no escape codes
    code, screen, _out, raw = _on_a_terminal(procs, verb, str(log), *extra, "--quiet")
    assert code == 0 and BAR.encode() not in raw and not _bar_lines(screen, label), screen
    piped = procs.run(verb, str(log), *extra, timeout=180)
    assert piped.returncode == 0 and BAR not in piped.stderr and "\x1b" not in piped.stderr, piped.stderr


def test_replay_draws_a_bar_of_log_time(procs, run_log):
    log, _, _ = run_log
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs.start("router", "--listen", endpoint, name="router")
    args = ("replay", str(log), "--connect", endpoint, "--max-speed", "--wait-subscribers", "0")
    code, screen, _out, raw = _on_a_terminal(procs, *args)
    assert code == 0, raw.decode(errors="replace")
    bars = _bar_lines(screen, "replay (log time)")
    assert bars and "100%" in bars[-1] and " s " in bars[-1], screen
    piped = procs.run(*args, "--quiet", timeout=120)
    assert piped.returncode == 0 and BAR not in piped.stderr and "replayed" in piped.stderr


def test_bench_draws_a_bar_of_its_stages(procs, tmp_path):
    args = ("bench", "--only", "world-step", "--world-robots", "5,10", "--out", str(tmp_path / "b"))
    code, screen, out, raw = _on_a_terminal(procs, *args)
    assert code == 0, raw.decode(errors="replace")
    bars = _bar_lines(screen, "bench:")
    assert bars and "2/2" in bars[-1] and "100%" in bars[-1], screen
    assert out.startswith("zenform bench: ") and BAR not in out  # the table, on stdout
    code, _screen, _out, raw = _on_a_terminal(procs, *args, "--quiet")
    assert code == 0 and BAR.encode() not in raw


def test_a_robot_process_does_not_import_rich():
    res = subprocess.run([sys.executable, "-X", "importtime", "-m", "zenform", "robot", "--help"],
                         capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert res.returncode == 0
    imported = {line.split("|")[-1].strip() for line in res.stderr.splitlines() if "|" in line}
    assert "zenform.cli" in imported
    assert not {m for m in imported if m == "rich" or m.startswith("rich.")}
    assert "zenform.progress" not in imported


def test_zenoh_logs_follow_rust_log(procs):
    """RUST_LOG=debug: Zenoh's own log lines on a real process's stderr (never on its stdout, which
    Zenoh itself would write them to); by default, none."""
    def router_output(env_extra: dict) -> tuple[str, str]:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"} | env_extra
        p = subprocess.Popen([sys.executable, "-m", "zenform", "router", "--listen", endpoint],
                             stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             start_new_session=True, cwd=ROOT, env=env)
        procs.procs.append(p)
        time.sleep(2.0)
        procs.stop(p)
        out, err = p.communicate(timeout=10)
        return out.decode(errors="replace"), err.decode(errors="replace")

    out, err = router_output({"RUST_LOG": "debug"})
    assert "zenoh::" in err and "DEBUG" in err, err[:2000]
    assert "zenoh::" not in out, out[:2000]
    out, err = router_output({})
    assert "zenoh::" not in err + out and "DEBUG" not in err, err[:2000]
    assert "listening on" in err


def test_zenoh_logs_keep_off_the_summary_on_stdout(procs, tmp_path, monkeypatch):
    monkeypatch.setenv("RUST_LOG", "info")  # procs.run's process inherits it, and its children
    res = procs.run("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(tmp_path), "--duration", "0.5",
                    "--robots", "2", "--swarm", f"rl{free_port()}", timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("uniform-circle: 2 robots, 50 ticks") and "zenoh::" not in res.stdout, res.stdout
    logs = tmp_path / "uniform-circle.logs"
    assert all("zenoh::" in (logs / f"{name}.log").read_text() for name in ("world", "recorder", "robot-0"))
