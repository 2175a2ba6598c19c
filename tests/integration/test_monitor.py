"""`zenform monitor` against a live swarm: robots, errors, command ages, rates, events."""

from __future__ import annotations

import pytest

from tests.conftest import SCENARIOS, free_port, on_a_terminal

pytestmark = pytest.mark.integration


def test_monitor_shows_a_running_swarm(procs, tmp_path, swarm):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = procs.start("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(tmp_path), "--listen", endpoint,
                      "--swarm", swarm, "--duration", "120", "--quiet", name="run")
    res = procs.run("monitor", "--connect", endpoint, "--swarm", swarm, "--duration", "6", "--interval", "0.5",
                    "--plain", timeout=60)
    assert res.returncode == 0, res.stderr
    text = "zenform monitor" + res.stdout.split("zenform monitor")[-1]  # the last snapshot
    assert "world up" in text and "robots alive 9/9" in text
    assert "order ok" in text and "radial error max" in text
    rows = [ln for ln in text.splitlines() if ln[:3].strip().isdigit() and "yes" in ln]
    assert len(rows) == 9
    ages = [float(ln.split()[-1]) for ln in rows]
    assert max(ages) < 1000  # commands keep coming
    rate = float(text.split("world/state")[1].split("/s")[0])
    assert rate > 10
    procs.stop(run, timeout=30)


def _monitor_in_a_terminal(procs, endpoint: str, swarm: str, cols: int = 80, rows: int = 24) -> list[str]:
    """`zenform monitor` on a pseudo-terminal of cols × rows, as a user's terminal shows it; the
    screen's last frame of the monitor (the alternate screen's content before the monitor leaves it)."""
    last: list[str] = []

    def keep(display: list[str]) -> None:
        if any(line.startswith("zenform monitor") for line in display):
            last[:] = display

    p, _raw, _screen = on_a_terminal(procs, ["monitor", "--connect", endpoint, "--swarm", swarm, "--duration", "8",
                                             "--interval", "0.25"], cols=cols, rows=rows, timeout=60,
                                     stdout_too=True, on_frame=keep)
    assert p.wait(30) == 0, p.stderr.read().decode()
    assert b"Traceback" not in p.stderr.read()
    return last


@pytest.mark.parametrize("robots", [9, 50])
def test_monitor_fits_an_80x24_terminal(procs, tmp_path, swarm, robots):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = procs.start("run", str(SCENARIOS / "uniform_circle.toml"), "--out", str(tmp_path), "--listen", endpoint,
                      "--swarm", swarm, "--duration", "600", "--robots", str(robots), "--quiet", name="run")
    screen = _monitor_in_a_terminal(procs, endpoint, swarm)
    assert screen, "the monitor never drew its header"
    assert screen[0].startswith("zenform monitor") and f"robots alive {robots}/{robots}" in screen[0]
    assert screen[1].startswith("tick ") and screen[2].startswith("radial error max")
    rows = [ln for ln in screen if ln.strip()[:1].isdigit() and " yes " in f"{ln} "]
    if robots == 9:
        assert len(rows) == 9
    else:
        assert 5 <= len(rows) < 24 and any(f"… and {robots - len(rows)} more robots" in ln for ln in screen)
    procs.stop(run, timeout=30)
