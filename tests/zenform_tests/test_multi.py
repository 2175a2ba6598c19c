"""Several files of one run read as one (zenform.logs.multi): order, dedup at an overlap, counts
in a gap, world seams, and the refusals; on files written by the recorder's own McapLog."""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from protocol import Cmd, Event, Keys, Sense, WorldState
from world.scenario.file import parse_scenario
from zenform.cli import main
from zenform.logs.info import describe, format_info
from zenform.logs.multi import load_runs, reconcile
from zenform.logs.reader import LogError, load_run
from zenform.logs.recorder import McapLog, split_files

N = 3
HZ = 100.0
T0 = 1_800_000_000_000_000_000  # receive times: a fixed wall clock, 10 ms a tick
TICK_NS = 10_000_000


def scenario_json(name: str = "multi", seed: int = 1) -> str:
    sc = parse_scenario({"name": name, "seed": seed, "duration_s": 1.0, "tick_hz": HZ, "robots": {"count": N}})
    return json.dumps(sc.to_dict(), sort_keys=True)


def world_state(k: int, shift: float = 0.0) -> bytes:
    angle = np.arange(N) * 2 * math.pi / N + 0.01 * k
    pos = np.stack([100 * np.cos(angle), 100 * np.sin(angle)], axis=1) + shift
    return WorldState(k, k * TICK_NS, pos, np.zeros((N, 2)), np.ones(N, bool), (0.0, 0.0, 0.0, 0.0)).encode()


def event(kind: str, t_ns: int = 0, **data) -> bytes:
    return Event(t_ns, kind, "world", None, "", data).encode()


def run_messages(swarm: str = "m", ticks: int = 100, *, start_ns: int = T0, shift: float = 0.0,
                 run_start: dict | None = None, run_end: bool = True, first_tick: int = 0,
                 name: str = "multi") -> list[tuple[str, bytes, int]]:
    """(topic, payload, receive time) of a synthetic run: per tick a world state, N senses, N commands
    and a commands_applied event; run_start first, run_end (with what the world published) last."""
    keys = Keys(swarm)
    out = [(keys.events, event("run_start", first_tick * TICK_NS, scenario_json=scenario_json(name),
                               **(run_start or {})), start_ns)]
    published: Counter = Counter({"event": 1})
    for k in range(first_tick, ticks + 1):
        log = start_ns + (k - first_tick) * TICK_NS + 1000
        out.append((keys.world_state, world_state(k, shift), log))
        published["world_state"] += 1
        if k == ticks:
            break
        for i in range(N):
            out.append((keys.sense(i), Sense(k, k * TICK_NS, (1.0, 0.0, 0.0, 0.0)).encode(), log + 10 + i))
            out.append((keys.cmd(i), Cmd(k, k * TICK_NS, (0.1 * i, 0.0), f"{i}.1").encode(), log + 2_000_000 + i))
        published["sense"] += N
        out.append((keys.events, event("commands_applied", k * TICK_NS, tick=k, robots=list(range(N))),
                    log + 3_000_000))
        published["event"] += 1
    if run_end:
        published["event"] += 1
        out.append((keys.events, event("run_end", ticks * TICK_NS, summary={"ticks": ticks},
                                       published=dict(published)), out[-1][2] + 1000))
    return out


def write(path: Path, messages: list[tuple[str, bytes, int]], swarm: str = "m", **split) -> Path:
    log = McapLog(path, {"swarm": swarm}, **split)
    for topic, payload, log_ns in messages:
        log.write(topic, payload, log_ns)
    log.close({"messages": str(len(messages))})
    return path


def between(messages, lo: int | None = None, hi: int | None = None):
    return [m for m in messages if (lo is None or m[2] >= lo) and (hi is None or m[2] < hi)]


def at_tick(k: int) -> int:
    return T0 + k * TICK_NS


def test_one_file_reads_as_load_run_does(tmp_path):
    path = write(tmp_path / "one.mcap", run_messages())
    one, many = load_run(path), load_runs([path])
    assert many.counts == one.counts and len(many.states) == len(one.states) == 101
    assert many.seams == [] and len(many.files) == 1 and many.files[0].closed_cleanly
    assert describe(many)["summary"] == describe(one)["summary"]


