"""`zenform monitor` against a live swarm: robots, errors, command ages, rates, events."""

from __future__ import annotations

import pytest

from tests.conftest import SCENARIOS, free_port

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
