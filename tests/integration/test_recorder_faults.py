"""The recorder's faults on real processes: a full disk (a small tmpfs mounted here), a log
directory that vanishes or turns read-only mid-run, and a recorder killed or stopped mid-run
and another started; the files they leave read, and read together as one run.

Mounting needs root (CAP_SYS_ADMIN): where it is refused, those tests skip with one line.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from protocol import Event, Keys, open_session, zenoh_config
from tests.conftest import SCENARIOS, free_port, wait_until

N = 4


def mount(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["mount", *args], capture_output=True, text=True)


def unmount(path: Path) -> None:
    if subprocess.run(["umount", str(path)], capture_output=True).returncode != 0:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


@pytest.fixture
def tmpfs(tmp_path):
    """`make(size)`: a tmpfs of that size mounted on a fresh directory, unmounted at teardown."""
    mounted: list[Path] = []

    def make(size: str) -> Path:
        where = tmp_path / f"tmpfs{len(mounted)}"
        where.mkdir()
        res = mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where))
        if res.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({res.stderr.strip() or 'not permitted'})")
        mounted.append(where)
        return where

    try:
        yield make
    finally:
        for where in reversed(mounted):
            unmount(where)


def scenario_file(tmp: Path, *, mode: str = "lockstep", duration_s: float | None = None,
                  on_failure: str | None = None) -> Path:
    text = (SCENARIOS / "uniform_circle.toml").read_text()
    assert 'mode = "lockstep"' in text and "duration_s = 10.0" in text
    text = text.replace('mode = "lockstep"', f'mode = "{mode}"')
    if duration_s is not None:
        text = text.replace("duration_s = 10.0", f"duration_s = {duration_s}")
    if on_failure is not None:
        text += f'\n[recorder]\non_failure = "{on_failure}"\n'
    path = tmp / f"uc-{mode}-{on_failure}.toml"
    path.write_text(text)
    return path


def info_json(procs, *paths: Path) -> dict:
    res = procs.run("info", *map(str, paths), "--json", timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


# --- a full disk under zenform run --------------------------------------------------------------

@pytest.mark.parametrize("policy", ["stop", "continue"])
def test_a_full_disk_under_zenform_run(procs, tmp_path, tmpfs, swarm, policy):
    """The recording fills a 400 kB tmpfs a third of the way into the run (the process logs are
    elsewhere). One line from the recorder, the world acts on the policy, the run ends cleanly and
    exits 1 naming the recorder; the file reads and recover completes it."""
    out = tmpfs("400k")
    logs = tmp_path / "logs"
    logs.mkdir()
    (out / "uniform-circle.logs").symlink_to(logs)  # only the MCAP file on the small disk
    summary = tmp_path / "summary.json"
    res = procs.run("run", str(scenario_file(tmp_path, on_failure=policy)), "--out", str(out), "--swarm", swarm,
                    "--quiet", "--summary-json", str(summary), timeout=240)
    assert res.returncode == 1, res.stderr
    assert "zenform: error: the recorder failed" in res.stderr and "disk full" in res.stderr.splitlines()[-1]
    ticks = json.loads((logs / "summary.json").read_text())["ticks"]
    recorder_lines = [line for line in (logs / "recorder.log").read_text().splitlines() if line.strip()]
    assert len(recorder_lines) == 2, recorder_lines  # the moment it failed, and how it exited
    assert recorder_lines[0].startswith(f"zenform record: error: {out / 'uniform-circle.mcap'}: disk full")
    written = int(recorder_lines[0].split("recording stopped after ")[1].split()[0])
    world_said = [line for line in (logs / "world.log").read_text().splitlines() if "recorder failed" in line]
    assert world_said == [f"zenform world: the recorder failed (disk full); recorder.on_failure = {policy}: "
                          + ("the run ends at the next tick" if policy == "stop" else "the run goes on")]
    if policy == "stop":
        assert ticks < 1000  # ended early, with run_end and the summary, as if stopped
    else:
        assert ticks == 1000  # the swarm ran on to the end
    log = out / "uniform-circle.mcap"
    info = info_json(procs, log)
    assert info["complete"] is False and info["messages"] == written > 0
    fixed = tmp_path / "fixed.mcap"
    rec = procs.run("recover", str(log), "-o", str(fixed), timeout=120)
    assert rec.returncode == 0 and f"recovered {written} messages" in rec.stdout, rec.stdout + rec.stderr
    again = info_json(procs, fixed)
    assert again["complete"] is True and again["messages"] == written
    states = next(c["messages"] for c in again["channels"] if c["topic"].endswith("/world/state"))
    print(f"\ndisk full ({policy}): run {ticks} ticks; file {log.stat().st_size} B of a 400 kB disk keeps "
          f"{written} messages ({states} world states); recover: {rec.stdout.strip()}")


# --- by hand: world (the router), robots, the recorder(s), an observer ---------------------------

class Swarm:
    """A realtime run by hand (router, world, robots); `record(path)` starts a recorder."""

    def __init__(self, procs, tmp: Path, swarm: str, duration_s: float = 8.0) -> None:
        self.procs, self.tmp, self.keys = procs, tmp, Keys(swarm)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.common = ["--connect", self.endpoint, "--swarm", swarm]
        self.events: list[Event] = []
        self.started = threading.Event()
        self.summary = tmp / "summary.json"
        # A router of its own, not the world's session: the robots' exit events, after the world's
        # end, must still reach the recorders.
        procs.start("router", "--listen", self.endpoint, name="router")
        self.world = procs.start("world", str(scenario_file(tmp, mode="realtime", duration_s=duration_s)),
                                 *self.common, "--robots", str(N), "--wait-recorder",
                                 "--summary-json", str(self.summary), name="world")
        self.session = open_session(zenoh_config(connect=[self.endpoint]))

        def on_event(sample) -> None:
            ev = Event.decode(sample.payload.to_bytes())
            self.events.append(ev)
            if ev.kind == "run_start":
                self.started.set()

        self.session.declare_subscriber(self.keys.events, on_event)
        self.robots = [procs.start("robot", "--id", str(i), *self.common, name=f"robot{i}") for i in range(N)]

    def record(self, path: Path, name: str, *extra: str) -> subprocess.Popen:
        return self.procs.start("record", "-o", str(path), *extra, *self.common, name=name)

    def finish(self, recorders: list[subprocess.Popen]) -> dict:
        """Wait for the world's end, stop the robots (their exit events are recorded), then the recorders."""
        assert self.world.wait(120) == 0, self.log("world")
        for p in self.robots:
            os.killpg(p.pid, signal.SIGTERM)
        assert [p.wait(20) for p in self.robots] == [0] * N
        time.sleep(0.5)
        for p in recorders:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        codes = [p.wait(30) for p in recorders]
        self.session.close()
        return {"codes": codes, "summary": json.loads(self.summary.read_text())}

    def log(self, name: str) -> str:
        return "\n".join(p.read_text()[-3000:] for p in sorted(self.tmp.glob(f"{name}-*.log")))

    def failed_events(self) -> list[Event]:
        return [e for e in self.events if e.kind == "recorder_failed"]


def test_a_log_directory_moved_or_removed_mid_run(procs, tmp_path, swarm):
    """The directory vanishes from under the recorder: noticed within a second, said once, one event;
    a moved directory's file was finished complete where it went; the swarm ran on (the default policy)."""
    moved, removed = tmp_path / "moved", tmp_path / "removed"
    moved.mkdir()
    removed.mkdir()
    run = Swarm(procs, tmp_path, swarm)
    recorders = [run.record(moved / "run.mcap", "rec-moved"), run.record(removed / "run.mcap", "rec-removed"),
                 run.record(tmp_path / "witness.mcap", "rec-witness")]
    assert run.started.wait(90), run.log("world")
    time.sleep(2.0)
    moved.rename(tmp_path / "moved-away")
    shutil.rmtree(removed)
    assert wait_until(lambda: len(run.failed_events()) == 2, 10), [e.data for e in run.failed_events()]
    assert run.world.poll() is None, "the run should still be going"
    end = run.finish(recorders)
    assert end["summary"]["ticks"] == 800  # the swarm kept running
    assert end["codes"] == [1, 1, 0]
    by_path = {e.data["path"]: e.data for e in run.failed_events()}
    assert set(by_path) == {str(moved / "run.mcap"), str(removed / "run.mcap")}
    assert all(d["reason"] == "log directory gone" for d in by_path.values())
    assert "failed (log directory gone); recorder.on_failure = continue: the run goes on" in run.log("world")
    for name in ("rec-moved", "rec-removed"):
        lines = [line for line in run.log(name).splitlines() if line.strip()]
        assert len(lines) == 2 and "log directory gone" in lines[0] and lines[1].startswith("zenform: error:"), lines
    info = info_json(procs, tmp_path / "moved-away" / "run.mcap")
    assert info["complete"] is True and info["messages"] == by_path[str(moved / "run.mcap")]["written"] > 0
    assert by_path[str(removed / "run.mcap")]["written"] == 0
    witness = info_json(procs, tmp_path / "witness.mcap")
    assert witness["events"]["recorder_failed"] == 2  # the other recorder logged both failures


