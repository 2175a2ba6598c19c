"""`zenform soak`: 45 s of realtime swarm under continual chaos, as CI can afford it.

One run (the suite has a time budget): nine robot processes, a separate router, the world and
the recorder, and a fault every few seconds: a kill and its restart, a freeze, a restart, a
babbler, a link delay, link drops and a router restart (45 s, a fault every 4 s and seed 2 draw
each kind once: the shortest soak that does). The test checks the soak's verdict
and what it rests on, partly against the log read independently with the `mcap` library.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from protocol import Cmd, ProtocolError
from tests.conftest import SCENARIOS, processes_matching
from tests.integration.mcaplog import events, read_log

pytestmark = pytest.mark.integration

DURATION_S = 45


def test_chaos_of_every_kind_loses_nothing_unexplained(procs, tmp_path, swarm):
    out = tmp_path / "out"
    res = procs.run("soak", str(SCENARIOS / "uniform_circle.toml"), "--duration", f"{DURATION_S}s", "--chaos-every", "4s",
                    "--robots", "9", "--seed", "2", "--out", str(out), "--swarm", swarm,
                    "--split-size", "1MB", timeout=400)
    report_path = out / "uniform-circle-soak.report.json"
    assert report_path.exists(), res.stderr[-3000:]
    r = json.loads(report_path.read_text())
    assert res.returncode == 0 and r["verdict"] == "pass", (r["failures"], res.stderr[-2000:])
    assert "PASS" in res.stdout and str(report_path) in res.stdout

    # The chaos: every kind applied, and the swarm answered again after each.
    steps = r["faults"]["steps"]
    kinds = Counter(s["kind"] for s in steps)
    assert set(kinds) == {"kill", "freeze", "restart", "babble", "delay", "drop", "router"}, kinds
    assert len(steps) >= 7 and all(s["applied"] and s["survived"] for s in steps), steps
    assert all(s["carried_out"] for s in steps if s["kind"] in ("kill", "freeze", "restart", "babble"))
    assert r["faults"]["applied"] == r["faults"]["survived"] == len(steps)
    (outage,) = r["router_outages"]
    assert outage["old_pid"] != outage["new_pid"] and outage["gap_ticks"] > 0

    # What the world saw: the kill, the restart and the freeze as losses and returns. A router restart
    # loses robots only when the outage outlasts the loss timeout (under load it may not): losses
    # announced with no router to carry them are implied by returns, counted apart, and may be 0.
    seen = r["world_saw"]
    assert seen["robot_lost"] >= 3 and seen["robot_alive"] >= 3 and seen["robot_lost_unlogged"] >= 0
    assert seen["robot_ready"] == 9 + 2  # two new processes: the kill's restart and the restart

    # Every count against the log: exact, or explained (and the run has each kind of explanation).
    rows = r["messages"]["rows"]
    assert all(row["ok"] for row in rows) and r["messages"]["lost_unexplained"] == 0
    explained = " ".join(row["explanation"] for row in rows)
    # (A freeze loses a command only when one was in flight as the process stopped: timing, so a
    # frozen process's row is exact or explained, but "frozen" need not appear. CI saw both.)
    assert "SIGKILLed by the soak" in explained and "router was down" in explained
    babbler = [row for row in rows if row["process"].startswith("babbler-")]
    assert len(babbler) == 1 and babbler[0]["published"] == babbler[0]["logged"] > 100

    # ... checked again here, from the files alone (the soak's recorder splits at --split-size).
    assert len(r["log_files"]) > 1 and r["log_complete"], r["log_files"]
    log: dict[str, list[bytes]] = {}
    for part in r["log_files"]:
        for topic, payloads in read_log(Path(part)).items():
            log.setdefault(topic, []).extend(payloads)
    evs = events(log, swarm)
    run_end = next(e for e in evs if e.kind == "run_end")
    world_rows = {row["key"]: row for row in rows if row["process"] == "world"}
    assert world_rows["world/state"]["published"] == run_end.data["published"]["world_state"]
    assert world_rows["world/state"]["logged"] == len(log[f"zenform/{swarm}/world/state"])
    assert world_rows["world/state"]["difference"] == outage["gap_ticks"]
    exits = {e.robot: e.data["published"]["cmd"] for e in evs if e.kind == "robot_exit"}
    assert sorted(exits) == list(range(9))
    for rid in range(9):
        incs = Counter()
        for payload in log[f"zenform/{swarm}/robot/{rid}/cmd"]:
            try:
                incs[Cmd.decode(payload).inc] += 1
            except ProtocolError:
                incs["garbage"] += 1
        last = max((i for i in incs if i.startswith(f"{rid}.")), key=lambda i: int(i.split(".")[1]))
        row = next(row for row in rows if row["process"] == f"robot-{rid} ({last})")
        assert (row["published"], row["logged"]) == (exits[rid], incs[last])

    # Memory and descriptors held, nothing left over, and the swarm back in formation at the end.
    # (Memory is judged by its growth over the run's second half; the old end-against-start figure
    # is still there, informational.)
    for role in ("world", "recorder", "router"):
        x = r["resources"][role]
        half = x["rss_second_half"]
        assert half["samples"] >= 5 and half["from_s"] >= DURATION_S / 2 and half["limit"] == 0.02, (role, x)
        assert half["growth"] <= 0.02 and x["fd_growth"] < 0.10 and "rss_growth" in x, (role, x)
    assert r["resources"]["router"]["processes"] == 2
    assert r["leftovers"] == [] and processes_matching(swarm) == []
    c = r["convergence"]
    assert c["radial_error_max_m"] < 1.0 and c["spacing_error_max_rad"] < 0.05 and c["order_violations"] == 0
