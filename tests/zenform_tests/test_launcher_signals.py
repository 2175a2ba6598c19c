"""A launcher's Ctrl-C never lands half-way through starting, polling or waiting for a child
(zenform.host.children): seen in CI and by hand under load, a `zenform run` given Ctrl-C as it
started hung for good in its teardown (Popen's waitpid lock left held by a KeyboardInterrupt, so
`poll` said "running" of an exited world and `wait` blocked), or exited 1 with a traceback (the
inherited handler raised in the child's preexec_fn). Each case runs in a process of its own, with
real signals."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    p = subprocess.Popen([sys.executable, "-c", textwrap.dedent(script), *args], cwd=ROOT, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, 9)
            p.wait(10)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def test_a_stop_signal_inside_a_childs_poll_is_raised_after_it_with_the_lock_free():
    """The signal comes while Popen's waitpid lock is held (from inside the poll itself, the
    window a signal from outside hits by chance); the KeyboardInterrupt comes after the poll
    returned, and the exited child is then seen as exited and reaped."""
    res = _run("""
        import os, signal, subprocess, sys
        from zenform.host.children import Child, interrupt_on_signals

        got = interrupt_on_signals()
        child = Child([sys.executable, "-c", "pass"])
        os.waitid(os.P_PID, child.pid, os.WEXITED | os.WNOWAIT)  # it has exited, not yet reaped
        inner = subprocess.Popen._internal_poll
        completed = []

        def poll_with_a_signal(self, **kw):
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # bytecode for the handler to run in, were it not deferred
                pass
            completed.append(inner(self, **kw))
            return completed[-1]

        subprocess.Popen._internal_poll = poll_with_a_signal
        try:
            child.poll()
            print("no interrupt")
        except KeyboardInterrupt:
            subprocess.Popen._internal_poll = inner
            print("interrupted after poll", completed, got.signum == signal.SIGINT,
                  child._waitpid_lock.locked(), child.poll(), child.wait(5))
    """)
    assert res.stdout.split() == ["interrupted", "after", "poll", "[0]", "True", "False", "0", "0"], res.stderr


def test_deferred_sections_raise_once_on_leaving_the_outermost_and_only_in_the_main_thread():
    res = _run("""
        import os, signal, threading
        from zenform.host.children import deferred_interrupts, interrupt_on_signals

        interrupt_on_signals()
        steps = []
        try:
            with deferred_interrupts():
                with deferred_interrupts():
                    os.kill(os.getpid(), signal.SIGTERM)
                    for _ in range(1000):
                        pass
                    steps.append("inner end")
                steps.append("outer end")
        except KeyboardInterrupt:
            steps.append("raised")
        seen = []

        def other_thread():
            with deferred_interrupts():  # no effect here: handlers run in the main thread
                seen.append("thread")

        t = threading.Thread(target=other_thread)
        t.start()
        t.join()
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(100000):
                pass
            steps.append("not raised")
        except KeyboardInterrupt:
            steps.append("raised again")
        print(" ".join(steps + seen))
    """)
    assert res.stdout.split() == ["inner", "end", "outer", "end", "raised", "raised", "again", "thread"], res.stderr


def test_a_stop_signal_pending_in_a_child_before_exec_ends_it_without_a_traceback():
    """As a Ctrl-C sent to the launcher's group between fork and setsid leaves it: pending in the
    child, with the launcher's Python handler inherited. The child ends by that signal, and the
    launcher's Popen returns (before: SubprocessError, "Exception occurred in preexec_fn")."""
    res = _run("""
        import os, signal, sys
        from zenform.host import children

        children.interrupt_on_signals()

        def pending_then_die_with_parent():
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            os.kill(os.getpid(), signal.SIGINT)  # pending in the child only
            children._die_with_parent()

        p = children.Child([sys.executable, "-c", "print('exec reached')"], stdout=sys.stdout,
                           preexec_fn=pending_then_die_with_parent)
        print("popen returned", p.wait(10))
    """)
    assert res.stdout.split() == ["popen", "returned", "-2"], (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr
