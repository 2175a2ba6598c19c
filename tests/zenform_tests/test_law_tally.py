"""A log's tally of a plug-in law's failures: robot_exit where a process sent one, its last
announcement (law_failed, law_failures) where it was killed first, and a slot's next process
told apart by its counts starting again from zero."""

from __future__ import annotations

from pathlib import Path

from protocol import Event, EventKind
from zenform.logs.reader import RunLog


def ev(kind: EventKind, robot: int, **data) -> Event:
    return Event(0, kind, f"robot-{robot}", robot, "", data)


def announced(robot: int, n: int, kind: EventKind = EventKind.LAW_FAILURES) -> Event:
    extra = {"failure": "raised"} if kind == EventKind.LAW_FAILED else {}
    return ev(kind, robot, law="m:make", counts={"raised": n}, **extra)


def exited(robot: int, n: int) -> Event:
    return ev(EventKind.ROBOT_EXIT, robot, published={"cmd": 9}, rejected=0, law_failures={"raised": n} if n else {})


def tally(*events: Event) -> tuple[dict[str, int], int]:
    return RunLog(Path("x.mcap"), True, events=list(events)).law_failure_tally()


def test_exits_alone_sum():
    assert tally(announced(0, 1, EventKind.LAW_FAILED), announced(0, 40), exited(0, 55), exited(1, 0)) == (
        {"raised": 55}, 0)


def test_a_killed_process_adds_its_last_announcement():
    assert tally(announced(0, 1, EventKind.LAW_FAILED), announced(0, 30), announced(0, 50), exited(1, 7)) == (
        {"raised": 57}, 1)


def test_a_slots_next_process_is_told_apart_even_when_it_never_fails():
    killed_then_clean = (announced(0, 1, EventKind.LAW_FAILED), announced(0, 30), exited(0, 0))
    assert tally(*killed_then_clean) == ({"raised": 30}, 1)
    killed_then_failing = (announced(0, 30), announced(0, 1, EventKind.LAW_FAILED), announced(0, 20), exited(0, 25))
    assert tally(*killed_then_failing) == ({"raised": 55}, 1)
