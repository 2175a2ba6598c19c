"""Print how many cases each fuzzed receiver was given (the figure the fuzzing issue asks for)."""

from __future__ import annotations

from tests.fuzz import CASES


def pytest_terminal_summary(terminalreporter) -> None:
    if not CASES:
        return
    terminalreporter.section("fuzz: generated cases per receiver")
    for name, count in sorted(CASES.items()):
        terminalreporter.write_line(f"{count:8d}  {name}")
