"""Realtime mode keeps time by the monotonic clock: a step of the wall clock mid-run changes nothing.

The step is libfaketime's (LD_PRELOAD): with DONT_FAKE_MONOTONIC=1 it moves only the wall clock
(CLOCK_REALTIME: time.time, Rust's SystemTime, Zenoh's HLC) of the processes it is preloaded
into, by the offset written in FAKETIME_TIMESTAMP_FILE, read again at every call
(FAKETIME_NO_CACHE=1). The machine's clock is never touched. Two realtime runs go side by side
under the same load, both preloaded, one whose clock steps back an hour and then forward two
while it runs: ticks, deadlines, jitter, losses and convergence are as in the other, and the
log's times step with neither.

The library is built here from the source the `libfaketime` package ships, without its
pthread_cond_timedwait interposition (FAKE_PTHREAD): that one takes a process-wide lock and
reads the offset file on every timed condition wait (CPython's GIL waits every 5 ms), and with
it a swarm on a loaded machine stalls for seconds even at offset +0 (measured: tick jitter p99
0.4-11 s against 4-60 ms for the same run beside it without the preload). Python's and Rust's
own timed waits use the monotonic clock, which it would leave alone anyway.
"""

from __future__ import annotations

import importlib.util
import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocol import Keys, WorldState, open_session, zenoh_config
from tests.conftest import ROOT, SCENARIOS, free_port, wait_until, zenform
from zenform.logs.reader import read_messages

pytestmark = pytest.mark.integration

BACK_S, FORWARD_S = -3600, +7200  # the steps: an hour back, then two hours forward of true time
TICK_HZ, DURATION_S, ROBOTS = 20, 6.0, 4


def _faketime_source() -> Path | None:
    spec = importlib.util.find_spec("libfaketime")
    if spec is None or not spec.origin or not sys.platform.startswith("linux"):
        return None
    src = Path(spec.origin).parent / "vendor" / "libfaketime" / "src"
    return src if (src / "libfaketime.c").exists() and (src / "libfaketime.map").exists() else None


