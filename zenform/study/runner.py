"""Running a study's points: on this machine's cores, on a Dask cluster, or one real swarm at a
time, appending each finished point to the results file so a sweep can be resumed.

The results are a CSV file (`results.csv`: one row per point, the axes then the metrics)
beside `study.json`, which records what the rows were computed from; a point already in
the file is not run again. Ctrl-C stops the running points and keeps every finished one.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import sys
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol.errors import BadInput, ZenformError

from .spec import METRICS, Point, StopRule, Study

__all__ = ["RESULTS", "Task", "check_dask_address", "load_results", "run_points", "run_task"]

RESULTS = "results.csv"
META = "study.json"
FAST_CHUNK_MAX = 64  # points vectorised together at most (memory grows with P N²)
_DASK = re.compile(r"(tcp|tls|inproc|ucx)://[^\s/]+(:\d+)?$")


@dataclass(frozen=True)
class Task:
    """Points run together: one (exact, processes) or a group of one robot count (fast)."""

    executor: str
    points: tuple[tuple[int, Any], ...]  # (index, Scenario)
    stop: StopRule
    workdir: str = ""


def run_task(task: Task) -> list[tuple[int, dict[str, Any], float]]:
    """Run a task's points; (index, metrics, wall seconds) for each (the wall time shared in a group)."""
    t0 = time.perf_counter()
    if task.executor == "fast":
        from .fast import run_fast

        results = run_fast([(sc, task.stop) for _, sc in task.points])
        wall = (time.perf_counter() - t0) / len(results)
        return [(i, r, wall) for (i, _), r in zip(task.points, results, strict=True)]
    out = []
    for i, sc in task.points:
        t0 = time.perf_counter()
        if task.executor == "exact":
            from .exact import run_exact

            r = run_exact(sc, task.stop)
        else:
            from .processes import run_processes

            r = run_processes(sc, task.stop, Path(task.workdir) / f"point-{i}")
        out.append((i, r, time.perf_counter() - t0))
    return out


