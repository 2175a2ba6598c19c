"""A forked robot's first steps (zenform.host.robot_entry.run), in a process of their own: a stop
signal that reached it while it was still in the launcher's process group (a Ctrl-C of the whole
run as it starts) ends it quietly with that signal's exit code, not with a KeyboardInterrupt
traceback in the run's output (seen once in CI: three robots' tracebacks after a Ctrl-C)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# As the fork server hands it over: the stop signals blocked (the launcher blocks them while it
# starts a robot), and here one already pending, as a signal to the launcher's group leaves it.
SCRIPT = textwrap.dedent("""
    import os, signal, sys
    from zenform.host import robot_entry

    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    os.kill(os.getpid(), getattr(signal, sys.argv[1]))
    robot_entry.run(["robot", "--id", "0", "--connect", "tcp/127.0.0.1:9"], sys.argv[2], os.getppid())
""")


@pytest.mark.parametrize(("sig", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_stop_signal_pending_from_the_launchers_group_ends_the_robot_quietly(tmp_path, sig, code):
    log = tmp_path / "robot-0.log"
    # Not a session leader already (a fork server's child is not): robot_entry makes its own session.
    p = subprocess.Popen([sys.executable, "-c", SCRIPT, sig, str(log)], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()  # by pid: it leads a group of its own once past setsid
            p.wait(10)
    assert p.returncode == code, err
    assert err == "" and out == ""
    assert not log.exists() or "Traceback" not in log.read_text()
