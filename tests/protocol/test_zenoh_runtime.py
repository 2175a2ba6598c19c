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
    import os
    from protocol import open_session, zenoh_config

    session = open_session(zenoh_config(mode="peer"))
    names = sorted({open(f"/proc/self/task/{t}/comm").read().strip().rsplit("-", 1)[0]
                    for t in os.listdir("/proc/self/task")} - {"python", "python3", "zenoh"})
    print(os.environ["ZENOH_RUNTIME"])
    print(" ".join(n for n in names if n in ("app", "rx", "tx", "acc", "net")))
    session.close()
""")


def _run(env_runtime: str | None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if env_runtime is not None:
        env["ZENOH_RUNTIME"] = env_runtime
    res = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    return res.stdout.splitlines()


def test_zenoh_runs_on_one_app_worker_by_default():
    from protocol.session import ZENOH_RUNTIME_DEFAULT

    runtime, threads = _run(None)
    assert runtime == ZENOH_RUNTIME_DEFAULT
    assert threads.split() == ["app"], threads  # net (and rx, acc, once links come) handed over to app


def test_a_zenoh_runtime_of_the_users_is_left_alone():
    runtime, threads = _run("(app: (worker_threads: 1))")
    assert runtime == "(app: (worker_threads: 1))"
    assert threads.split() == ["app", "net"], threads  # net keeps its own runtime, as Zenoh's default