@pytest.mark.parametrize("order", ["forward", "backward"])
def test_an_overlap_is_read_once_and_its_doubles_counted(tmp_path, order):
    full = run_messages()
    a = write(tmp_path / "a.mcap", between(full, hi=at_tick(70)))
    b = write(tmp_path / "b.mcap", between(full, lo=at_tick(40)))
    run = load_runs([a, b] if order == "forward" else [b, a])
    assert [f.path for f in run.files] == [a, b]
    assert run.counts == Counter(t for t, _p, _l in full)
    assert [s.tick for s in run.states] == list(range(101))
    (seam,) = run.seams
    overlap = between(full, at_tick(40), at_tick(70))
    assert seam.kind == "recorder" and seam.lost == {} and seam.lost_ticks == 0
    assert seam.doubled == Counter(t for t, _p, _l in overlap)
    assert seam.tick_before == 69 and seam.tick_after == 70 and seam.wall_gap_s < 0
    assert seam.messages_before[Keys("m").world_state] == 70 and seam.messages_after[Keys("m").world_state] == 61
    rec = reconcile(run)
    assert rec is not None and all(c["missing"] == 0 for c in rec["world"].values())
    assert "doubled 31" not in seam.describe() and f"doubled {sum(seam.doubled.values())}" in seam.describe()


def test_a_gap_is_counted_per_key(tmp_path):
    full = run_messages()
    a = write(tmp_path / "a.mcap", between(full, hi=at_tick(30)))
    b = write(tmp_path / "b.mcap", between(full, lo=at_tick(45)))
    run = load_runs([a, b])
    (seam,) = run.seams
    keys = Keys("m")
    assert seam.tick_before == 29 and seam.tick_after == 45 and seam.lost_ticks == 15
    assert seam.doubled == {}
    assert seam.lost[keys.world_state] == 15
    assert all(seam.lost[keys.sense(i)] == 15 and seam.lost[keys.cmd(i)] == 15 for i in range(N))
    assert seam.t_before_s == pytest.approx(0.29) and seam.t_after_s == pytest.approx(0.45)
    assert seam.wall_gap_s == pytest.approx(0.15 + 1e-6, abs=0.01)
    rec = reconcile(run)
    assert rec is not None
    assert rec["world"]["world_state"]["missing"] == 15 and rec["world"]["sense"]["missing"] == 15 * N
    assert rec["world"]["event"]["missing"] == 15  # commands_applied of the lost ticks: no tick counts them
    text = format_info(describe(run))
    assert "seam 1: recorder restarted: a.mcap -> b.mcap at ticks 29 (0.29 s) | 45 (0.45 s)" in text
    assert "lost 105 (sense 45, cmd 45, world_state 15) (15 world ticks)" in text
    assert "world_state 86/101 (15 missing)" in text


def test_split_files_read_as_one_recording(tmp_path):
    full = run_messages(ticks=300)
    write(tmp_path / "run.mcap", full, split_size=20_000)
    paths = split_files(tmp_path / "run.mcap")
    assert len(paths) > 2
    run = load_runs(list(reversed(paths)))
    assert [f.path for f in run.files] == paths
    assert {s.kind for s in run.seams} == {"split"}
    assert all(not s.doubled and not s.lost for s in run.seams)
    assert run.counts == Counter(t for t, _p, _l in full)


def test_equal_bytes_at_a_split_seam_are_two_messages(tmp_path):
    # A babbler repeats the same bytes every millisecond: one recorder wrote each of them once, so
    # a split seam between them doubles nothing (only another recorder's file can hold copies).
    from zenform.logs.multi import iter_messages

    babble = b"\xc1 not msgpack"
    full = sorted(run_messages(ticks=200) + [("zenform/m/robot/1/cmd", babble, T0 + i * 1_000_000)
                                             for i in range(2000)], key=lambda m: m[2])
    write(tmp_path / "run.mcap", full, split_size=10_000)
    paths = split_files(tmp_path / "run.mcap")
    assert len(paths) > 3
    run = load_runs(paths)
    assert all(s.kind == "split" and not s.doubled for s in run.seams)
    assert Counter(m.topic for m in iter_messages([tmp_path / "run.mcap"])) == Counter(t for t, _p, _l in full)