def _tasks(study: Study, pending: list[Point], executor: str, jobs: int, workdir: Path) -> list[Task]:
    if executor != "fast":
        return [Task(executor, ((p.index, p.scenario),), study.stop, str(workdir)) for p in pending]
    groups: dict[tuple[int, float], list[Point]] = {}
    for p in pending:
        groups.setdefault((p.scenario.count, p.scenario.tick_hz), []).append(p)
    # Enough tasks to keep every worker busy, each as large as that allows (vectorised).
    size = max(1, min(FAST_CHUNK_MAX, math.ceil(len(pending) / max(1, jobs))))
    tasks = []
    for (n, _), members in sorted(groups.items(), key=lambda kv: -kv[0][0] * len(kv[1])):
        cap = max(1, min(size, (1 << 22) // max(1, n * n)))  # the pair-distance arrays stay small
        for j in range(0, len(members), cap):
            chunk = members[j:j + cap]
            tasks.append(Task("fast", tuple((p.index, p.scenario) for p in chunk), study.stop))
    return tasks


def check_dask_address(address: str) -> str:
    """A Dask scheduler address (`tcp://HOST:PORT`), or BadInput in one line."""
    if not _DASK.match(address):
        raise BadInput(f"--dask {address!r}: expected a scheduler address like tcp://HOST:8786")
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise BadInput("--dask needs dask.distributed: pip install 'zenform[dask]'") from None
    return address


def _columns(study: Study) -> list[str]:
    return ["index", "point", *study.axis_names, *METRICS, "executor", "wall_s"]


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _parse_cell(text: str) -> Any:
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def load_results(out_dir: Path, study: Study) -> list[dict[str, Any]]:
    """The rows of a results file written for this study (BadInput if it was written for another)."""
    path = out_dir / RESULTS
    if not path.exists():
        return []
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return []
        if header != _columns(study):
            raise BadInput(f"{path}: written for another study (its columns differ); give another --out, "
                           "or --fresh to start again")
        rows = []
        for line in reader:
            if len(line) != len(header):
                continue  # a row cut short by a kill: that point runs again
            row = {k: _parse_cell(v) for k, v in zip(header, line, strict=True)}
            row["point"] = line[1]
            rows.append(row)
    return rows


class _Progress:
    """A one-line progress bar on stdout, drawn only when stdout is a terminal."""

    def __init__(self, total: int, done: int, enabled: bool) -> None:
        self.total, self.done, self.enabled = total, done, enabled
        self.start_done, self.t0 = done, time.monotonic()

    def advance(self, n: int) -> None:
        self.done += n
        self.draw()

    def draw(self) -> None:
        if not self.enabled:
            return
        width = 30
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * round(width * frac) + "." * (width - round(width * frac))
        spent = time.monotonic() - self.t0
        ran = self.done - self.start_done
        left = "" if ran == 0 else f", ~{_clock(spent / ran * (self.total - self.done))} left"
        sys.stdout.write(f"\r[{bar}] {self.done}/{self.total} points, {_clock(spent)}{left}  ")
        sys.stdout.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stdout.write("\n")
            sys.stdout.flush()


def _clock(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def _drop_partial_row(path: Path) -> None:
    """A row cut short (the process was killed mid-write) is removed: that point runs again."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with path.open("r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def _ignore_sigint() -> None:
    """A pool worker: Ctrl-C is the parent's to handle, and SIGTERM kills it outright, whatever handler
    the parent had (a worker that inherited one would survive `pool.terminate()` while it waits on
    the task queue's lock, and `pool.join()` would wait for ever)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _local(tasks: list[Task], jobs: int) -> Generator[list[tuple[int, dict[str, Any], float]], None, None]:
    if jobs <= 1 or len(tasks) <= 1:
        for t in tasks:
            yield run_task(t)
        return
    import multiprocessing

    ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    pool = ctx.Pool(min(jobs, len(tasks)), initializer=_ignore_sigint)
    try:
        yield from pool.imap_unordered(run_task, tasks)
        pool.close()
    finally:
        pool.terminate()  # Ctrl-C or an error: the workers stop now (finished points are saved)
        pool.join()


def _dask(tasks: list[Task], address: str) -> Generator[list[tuple[int, dict[str, Any], float]], None, None]:
    from distributed import Client, as_completed

    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ZenformError(f"--dask {address}: no scheduler answered ({exc})") from None
    futures = client.map(run_task, tasks, pure=False)
    try:
        for _, result in as_completed(futures, with_results=True):
            yield result
    finally:
        client.cancel(futures)
        client.close()


def run_points(study: Study, out_dir: Path, *, executor: str, jobs: int, dask: str | None = None,
               fresh: bool = False, progress: bool = False,
               on_result: Callable[[dict[str, Any]], None] | None = None) -> tuple[int, int]:
    """Run every point not yet in the results; (points run now, points already there).

    KeyboardInterrupt propagates after the pool is stopped; every row written is kept.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    meta_path, results_path = out_dir / META, out_dir / RESULTS
    meta = {"study": str(study.path), "name": study.name, "digest": study.digest, "executor": executor,
            "axes": study.axis_names}
    if fresh:
        results_path.unlink(missing_ok=True)
    elif meta_path.exists() and results_path.exists():
        try:
            old = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            old = {}
        if (old.get("digest"), old.get("executor")) != (study.digest, executor):
            what = "another executor" if old.get("digest") == study.digest else "another version of the study"
            raise BadInput(f"{results_path}: computed by {what}; give another --out, or --fresh to start again")
    _drop_partial_row(results_path)
    done = {r["point"] for r in load_results(out_dir, study)}
    pending = [p for p in study.points if p.key not in done]
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    columns = _columns(study)
    new_file = not results_path.exists() or results_path.stat().st_size == 0
    by_index = {p.index: p for p in study.points}
    bar = _Progress(len(study.points), len(study.points) - len(pending), progress)
    ran = 0
    with results_path.open("a", newline="") as f:
        writer = csv.writer(f)
        if new_file:
            writer.writerow(columns)
            f.flush()
        if not pending:
            return 0, len(done)
        bar.draw()
        tasks = _tasks(study, pending, executor, jobs, out_dir / "points")
        source = _dask(tasks, dask) if dask else _local(tasks, 1 if executor == "processes" else jobs)
        try:
            for results in source:
                for index, metrics, wall in results:
                    p = by_index[index]
                    row = {"index": index, "point": p.key, **p.values, **{m: metrics.get(m) for m in METRICS},
                           "executor": executor, "wall_s": round(wall, 4)}
                    writer.writerow([_cell(row[c]) for c in columns])
                    if on_result is not None:
                        on_result(row)
                f.flush()
                os.fsync(f.fileno())
                ran += len(results)
                bar.advance(len(results))
        finally:
            source.close()  # stops the pool or cancels the Dask futures now, not when collected
            bar.close()
    return ran, len(done)
