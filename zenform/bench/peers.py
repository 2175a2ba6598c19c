"""The loops `zenform bench` measures the project against that were written apart from it, kept
beside the repository (../shared/bench, in CI too): the independent bare Zenoh loop, and the same
lockstep pattern on dora-rs (`dora_peer`: Python nodes, `dora run`, its own venv made by its
setup.sh). Each runs as a child of `Children` (its own process group, stopped by pid whatever
happens) and is read from its log; one that is not there is skipped with a line saying why.
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Callable
from pathlib import Path

from protocol.errors import ZenformError

SHARED_BENCH = Path(__file__).resolve().parents[2].parent / "shared" / "bench"
INDEPENDENT_BARE_LOOP = SHARED_BENCH / "bare_loop"
DORA_PEER = SHARED_BENCH / "dora_peer"
DORA_VENV_ENV = "DORA_BENCH_VENV"  # where dora_peer's setup.sh made its venv (run.sh reads the same variable)
# One result line each, in the bare loop's format: "<who> N=9 rounds/s 704  round p50 1.40 ms p99 2.45 ms"
_ROUNDS = re.compile(r"rounds/s ([0-9.]+)\s+round p50 ([0-9.]+) ms p99 ([0-9.]+) ms")
_DORA_CHECK = re.compile(r"dora N=\d+ check rounds (\d+)/(\d+) .* stale 0 dups 0 bad_rounds 0")

Wait = Callable[..., None]  # _Bench._wait(children, main, robots, timeout_s)


def dora_venv() -> Path:
    """The venv dora_peer's run.sh runs dora from ($DORA_BENCH_VENV, or where its setup.sh puts it)."""
    return Path(os.environ.get(DORA_VENV_ENV) or Path.home() / ".cache" / "dora-peer" / "venv")


def dora_missing() -> str | None:
    """Why the dora-rs peer cannot run here, as a line for the bench's output; None if it can."""
    if not (DORA_PEER / "run.sh").is_file():
        return f"the dora-rs peer was skipped: no {DORA_PEER / 'run.sh'}"
    if not (dora_venv() / "bin" / "dora").is_file():
        return (f"the dora-rs peer was skipped: no {dora_venv() / 'bin' / 'dora'} "
                f"(bash {DORA_PEER / 'setup.sh'} makes it; {DORA_VENV_ENV} names another venv)")
    return None


def parse_rounds(text: str, who: str) -> dict | None:
    """rounds/s and round p50/p99 (ms) from the first result line of `who` in a log; None if none."""
    for line in text.splitlines():
        m = _ROUNDS.search(line)
        if m and line.lstrip().startswith(who):
            return {"rounds_per_s": float(m.group(1)), "round_p50_ms": float(m.group(2)),
                    "round_p99_ms": float(m.group(3))}
    return None


def _alive_after(text: str) -> float | None:
    m = re.search(r"all alive after ([0-9.]+)s", text)
    return float(m.group(1)) if m else None


def independent_bare(out: Path, n: int, rounds: int, wait: Wait) -> dict | None:
    """The independent bare loop (bare_loop/world.py): its own world starts its N robots;
    rounds/s as it prints them. None where it is not there."""
    from ..host.children import Children, free_port

    script = INDEPENDENT_BARE_LOOP / "world.py"
    if not script.is_file():
        return None
    name = f"bare-independent-{n}"
    # Its figures are read from its log, which Children appends to: a log of an earlier bench in
    # the same --out would give that bench's figures (the first match) for this one's.
    (out / f"{name}.logs" / "world.log").unlink(missing_ok=True)
    children = Children(out / f"{name}.logs")
    try:
        children.start("world", [sys.executable, str(script), str(n), str(rounds), str(free_port())])
        wait(children, "world", [], 180.0 + rounds)
    finally:
        children.close()
    text = (children.logdir / "world.log").read_text(errors="replace")
    figures = parse_rounds(text, "")
    if figures is None:
        raise ZenformError(f"bench: the independent bare loop printed no rounds/s; logs in {children.logdir}")
    return {"robots": n, "rounds": rounds, **figures, "startup_s": _alive_after(text)}


def dora(out: Path, n: int, rounds: int, wait: Wait) -> dict:
    """dora_peer's run.sh for N robots and `rounds` rounds (`dora run`, the daemon in its own
    process, which run.sh stops with the nodes it spawned). Its world exits 1, and run.sh with
    it, when a round was lost, short or stale: that is an error here, not a figure."""
    from ..host.children import Children

    name = f"dora-{n}"
    (out / f"{name}.logs" / "dora.log").unlink(missing_ok=True)
    children = Children(out / f"{name}.logs")
    timeout_s = 120.0 + rounds
    try:  # run.sh keeps dora's own logs of each run under ~/.cache/dora-peer/runs (DORA_BENCH_RUNS)
        children.start("dora", ["bash", str(DORA_PEER / "run.sh"), str(n), str(rounds), f"{timeout_s:.0f}"])
        wait(children, "dora", [], timeout_s + 30.0)
    finally:
        children.close()
    text = (children.logdir / "dora.log").read_text(errors="replace")
    figures = parse_rounds(text, "dora")
    if figures is None or not _DORA_CHECK.search(text):
        raise ZenformError(f"bench: the dora-rs peer gave no checked result; logs in {children.logdir}")
    return {"robots": n, "rounds": rounds, **figures, "startup_s": _alive_after(text),
            "direct_path": "DIRECT zenoh node-to-node path" in text}


def peer_lines(rows: list[dict], notes: list[str]) -> list[str]:
    """The table's lines for the peers: each one's round times and start-up, and zenform ÷ dora."""
    lines = []
    ind_rows = [row for row in rows if row.get("bare_independent")]
    if ind_rows:
        lines.append("independent bare loop: " + "; ".join(
            f"N = {row['robots']}: p50 {figure(row['bare_independent']['round_p50_ms'], '.2f')} ms, "
            f"p99 {figure(row['bare_independent']['round_p99_ms'], '.2f')} ms, "
            f"start {figure(row['bare_independent']['startup_s'], '.2f')} s" for row in ind_rows))
    dora_rows = [row for row in rows if row.get("dora")]
    if dora_rows:
        lines.append("dora-rs peer (Python nodes, the bare pattern: no law, no world model, no recorder): " + "; ".join(
            f"N = {row['robots']}: {figure(row['dora']['rounds_per_s'])} rounds/s, p50 "
            f"{figure(row['dora']['round_p50_ms'], '.2f')} ms, start {figure(row['dora']['startup_s'], '.2f')} s, "
            f"project / dora {figure(row.get('project_over_dora'), '.2f')}"
            + ("" if row["dora"]["direct_path"] else " (some data on the daemon's path)") for row in dora_rows))
    return lines + [note for note in notes if note]


def figure(value: float | None, fmt: str = ".0f") -> str:
    """A figure of the bench's tables: `value` in `fmt`, "-" where it was not measured."""
    return "-" if value is None else format(value, fmt)
