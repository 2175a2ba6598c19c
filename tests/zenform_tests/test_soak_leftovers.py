"""The soak's left-over check against real processes: an orphan of a soak's child is found (the
soak is their subreaper), and a stranger whose session reuses an ended child's pid is not (the
30-minute soak at 2340233 failed on exactly that: pid_max 32,768 wrapped beside a test suite)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# Runs in a fresh interpreter: the subreaper setting is the process's for life.
SCRIPT = textwrap.dedent("""
    import json, os, subprocess, sys
    from zenform.host.soak.procs import adopt_orphans, leftovers

    class Ended:  # an ended child, as a launcher holds it, whose pid a stranger now reuses
        def __init__(self, pid):
            self.pid = pid
        def poll(self):
            return 0

    adopted = adopt_orphans()
    # A child that leaves a process of its group behind and exits: the orphan is ours now.
    child = subprocess.Popen(["sh", "-c", "sleep 60 & echo $!"], stdout=subprocess.PIPE,
                             start_new_session=True, text=True)
    orphan = int(child.stdout.readline())
    child.wait()
    print(json.dumps({"pgid": child.pid, "orphan": orphan}), flush=True)
    left_orphan = leftovers([{"name": "robot-1", "proc": child}], "no-such-swarm")
    os.killpg(child.pid, 9)
    os.waitpid(orphan, 0)
    after = leftovers([{"name": "robot-1", "proc": child}], "no-such-swarm")
    left_stranger = leftovers([{"name": "robot-2", "proc": Ended(int(sys.argv[1]))}], "no-such-swarm")
    print(json.dumps({"adopted": adopted, "orphan": left_orphan, "stranger": left_stranger, "after": after}))
""")


def _kill_group(pgid: int) -> None:
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def test_an_orphan_is_left_over_and_a_stranger_reusing_the_pid_is_not():
    stranger = subprocess.Popen(["sleep", "60"], start_new_session=True)  # leads its own group
    check = subprocess.Popen([sys.executable, "-c", SCRIPT, str(stranger.pid)], cwd=ROOT, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    first = None
    try:
        out, err = check.communicate(timeout=60)
        assert check.returncode == 0, err
        first, result = (json.loads(line) for line in out.splitlines())
        assert result["adopted"] is True
        pgid, orphan = first["pgid"], first["orphan"]
        assert any(f"the process group of robot-1 (pgid {pgid}) still has processes (pid {orphan})" in line
                   for line in result["orphan"]), result["orphan"]
        assert any(line.startswith(f"pid {orphan} ") and "descendant of the soak" in line
                   for line in result["orphan"]), result["orphan"]
        assert os.getpgid(stranger.pid) == stranger.pid  # the group the ended child's pid names exists
        assert result["stranger"] == []
        assert result["after"] == []
    finally:
        for proc in (check, stranger):
            _kill_group(proc.pid)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                pytest.fail(f"pid {proc.pid} did not end")
        if first is not None:
            _kill_group(first["pgid"])
