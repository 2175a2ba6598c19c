"""protocol.process: stop signals caught around a blocking call, and the wall clock that never jumps."""

from __future__ import annotations

import signal
import threading
import time

import pytest

from protocol.process import Stopped, catch_stop_signals, steady_time_ns


@pytest.fixture
def handlers():
    """Record what reaches the handlers in place before `catch_stop_signals`; restore them after."""
    got: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, _f: got.append(signum)) for sig in (signal.SIGINT,
                                                                                          signal.SIGTERM)}
    try:
        yield got
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def test_a_signal_is_noted_and_the_caller_stops(handlers):
    with pytest.raises(Stopped) as err, catch_stop_signals() as caught:
        signal.raise_signal(signal.SIGTERM)
        assert caught is not None and caught.first == signal.SIGTERM
        raise Stopped(caught.first, "waiting for a router at tcp/127.0.0.1:1")
    assert err.value.exit_code == 143 and str(err.value) == \
        "stopped by SIGTERM while waiting for a router at tcp/127.0.0.1:1"
    assert handlers == []  # acted on: not passed on


def test_a_signal_not_acted_on_reaches_the_handler_that_was_there(handlers):
    with catch_stop_signals() as caught:
        signal.raise_signal(signal.SIGINT)  # e.g. it came just as the session opened
        assert caught is not None and caught.first == signal.SIGINT and handlers == []
    assert handlers == [signal.SIGINT]
    with catch_stop_signals():
        pass
    assert handlers == [signal.SIGINT]  # nothing caught, nothing passed on


def test_outside_the_main_thread_nothing_is_caught():
    seen = []
    t = threading.Thread(target=lambda: seen.append(catch_stop_signals().__enter__()))
    t.start()
    t.join()
    assert seen == [None]


def test_steady_time_is_wall_time_that_moves_with_the_monotonic_clock():
    a, m0 = steady_time_ns(), time.monotonic_ns()
    time.sleep(0.01)
    b, m1 = steady_time_ns(), time.monotonic_ns()
    assert abs((b - a) - (m1 - m0)) < 2_000_000
    assert abs(b - time.time_ns()) < 5_000_000_000  # the machine's clock was not stepped during the tests
