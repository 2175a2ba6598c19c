"""Foxglove live: `zenform foxglove` serves a running swarm, `zenform replay --foxglove` a log,
checked with a client nobody here wrote (Foxglove's `@foxglove/ws-protocol`, in node)."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from tests.conftest import SCENARIOS, free_port, wait_until

pytestmark = pytest.mark.integration

CLIENT = Path(__file__).resolve().parent / "foxglove_client"


@pytest.fixture(scope="module")
def client() -> Path:
    """The node client, its npm packages installed once (from the registry, or npm's cache)."""
    pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'zenform[foxglove]')")
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node and npm are needed for the Foxglove client (@foxglove/ws-protocol)")
    if not (CLIENT / "node_modules" / "@foxglove" / "ws-protocol").exists():
        res = subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--loglevel=error"], cwd=CLIENT,
                             capture_output=True, text=True, timeout=300)
        if res.returncode != 0:
            pytest.skip(f"npm install failed: {res.stderr.strip().splitlines()[-1:]}")
    return CLIENT / "client.mjs"


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _watch(procs, client: Path, port: int, topics: list[str], count: int = 3) -> list[dict]:
    p = subprocess.Popen(["node", str(client), f"ws://127.0.0.1:{port}", ",".join(topics), str(count), "30"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    procs.procs.append(p)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    return [json.loads(line) for line in out.splitlines()]


def _by_topic(lines: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for line in lines:
        if "topic" in line:
            out.setdefault(line["topic"], []).append(line)
    return out


def test_a_running_swarm_is_watched_live(procs, tmp_path, swarm, client):
    router = free_port()
    ws = free_port()
    procs.start("run", str(SCENARIOS / "uniform_circle.toml"), "--duration", "60", "--listen",
                f"tcp/127.0.0.1:{router}", "--swarm", swarm, "--out", str(tmp_path / "out"), "--quiet", name="run")
    fox = procs.start("foxglove", "--connect", f"tcp/127.0.0.1:{router}", "--swarm", swarm, "--port", str(ws),
                      name="foxglove")
    assert wait_until(lambda: _listening(ws), 30), (tmp_path / "foxglove-1.log").read_text()
    lines = _watch(procs, client, ws, ["/foxglove/scene", "/zenform/errors", "/zenform/latency"])
    advertised = {line["advertised"]: line for line in lines if "advertised" in line}
    assert advertised["/foxglove/scene"]["encoding"] == "protobuf"
    assert advertised["/foxglove/scene"]["schema"] == "foxglove.SceneUpdate"  # Foxglove's own schema
    assert advertised["/zenform/errors"]["encoding"] == "json"
    got = _by_topic(lines)
    scene = got["/foxglove/scene"][-1]["message"]
    entities = {e["id"]: e for e in scene["entities"]}
    assert set(entities) == {"robots", "target", "formation", "trails"}
    assert len(entities["robots"]["spheres"]) == 9 and len(entities["robots"]["texts"]) == 9
    assert len(entities["formation"]["lines"]) == 1 and len(entities["formation"]["lines"][0]["points"]) == 9
    assert entities["formation"]["lines"][0]["type"] == "LINE_LOOP"
    errors = got["/zenform/errors"][-1]["message"]
    assert len(errors["radial_error_m"]) == 9 and errors["alive"] == 9
    assert errors["radial_error_max_m"] == max(abs(x) for x in errors["radial_error_m"])
    assert errors["min_pair_distance_m"] > 0
    ages = got["/zenform/latency"][-1]["message"]["cmd_age_ms"]
    assert len(ages) == 9 and all(a is not None and a >= 0 for a in ages)
    assert procs.stop(fox) == 0  # SIGTERM: a clean stop
    assert "Traceback" not in (tmp_path / "foxglove-1.log").read_text()


def test_a_log_is_served_as_a_live_swarm(procs, tmp_path, swarm, client):
    out = tmp_path / "out"
    res = procs.run("run", str(SCENARIOS / "uniform_circle.toml"), "--duration", "2", "--swarm", swarm,
                    "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    ws = free_port()
    # It waits for a client to subscribe before it starts (--wait-subscribers, 10 s by default): a
    # 2 s log served at once would be over before a client on a loaded machine looked.
    procs.start("replay", str(out / "uniform-circle.mcap"), "--foxglove", str(ws), "--wait-subscribers", "60",
                "--hold", name="replay")
    assert wait_until(lambda: _listening(ws), 30)
    got = _by_topic(_watch(procs, client, ws, ["/foxglove/scene", "/zenform/errors", "/zenform/events"], 2))
    assert got["/zenform/errors"][0]["message"]["tick"] >= 0
    assert {e["message"]["kind"] for e in got["/zenform/events"]} <= {"run_start", "robot_ready", "run_end",
                                                                      "goals_changed", "robot_exit"}


def test_a_port_in_use_is_refused_in_one_line(procs, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = procs.run("foxglove", "--port", str(port), "--connect", "tcp/127.0.0.1:1", timeout=30)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--port {port}" in lines[0] and "in use" in lines[0], r.stderr


def _protobuf_class(schema_data: bytes, name: str):
    """The message class of `name` from a FileDescriptorSet, with Google's protobuf runtime."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def test_a_recorded_run_holds_the_live_channels(procs, tmp_path, swarm):
    """The recorder writes what `zenform foxglove` serves: the SDK's protobuf scene (decoded here with
    Google's protobuf runtime from the schema in the file), the plot channels and the events."""
    pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'zenform[foxglove]')")
    pytest.importorskip("google.protobuf", reason="protobuf is not installed")
    from mcap.reader import make_reader

    from zenform.logs.reader import read_messages

    out = tmp_path / "out"
    res = procs.run("run", str(SCENARIOS / "uniform_circle.toml"), "--duration", "3", "--swarm", swarm,
                    "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    log = out / "uniform-circle.mcap"
    with open(log, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: c for c in summary.channels.values()}
    scene = channels["/foxglove/scene"]
    schema = summary.schemas[scene.schema_id]
    assert (scene.message_encoding, schema.name, schema.encoding) == ("protobuf", "foxglove.SceneUpdate", "protobuf")
    for topic in ("/zenform/errors", "/zenform/latency", "/zenform/events"):
        assert channels[topic].message_encoding == "json"
        assert summary.schemas[channels[topic].schema_id].encoding == "jsonschema"
    SceneUpdate = _protobuf_class(schema.data, "foxglove.SceneUpdate")
    messages = list(read_messages(log))
    scenes = [SceneUpdate.FromString(m.data) for m in messages if m.topic == "/foxglove/scene"]
    state_log = [m.log_time_ns for m in messages if m.topic == f"zenform/{swarm}/world/state"]
    assert len(scenes) == len({t // 50_000_000 for t in state_log}) >= 3  # one per 50 ms of receive time
    last = {e.id: e for e in scenes[-1].entities}
    assert len(last["robots"].spheres) == 9 and len(last["formation"].lines[0].points) == 9
    errors = [json.loads(m.data) for m in messages if m.topic == "/zenform/errors"]
    assert len(errors) == len(scenes) and errors[-1]["alive"] == 9 and len(errors[-1]["radial_error_m"]) == 9
    kinds = {json.loads(m.data)["kind"] for m in messages if m.topic == "/zenform/events"}
    assert {"run_start", "run_end", "robot_ready"} <= kinds and "commands_applied" not in kinds
