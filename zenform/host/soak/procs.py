"""The soak's view of processes, from /proc: a process's RSS and descriptors, and what is left
over of a finished soak.

Pids are reused: this machine's pid_max may be 32,768, and a soak that runs for half an hour
beside other work (a test suite) wraps it. A robot killed by the chaos early in the run leaves
its pid, and so its process-group id, free for anyone's new session leader. So a process group
counts as left over only where one of its members is still the soak's descendant, and the soak
makes itself the child subreaper (`adopt_orphans`), so that a process of its whose parent died
is handed to the soak, not to init, and stays its descendant."""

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


PR_SET_CHILD_SUBREAPER = 36


def adopt_orphans() -> bool:
    """Make this process the child subreaper: an orphaned descendant is re-parented to it, not to
    init, so it is still found as a descendant (PR_SET_CHILD_SUBREAPER); False where the kernel
    refuses."""
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _ppid_table() -> dict[int, tuple[int, int, str]]:
    """Each process visible in /proc: pid -> (parent pid, process group, command line)."""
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
        out[int(entry.name)] = (int(fields[1]), int(fields[2]),
                                cmdline + (" <zombie>" if fields[0] == b"Z" else ""))
    return out


def leftovers(started: list[dict], swarm: str) -> list[str]:
    """What is still there of a finished soak: a child still alive, a process group of a child
    with a member that is still a descendant of this process (another member is a stranger who
    reuses the pid), a descendant of this process other than multiprocessing's own helpers, any
    process whose command line names the swarm."""
    table = _ppid_table()
    me = os.getpid()
    children: defaultdict[int, list[int]] = defaultdict(list)
    for pid, (ppid, _pgid, _cmd) in table.items():
        children[ppid].append(pid)
    descendants: list[int] = []  # one walk of the tree below this process, in its order
    stack = list(children[me])
    while stack:
        pid = stack.pop()
        descendants.append(pid)
        stack.extend(children[pid])
    groups: defaultdict[int, list[int]] = defaultdict(list)  # process group -> its members that are ours
    for pid in descendants:
        groups[table[pid][1]].append(pid)
    left = []
    for entry in started:
        proc = entry["proc"]
        try:
            pid = proc.pid
        except ProcessLookupError:
            continue  # a fork that never happened
        if proc.poll() is None:
            left.append(f"{entry['name']} (pid {pid}) is still running")
        members = sorted(groups.get(pid, ()))
        if members:
            left.append(f"the process group of {entry['name']} (pgid {pid}) still has processes "
                        f"({', '.join(f'pid {p}' for p in members[:5])})")
    for pid in descendants:
        cmd = table[pid][2]
        if "multiprocessing" in cmd and pid in children[me]:  # the fork server, the resource tracker
            continue
        left.append(f"pid {pid} ({cmd[:120]}) is still a descendant of the soak")
    for pid, (_ppid, _pgid, cmd) in table.items():
        words = cmd.split()
        if pid != me and any(words[i] == "--swarm" and words[i + 1] == swarm for i in range(len(words) - 1)):
            entry_text = f"pid {pid} ({cmd[:120]}) names the swarm {swarm}"
            if not any(f"pid {pid} " in line for line in left):
                left.append(entry_text)
    return left
