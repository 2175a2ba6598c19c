"""A 10-second flood of garbage at 10,000 messages/s on one robot's cmd key, from an outside
Zenoh client, against a real realtime swarm: the run completes, converges, counts every
message it refused, and its log stays small. The tick-rate figures are printed, not asserted.

Run with `-s` to see the figures.
"""

from __future__ import annotations

import json
import math
import secrets
import threading
import time
from pathlib import Path

import msgpack
import pytest

from protocol import Cmd, Keys, open_session, zenoh_config
from tests.conftest import SCENARIOS, free_port
from tests.integration.mcaplog import events, read_log

pytestmark = pytest.mark.integration

RATE = 10_000  # messages per second
FLOOD_S = 10.0
DURATION_S = 16.0  # sim time of the run (realtime: as much wall time)
TARGET = 4  # the robot whose cmd key is flooded


def _scenario(tmp: Path) -> Path:
    text = (SCENARIOS / "uniform_circle.toml").read_text()
    for old, new in (('mode = "lockstep"', 'mode = "realtime"'), ("tick_hz = 100", "tick_hz = 50"),
                     ("duration_s = 10.0", f"duration_s = {DURATION_S}")):
        assert old in text
        text = text.replace(old, new)
    path = tmp / "flood.toml"
    path.write_text(text)
    return path


def _garbage() -> list[bytes]:
    """What a broken or hostile sender puts on a cmd key: a cycle of 1000 different payloads."""
    out = []
    for i in range(1000):
        kind = i % 8
        if kind == 0:
            out.append(secrets.token_bytes(24 + i % 40))  # random bytes
        elif kind == 1:
            out.append(msgpack.packb({"v": 1, "tick": i, "t_ns": 0, "u": [float("nan"), 1.0], "inc": f"{TARGET}.0"}))
        elif kind == 2:
            out.append(msgpack.packb({"v": 1, "tick": i, "t_ns": 0, "u": [1e308, 0.0], "inc": f"{TARGET}.0"}))
        elif kind == 3:
            out.append(msgpack.packb({"v": 2, "tick": i, "t_ns": 0, "u": [0.0, 0.0]}))  # wrong version
        elif kind == 4:
            out.append(Cmd(i, 0, (50.0, -50.0), "impostor").encode())  # valid bytes, not the slot's process
        elif kind == 5:
            out.append(Cmd(10**12 + i, 0, (0.0, 0.0), f"{TARGET}.0").encode())  # a tick far in the future
        elif kind == 6:
            out.append(msgpack.packb({"v": 1, "tick": i, "t_ns": 0, "u": [0.0, 0.0], "pad": "x" * 600}))  # > cap
        else:
            out.append(Cmd(i, 0, (0.0, 0.0)).encode()[: 5 + i % 20])  # truncated
    return out