def test_a_log_filesystem_turned_read_only_mid_run(procs, tmp_path, swarm):
    """An ext4 image that the kernel turns read-only mid-run (errors=remount-ro, forced with the
    `abort` remount option): EROFS from then on. The file up to there reads; recover completes it."""
    if not (shutil.which("mkfs.ext4") and shutil.which("losetup")):
        pytest.skip("no mkfs.ext4 / losetup here")
    image, where = tmp_path / "disk.img", tmp_path / "ext4"
    where.mkdir()
    with open(image, "wb") as f:
        f.truncate(32 << 20)
    subprocess.run(["mkfs.ext4", "-q", "-F", str(image)], check=True, capture_output=True)
    res = mount("-o", "loop,errors=remount-ro", str(image), str(where))
    if res.returncode != 0:
        pytest.skip(f"cannot mount a loop device here ({res.stderr.strip() or 'not permitted'})")
    try:
        run = Swarm(procs, tmp_path, swarm, duration_s=6.0)
        recorder = run.record(where / "run.mcap", "rec-ro")
        assert run.started.wait(90), run.log("world")
        time.sleep(2.0)
        res = mount("-o", "remount,abort", str(where))
        assert res.returncode == 0, res.stderr
        assert wait_until(lambda: len(run.failed_events()) == 1, 10)
        end = run.finish([recorder])
        assert end["codes"] == [1] and end["summary"]["ticks"] == 600
        (failed,) = run.failed_events()
        assert failed.data["reason"] == "read-only" and "Read-only file system" in failed.data["error"]
        info = info_json(procs, where / "run.mcap")
        assert info["complete"] is False and info["messages"] == failed.data["written"] > 0
        fixed = tmp_path / "fixed.mcap"
        rec = procs.run("recover", str(where / "run.mcap"), "-o", str(fixed), timeout=60)
        assert rec.returncode == 0 and f"recovered {failed.data['written']} messages" in rec.stdout
        print(f"\nread-only: the file keeps {failed.data['written']} messages; {rec.stdout.strip()}")
    finally:
        unmount(where)


# --- a recorder restarted mid-run: the seam ---------------------------------------------------------

def published_and_recorded(info: dict) -> dict[str, tuple[int, int]]:
    rec = info["published_vs_recorded"]
    out = {kind: (c["published"], c["recorded"]) for kind, c in rec["world"].items()}
    robots = rec["robots_cmd"]
    assert len(robots) == N and all(r["complete"] for r in robots.values())
    out["cmd"] = (sum(r["published"] for r in robots.values()), sum(r["recorded"] for r in robots.values()))
    return out


def lost_by_type(seam: dict) -> dict[str, int]:
    out: dict[str, int] = {}
    for key, n in seam["lost"].items():
        kind = "world_state" if key.endswith("/world/state") else key.rsplit("/", 1)[-1]
        out[kind] = out.get(kind, 0) + n
    return out