@pytest.fixture(scope="module")
def faketime(tmp_path_factory) -> Path:
    """libfaketime.so.1, built from the package's source with the clock functions only."""
    src, cc = _faketime_source(), shutil.which("cc") or shutil.which("gcc")
    if src is None or cc is None:
        pytest.skip("needs the libfaketime package (a dev dependency) and a C compiler")
    so = tmp_path_factory.mktemp("faketime") / "libfaketime.so.1"
    res = subprocess.run([cc, "-std=gnu99", "-O2", "-fPIC", "-shared", "-D__EXTENSIONS__", "-D_XOPEN_SOURCE=600",
                          '-DPREFIX="/usr"', '-DLIBDIRNAME="/lib/faketime"', "-Wl,-soname,libfaketime.so.1",
                          f"-Wl,--version-script={src / 'libfaketime.map'}", str(src / "libfaketime.c"),
                          "-o", str(so), "-ldl", "-lm", "-lrt", "-lpthread"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return so


def _faked(so: Path, stamp: Path) -> dict[str, str]:
    """The environment of a process whose wall clock is true time plus the offset in `stamp`."""
    preload = f"{so}:{os.environ['LD_PRELOAD']}" if os.environ.get("LD_PRELOAD") else str(so)
    return {**os.environ, "LD_PRELOAD": preload, "DONT_FAKE_MONOTONIC": "1", "FAKETIME_NO_CACHE": "1",
            "FAKETIME_TIMESTAMP_FILE": str(stamp), "PYTHONUNBUFFERED": "1"}


def _step(stamp: Path, offset_s: int) -> None:
    tmp = stamp.with_suffix(".new")
    tmp.write_text(f"{offset_s:+d}\n")
    tmp.replace(stamp)  # whole or not at all: a reader never sees half a line


def _start(procs, argv: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    out = open(log, "wb")  # noqa: SIM115 - closed when the test ends
    p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=out, cwd=ROOT, env=env,
                         start_new_session=True)
    procs.procs.append(p)  # killed by group at teardown, pass or fail
    return p


WITNESS = ("import time\n"
           "for _ in range(int(__import__('sys').argv[1])):\n"
           "    print(repr(time.time()), repr(time.monotonic()), flush=True)\n"
           "    time.sleep(0.1)\n")


def _steps(witness_log: Path) -> list[tuple[float, float]]:
    """(wall step, monotonic step) between the witness's samples where the wall clock jumped."""
    rows = [tuple(map(float, ln.split())) for ln in witness_log.read_text().splitlines() if ln.strip()]
    return [(w2 - w1, m2 - m1) for (w1, m1), (w2, m2) in itertools.pairwise(rows) if abs((w2 - w1) - (m2 - m1)) > 60]


def test_the_fake_clock_steps_the_wall_clock_and_not_the_monotonic_one(procs, tmp_path, faketime):
    """The premise of the test below, checked here: the preloaded process's wall clock jumps, its
    monotonic clock does not, and this process's own wall clock (the machine's) stays true."""
    stamp = tmp_path / "offset"
    _step(stamp, 0)
    witness = _start(procs, [sys.executable, "-c", WITNESS, "40"], _faked(faketime, stamp), tmp_path / "witness.log")
    assert wait_until(lambda: len((tmp_path / "witness.log").read_text().splitlines()) >= 5, 30)
    before = time.time()
    _step(stamp, BACK_S)
    assert wait_until(lambda: len(_steps(tmp_path / "witness.log")) == 1, 10)
    _step(stamp, FORWARD_S)
    assert witness.wait(30) == 0
    (back, mono_back), (forward, mono_forward) = _steps(tmp_path / "witness.log")
    assert back == pytest.approx(BACK_S, abs=2) and forward == pytest.approx(FORWARD_S - BACK_S, abs=2)
    assert 0 < mono_back < 2 and 0 < mono_forward < 2
    assert abs(time.time() - before) < 60


def _figures(s: dict) -> str:
    return (f"{s['ticks']} ticks in {s['wall_time_s']:.2f} s, jitter p99 {s['tick_jitter_p99_ms']:.1f} ms, "
            f"{s['deadline_misses']} deadline misses, {s['robots_lost']} lost, radial error "
            f"{s['radial_error_max_m']:.4f} m, spacing error {s['spacing_error_max_rad']:.4f} rad")


def _realtime_scenario(tmp: Path) -> Path:
    text = (SCENARIOS / "uniform_circle.toml").read_text().replace('mode = "lockstep"', 'mode = "realtime"')
    text = re.sub(r"duration_s = [0-9.]+", f"duration_s = {DURATION_S}", text)
    text = re.sub(r"tick_hz = [0-9.]+", f"tick_hz = {TICK_HZ}", text)
    assert 'mode = "realtime"' in text
    path = tmp / "realtime.toml"
    path.write_text(text)
    return path


def test_a_wall_clock_step_mid_run_changes_nothing(procs, tmp_path, faketime):
    scenario = _realtime_scenario(tmp_path)
    runs = {}
    for name in ("steady", "stepped"):
        stamp = tmp_path / f"{name}.offset"
        _step(stamp, 0)
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        argv = zenform("run", str(scenario), "--robots", str(ROBOTS), "--out", str(tmp_path / name),
                       "--summary-json", str(tmp_path / f"{name}.json"), "--listen", endpoint,
                       "--swarm", f"clock-{name}-{free_port()}", "--quiet")
        runs[name] = (_start(procs, argv, _faked(faketime, stamp), tmp_path / f"{name}.log"), stamp, endpoint, argv)
    run, stamp, endpoint, argv = runs["stepped"]
    swarm = argv[argv.index("--swarm") + 1]
    ticks: list[int] = []
    stepped_at: list[int] = []
    with open_session(zenoh_config(connect=[endpoint])) as session:
        session.declare_subscriber(Keys(swarm).world_state,
                                   lambda s: ticks.append(WorldState.decode(s.payload.to_bytes()).tick))
        ticks_total = int(DURATION_S * TICK_HZ)
        for offset, at_tick in ((BACK_S, ticks_total // 4), (FORWARD_S, ticks_total // 2)):
            assert wait_until(lambda at=at_tick: ticks and ticks[-1] >= at, 120), (tmp_path / "stepped.log").read_text()
            _step(stamp, offset)
            stepped_at.append(ticks[-1])
        witness = subprocess.run([sys.executable, "-c", "import time; print(time.time())"], env=_faked(faketime, stamp),
                                 capture_output=True, text=True, timeout=30)
        assert float(witness.stdout) - time.time() == pytest.approx(FORWARD_S, abs=30)  # the run's clock now
    for name, (p, *_rest) in runs.items():
        assert p.wait(120) == 0, (tmp_path / f"{name}.log").read_text()[-3000:]
    assert stepped_at[-1] < ticks_total - 10, f"the steps came too late to matter: {stepped_at}"

    steady, stepped = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("steady", "stepped"))
    # Ticks: all of them, paced by real time (neither stalled an hour nor rushed).
    for s in (steady, stepped):
        assert s["ticks"] == ticks_total and s["robots_lost"] == 0 and s["order_violations"] == 0, s
        assert DURATION_S * 0.9 <= s["wall_time_s"] <= DURATION_S * 2, s
    # Jitter and deadlines: as in the run beside it, give or take what a loaded machine does to either
    # (a clock that paced the ticks would stall an hour, or rush through them, instead).
    assert stepped["tick_jitter_p99_ms"] <= 2 * steady["tick_jitter_p99_ms"] + 2000 / TICK_HZ, (steady, stepped)
    assert stepped["deadline_misses"] <= 2 * steady["deadline_misses"] + ticks_total * ROBOTS // 10, (steady, stepped)
    print(f"steady: {_figures(steady)}\nstepped: {_figures(stepped)}")
    # Convergence: the same law on the same seed; realtime runs differ only by their timing.
    for key in ("radial_error_max_m", "spacing_error_max_rad"):
        assert stepped[key] == pytest.approx(steady[key], rel=0.1), (key, steady[key], stepped[key])
    # The log's times step with neither clock jump: replay paces by them, splitting measures by them.
    times = [m.log_time_ns for m in read_messages(Path(stepped["log_path"])) if m.topic == Keys(swarm).world_state]
    assert len(times) == ticks_total + 1
    gaps = [(b - a) * 1e-9 for a, b in itertools.pairwise(times)]
    assert min(gaps) >= 0 and max(gaps) < 1.0, (min(gaps), max(gaps))
    assert (times[-1] - times[0]) * 1e-9 == pytest.approx(stepped["wall_time_s"], abs=1.0)
