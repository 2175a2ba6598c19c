"""`zenform ARGV` run in this process (`zenform.cli.main`, what the console script calls): for the
checks that a wrong argument, scenario or path is refused with exit code 2 and one line, which
need no subprocess (tests/integration/test_cli.py keeps a few as the console script's proof)."""

from __future__ import annotations

import contextlib
import io
import signal

from zenform import cli


class _Hung(Exception):
    pass


def run_main(argv: list[str]) -> tuple[int, str]:
    """`zenform ARGV` in this process: (exit code, stderr). An alarm turns a verb that got past its
    checks and would wait or run (a regression) into a failure instead of a hang."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM)}

    def hung(signum, frame):
        raise _Hung(f"zenform {' '.join(argv)} did not stop within 20 s: it got past its checks")

    signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)
    err, out = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                code = cli.main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 2
    finally:
        signal.alarm(0)
        for s, h in saved.items():  # verbs install their own SIGINT/SIGTERM handlers
            signal.signal(s, h)
    return code, err.getvalue()


def one_clean_line(code: int, stderr: str, *needles: str) -> str:
    assert code == 2, (code, stderr)
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]