def test_a_world_seam_is_reported_from_resumed_from(tmp_path):
    first = run_messages(ticks=50, run_end=False)
    resumed = run_messages(ticks=100, first_tick=50, start_ns=at_tick(50) + 3_000_000_000,
                           run_start={"resumed_from": {"tick": 50, "log": "runs/a.mcap", "gap_s": 3.0}})
    a = write(tmp_path / "a.mcap", first)
    b = write(tmp_path / "b.mcap", resumed)
    run = load_runs([a, b])
    kinds = [s.kind for s in run.seams]
    assert kinds == ["recorder", "world"]
    world = run.seams[1]
    assert world.describe() == f"world resumed at tick 50 after a gap of 3.00 s (resumed from runs/a.mcap), in {b}"
    assert "world resumed at tick 50 after a gap of 3.00 s" in format_info(describe(run))
    assert world.states_before is True
    both = write(tmp_path / "both.mcap", first + resumed)  # one recorder saw the world die and resume
    assert [s.kind for s in load_runs([both]).seams] == ["world"]
    (alone,) = load_runs([b]).seams  # the resumed world's own log: it says so, and resims alone
    assert alone.kind == "world" and alone.states_before is False


def test_files_of_other_swarms_or_runs_are_refused(tmp_path, capsys):
    full = run_messages()
    a = write(tmp_path / "a.mcap", between(full, hi=at_tick(60)))
    other_swarm = write(tmp_path / "s.mcap", run_messages("other"), swarm="other")
    rerun = write(tmp_path / "rerun.mcap", run_messages(start_ns=at_tick(500)))
    moved = write(tmp_path / "moved.mcap", between(run_messages(shift=5.0), lo=at_tick(40)))
    # (Later than the recorders' 2 s slack: a lockstep run repeats its bytes, and a tick of it
    # received within the slack of the same tick of the other would be taken for a copy.)
    after_end = write(tmp_path / "late.mcap", between(run_messages(start_ns=at_tick(400), first_tick=10),
                                                      lo=at_tick(401)))
    whole = write(tmp_path / "whole.mcap", full)
    backwards = write(tmp_path / "back.mcap", between(run_messages(first_tick=10, start_ns=at_tick(400)),
                                                      lo=at_tick(401)))
    cases = [
        ([a, other_swarm], "swarm 'other', but"),
        ([a, rerun], "another run starts in it (run_start)"),
        ([a, moved], "its world state at tick 40 differs"),
        ([whole, after_end], "after the run in"),
        ([a, backwards], "its ticks begin at 11, back before tick 59"),
        ([a, a], "given twice"),
        ([a, tmp_path / "none.mcap"], "no such file"),
    ]
    for paths, problem in cases:
        with pytest.raises(LogError, match=re.escape(problem)):
            load_runs(paths)
        assert main(["info", *map(str, paths)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and problem in err, err


def test_scenario_metadata_names_a_mid_run_file_and_refuses_another(tmp_path):
    full = run_messages()
    keys = Keys("m")
    mid = between(full, lo=at_tick(50))
    log = McapLog(tmp_path / "mid.mcap", {"swarm": "m"})
    log.add_metadata("zenform_scenario", {"scenario_json": scenario_json()})
    for topic, payload, t in mid:
        log.write(topic, payload, t)
    log.close()
    alone = load_run(tmp_path / "mid.mcap")
    assert alone.scenario().name == "multi" and describe(alone)["summary"]["ticks"] == 100
    a = write(tmp_path / "a.mcap", between(full, hi=at_tick(60)))
    assert load_runs([a, tmp_path / "mid.mcap"]).counts[keys.world_state] == 101
    log = McapLog(tmp_path / "other.mcap", {"swarm": "m"})
    log.add_metadata("zenform_scenario", {"scenario_json": scenario_json("another")})
    for topic, payload, t in mid:
        log.write(topic, payload, t)
    log.close()
    with pytest.raises(LogError, match="its recorder saw scenario 'another'"):
        load_runs([a, tmp_path / "other.mcap"])
