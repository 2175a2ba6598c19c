"""The fuzzed receivers' case counts: a worker of pytest-xdist hands its counts to the controller
at its end, which prints them all (tests/conftest.py's summary)."""

from __future__ import annotations

from tests.fuzz import CASES


def pytest_sessionfinish(session) -> None:
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:  # an xdist worker: the controller prints
        workeroutput["fuzz_cases"] = dict(CASES)
