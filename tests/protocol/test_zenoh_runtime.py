"""Every zenform process runs Zenoh's rx, acc and net tasks on app's one worker (protocol.session's
ZENOH_RUNTIME_DEFAULT) unless ZENOH_RUNTIME says otherwise: checked in a process of its own, by
the names of the threads Zenoh started once a session is open."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

SCRIPT = textwrap.dedent("""
    import os, sys, time
    from protocol import open_session, zenoh_config

    def runtimes():
        names = set()
        for t in os.listdir("/proc/self/task"):
            try:
                names.add(open(f"/proc/self/task/{t}/comm").read().strip().rsplit("-", 1)[0])
            except OSError:  # a thread that just ended
                pass
        return sorted(names & {"app", "rx", "tx", "acc", "net"})

    session = open_session(zenoh_config(mode="peer"))
    # Zenoh starts its threads as its tasks first run, not all inside open: wait for the one
    # expected (app, or net where it keeps its own runtime), then a moment for any other to show.
    deadline = time.monotonic() + 20
    while sys.argv[1] not in runtimes() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    print(os.environ["ZENOH_RUNTIME"])
    print(" ".join(runtimes()))
    session.close()
""")


def _run(env_runtime: str | None, expected: str) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if env_runtime is not None:
        env["ZENOH_RUNTIME"] = env_runtime
    res = subprocess.run([sys.executable, "-c", SCRIPT, expected], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    return res.stdout.splitlines()


def test_zenoh_runs_on_one_app_worker_by_default():
    from protocol.session import ZENOH_RUNTIME_DEFAULT

    runtime, threads = _run(None, "app")
    assert runtime == ZENOH_RUNTIME_DEFAULT
    assert threads.split() == ["app"], threads  # net (and rx, acc, once links come) handed over to app


def test_a_zenoh_runtime_of_the_users_is_left_alone():
    runtime, threads = _run("(app: (worker_threads: 1))", "net")
    assert runtime == "(app: (worker_threads: 1))"
    assert threads.split() == ["app", "net"], threads  # net keeps its own runtime, as Zenoh's default
