"""Foxglove's TypeScript MCAP reader (`@mcap/core`'s McapIndexedReader), run by node on files:
tests/mcap_ts/read.mjs checks each file's summary, data-section and chunk CRCs, reads every
message through the indexes and prints one JSON line a file. `make` installs its locked
packages (npm ci); without node the tests that need it skip and say so."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
READER = ROOT / "tests" / "mcap_ts"


def node_reader() -> list[str]:
    """The command that runs the reader; skips the test without node, fails it without the packages."""
    if shutil.which("node") is None:
        pytest.skip("node is not installed: Foxglove's TypeScript MCAP reader (@mcap/core) runs in node")
    if not (READER / "node_modules" / "@mcap" / "core").is_dir():
        pytest.fail(f"node is here but {READER}/node_modules is not: `make .venv/.installed` installs it "
                    f"(npm ci in {READER.relative_to(ROOT)})", pytrace=False)
    return ["node", str(READER / "read.mjs")]


def ts_read(*paths: Path) -> list[dict]:
    """What @mcap/core reads in each file; the test fails if it refuses one."""
    res = subprocess.run([*node_reader(), *map(str, paths)], capture_output=True, text=True, timeout=120,
                         start_new_session=True)
    assert res.returncode == 0, f"@mcap/core refused a file: {res.stderr.strip()}"
    return [json.loads(line) for line in res.stdout.splitlines()]