def test_a_recorder_killed_then_another_started(procs, tmp_path, swarm):
    """SIGKILL mid-run, then a second recorder as a supervisor restarts it (the same command, with
    --keep-existing): the first file is kept, the second goes beside it; the gap is counted, per
    key, exactly as the publishers' own counts (run_end, robot_exit) say; nothing is doubled."""
    run = Swarm(procs, tmp_path, swarm)
    first = run.record(tmp_path / "a.mcap", "rec-a", "--keep-existing")
    assert run.started.wait(90), run.log("world")
    time.sleep(2.5)
    os.killpg(first.pid, signal.SIGKILL)
    assert first.wait(10) == -signal.SIGKILL
    kept = (tmp_path / "a.mcap").stat().st_size
    time.sleep(1.0)
    second = run.record(tmp_path / "a.mcap", "rec-b", "--keep-existing")
    end = run.finish([second])
    assert end["codes"] == [0]
    assert (tmp_path / "a.mcap").stat().st_size == kept  # not overwritten
    assert "holds a recording already: recording to " + str(tmp_path / "a.restart-1.mcap") in run.log("rec-b")
    (tmp_path / "a.restart-1.mcap").rename(tmp_path / "b.mcap")
    fixed = tmp_path / "a-fixed.mcap"
    assert procs.run("recover", str(tmp_path / "a.mcap"), "-o", str(fixed), timeout=60).returncode == 0
    for a in (tmp_path / "a.mcap", fixed):  # the truncated file itself, or recovered: the same run
        info = info_json(procs, tmp_path / "b.mcap", a)  # given out of order: ordered by their contents
        assert info["paths"] == [str(a), str(tmp_path / "b.mcap")]
        (seam,) = info["seams"]
        assert seam["kind"] == "recorder" and seam["wall_gap_s"] > 0.5
        assert seam["doubled"] == {} and seam["lost_ticks"] > 50
        lost = lost_by_type(seam)
        assert lost["world_state"] == seam["lost_ticks"] == seam["tick_after"] - seam["tick_before"] - 1
        counts = published_and_recorded(info)
        for kind in ("world_state", "sense", "cmd"):
            published, recorded = counts[kind]
            assert recorded + lost[kind] == published, (kind, counts, lost)
        assert info["summary"]["ticks"] == end["summary"]["ticks"] == 800
    text = procs.run("info", str(fixed), str(tmp_path / "b.mcap"), timeout=60).stdout
    seam_line = next(line for line in text.splitlines() if line.startswith("  seam 1:"))
    print(f"\nrecorder SIGKILLed, another started:\n{seam_line}\n  "
          + next(line for line in text.splitlines() if "recorded/published" in line).strip())
    plots = procs.run("plot", str(fixed), str(tmp_path / "b.mcap"), "--out", str(tmp_path / "plots"), timeout=120)
    assert plots.returncode == 0 and len(plots.stdout.split()) == 4 and "seam 1: recorder restarted" in plots.stderr
    resim = procs.run("resim", str(fixed), str(tmp_path / "b.mcap"), timeout=60)
    assert resim.returncode == 2 and "are in no file" in resim.stderr and resim.stderr.count("\n") == 1


def test_a_recorder_stopped_after_another_started(procs, tmp_path, swarm):
    """A second recorder comes up, then the first is stopped (SIGTERM): the overlap is doubled in the
    files, read once, and marked; together they hold every message the publishers counted."""
    run = Swarm(procs, tmp_path, swarm)
    first = run.record(tmp_path / "a.mcap", "rec-a")
    assert run.started.wait(90), run.log("world")
    time.sleep(2.0)
    second = run.record(tmp_path / "b.mcap", "rec-b")
    assert wait_until(lambda: (tmp_path / "b.mcap").exists(), 30)
    time.sleep(1.5)
    os.killpg(first.pid, signal.SIGTERM)
    assert first.wait(30) == 0
    end = run.finish([second])
    assert end["codes"] == [0]
    info = info_json(procs, tmp_path / "a.mcap", tmp_path / "b.mcap")
    (seam,) = info["seams"]
    assert seam["kind"] == "recorder" and seam["wall_gap_s"] < 0
    assert seam["lost"] == {} and seam["lost_ticks"] == 0
    doubled = sum(seam["doubled"].values())
    assert doubled > 0 and seam["doubled"][f"zenform/{swarm}/world/state"] > 50
    assert all(f["closed_cleanly"] for f in info["files"])
    counts = published_and_recorded(info)
    for kind in ("world_state", "sense", "cmd", "goal", "event"):
        published, recorded = counts[kind]
        assert recorded == published, (kind, counts)
    apart = [info_json(procs, tmp_path / name)["messages"] for name in ("a.mcap", "b.mcap")]
    assert sum(apart) - doubled == info["messages"]
    text = procs.run("info", str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap"), timeout=60).stdout
    print("\nrecorder stopped after another started:\n"
          + next(line for line in text.splitlines() if line.startswith("  seam 1:")))
    resim = procs.run("resim", str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap"), timeout=120)
    assert resim.returncode == 0, resim.stdout + resim.stderr  # realtime: a difference is reported, not failed