def _start(procs, tmp: Path, swarm: str, flood: bool):
    """`zenform run` of the flood scenario, as swarm `swarm`: (process, endpoint, summary path)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    name = "flood" if flood else "calm"
    summary_path = tmp / f"{name}.json"
    proc = procs.start("run", str(_scenario(tmp)), "--out", str(tmp / name), "--listen", endpoint, "--swarm", swarm,
                       "--summary-json", str(summary_path), "--quiet", name=f"{name}-run")
    return proc, endpoint, summary_path


def _finish(proc, summary_path: Path) -> dict:
    logs = summary_path.with_suffix("")
    assert proc.wait(180) == 0, logs.exists() and sorted(logs.iterdir())
    return json.loads(summary_path.read_text())


def _flood(endpoint: str, keys: Keys) -> dict:
    import zenoh

    session = open_session(zenoh_config(mode="client", connect=[endpoint]))
    try:
        started = threading.Event()

        # The run is on once a world state comes (one a tick): a run_start put before this
        # subscription reached the router would be missed, and the test wait for nothing.
        sub = session.declare_subscriber(keys.world_state, lambda _sample: started.set())
        assert started.wait(120), "the run never started"
        # A declared publisher, blocking like the swarm's own: every message sent reaches the world.
        pub = session.declare_publisher(keys.cmd(TARGET), congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        garbage = _garbage()
        sent = 0
        t0 = time.perf_counter()
        end = t0 + FLOOD_S
        while True:
            now = time.perf_counter()
            if now >= end:
                break
            due = int((now - t0) * RATE)  # paced: as many as should have gone by now
            while sent < due:
                pub.put(garbage[sent % len(garbage)])
                sent += 1
            time.sleep(0.0005)
        elapsed = time.perf_counter() - t0
        pub.undeclare()
        sub.undeclare()
        return {"sent": sent, "flood_s": round(elapsed, 3), "rate_msg_s": round(sent / elapsed)}
    finally:
        session.close()


def _figures(summary: dict) -> dict:
    return {"ticks": summary["ticks"], "wall_time_s": summary["wall_time_s"],
            "ticks_per_s": round(summary["ticks"] / summary["wall_time_s"], 2),
            "tick_jitter_p99_ms": summary["tick_jitter_p99_ms"], "deadline_misses": summary["deadline_misses"],
            "rejected_messages": summary["rejected_messages"], "radial_error_max_m": summary["radial_error_max_m"],
            "spacing_error_max_rad": summary["spacing_error_max_rad"]}


def test_garbage_flood_on_one_cmd_key(procs, tmp_path, swarm):
    # The calm run goes on beside the flooded one, as another swarm on its own router: its log is
    # the size the flooded run's is held to, and nothing of the flood reaches it.
    calm_run = _start(procs, tmp_path, swarm + "c", flood=False)
    flood_run, endpoint, flood_summary = _start(procs, tmp_path, swarm + "f", flood=True)
    flood = _flood(endpoint, Keys(swarm + "f"))
    calm, flooded = _finish(calm_run[0], calm_run[2]), _finish(flood_run, flood_summary)
    ticks = round(DURATION_S * 50)
    calm_log, flood_log = Path(calm["log_path"]), Path(flooded["log_path"])
    calm_size, flood_size = calm_log.stat().st_size, flood_log.stat().st_size
    log = read_log(flood_log)
    evs = events(log, swarm + "f")
    world_rejections = [e for e in evs if e.kind == "rejected_message" and e.source == "world"]
    unrecorded = [e for e in evs if e.kind == "unrecorded_messages"]
    cmd_key = Keys(swarm + "f").cmd(TARGET)
    report = {"flood": flood, "calm": _figures(calm), "flooded": _figures(flooded),
              "mcap_bytes": {"calm": calm_size, "flooded": flood_size, "growth": flood_size - calm_size},
              "events": {"calm": len(events(read_log(calm_log), swarm + "c")), "flooded": len(evs),
                         "world_rejected_message": len(world_rejections),
                         "unrecorded_messages": len(unrecorded)},
              "recorded_on_flooded_key": len(log.get(cmd_key, [])),
              "not_recorded": sum(e.data["count"] for e in unrecorded),
              "shed_by_the_world_ring": flood["sent"] - flooded["rejected_messages"]}
    print("\nflood figures: " + json.dumps(report, indent=1))

    assert flood["sent"] >= 0.95 * RATE * FLOOD_S, flood  # the rate was reached
    for s in (calm, flooded):  # both runs complete and converge (the paper's bounds at 10 s)
        assert s["ticks"] == ticks
        assert s["radial_error_max_m"] <= 0.07 and s["spacing_error_max_rad"] <= 0.1, s
        assert s["order_violations"] == 0 and s["safety_violations"] == 0
    assert calm["rejected_messages"] == 0
    # Every message the world examined was refused and counted; what arrived faster than it could
    # examine was shed unseen by its command ring (ZenohBus.subscribe_latest): that share depends
    # on the machine's load, and is reported, not asserted.
    assert 0 < flooded["rejected_messages"] <= flood["sent"]
    # Announced at a bounded rate (20 a second at most), and they account for every refusal.
    assert len(world_rejections) <= 20 * (math.ceil(flooded["wall_time_s"]) + 2)
    assert sum(e.data.get("count", 1) for e in world_rejections) == flooded["rejected_messages"]
    assert flood_size - calm_size < 10_000_000
    # What the recorder left out is counted: recorded + left out = what was put on the key.
    assert report["recorded_on_flooded_key"] + report["not_recorded"] >= flood["sent"]
