"""The soak's view of processes, from /proc: a process's RSS and descriptors, and what is left
over of a finished soak."""

from __future__ import annotations

import os
import re
from collections import defaultdict
from pathlib import Path


def proc_sample(pid: int) -> dict | None:
    """RSS (kB) and open descriptors of process `pid`, from /proc; None if it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
    m = re.search(r"^VmRSS:\s+(\d+)\s+kB", status, re.M)
    return {"pid": pid, "rss_kb": int(m.group(1)) if m else 0, "fds": fds}


def _ppid_table() -> dict[int, tuple[int, str]]:
    """Each process visible in /proc: pid -> (parent pid, command line)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_bytes()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        fields = stat.rsplit(b")", 1)[1].split()
        out[int(entry.name)] = (int(fields[1]), cmdline + (" <zombie>" if fields[0] == b"Z" else ""))
    return out


def leftovers(started: list[dict], swarm: str) -> list[str]:
    """What is still there of a finished soak: a child or its process group still alive, a
    descendant of this process other than multiprocessing's own helpers, any process whose
    command line names the swarm."""
    left = []
    for entry in started:
        proc = entry["proc"]
        try:
            pid = proc.pid
        except ProcessLookupError:
            continue  # a fork that never happened
        if proc.poll() is None:
            left.append(f"{entry['name']} (pid {pid}) is still running")
        try:
            os.killpg(pid, 0)
            left.append(f"the process group of {entry['name']} (pgid {pid}) still has processes")
        except ProcessLookupError:
            pass
        except PermissionError:
            left.append(f"the process group {pid} of {entry['name']} exists (not ours now)")
    table = _ppid_table()
    me = os.getpid()
    children: defaultdict[int, list[int]] = defaultdict(list)
    for pid, (ppid, _cmd) in table.items():
        children[ppid].append(pid)
    stack = list(children[me])
    while stack:
        pid = stack.pop()
        cmd = table[pid][1]
        if "multiprocessing" in cmd and pid in children[me]:  # the fork server, the resource tracker
            stack.extend(children[pid])
            continue
        left.append(f"pid {pid} ({cmd[:120]}) is still a descendant of the soak")
        stack.extend(children[pid])
    for pid, (_ppid, cmd) in table.items():
        words = cmd.split()
        if pid != me and any(words[i] == "--swarm" and words[i + 1] == swarm for i in range(len(words) - 1)):
            entry_text = f"pid {pid} ({cmd[:120]}) names the swarm {swarm}"
            if not any(f"pid {pid} " in line for line in left):
                left.append(entry_text)
    return left
