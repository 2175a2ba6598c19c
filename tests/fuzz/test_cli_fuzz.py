"""The command line, fuzzed in-process through `zenform.cli.main(argv)`: every verb, a valid
base, one wrong argument (and random valid noise) → exit code 2 and exactly one line on
stderr, no traceback. Every wrong argument is one that is refused before anything connects
or starts; an alarm turns a verb that would wait forever into a failure instead of a hang."""

from __future__ import annotations

import argparse
import string

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from protocol.errors import BadInput
from protocol.keys import check_swarm
from protocol.session import check_endpoint
from tests.conftest import SCENARIOS, free_port
from tests.fuzz import CASES
from tests.fuzz.payloads import fuzz_settings
from tests.inproc import run_main
from zenform.args import duration, integer, number, robot_ids, size
from zenform.logs.recorder import MIN_SPLIT_SIZE

PORT = free_port()  # nothing listens here: a verb that got past its checks would wait, not connect
EP = f"tcp/127.0.0.1:{PORT}"
SCENARIO = str(SCENARIOS / "uniform_circle.toml")
MISSING = "/nonexistent/zenform-fuzz"

BASES = {
    "run": ["run", SCENARIO, "--out", "/tmp/zenform-fuzz-never", "--listen", EP],
    "world": ["world", SCENARIO, "--connect", EP],
    "robot": ["robot", "--id", "1", "--connect", EP],
    "babble": ["babble", "--id", "1", "--connect", EP],
    "record": ["record", "-o", "/tmp/zenform-fuzz-never.mcap", "--connect", EP],
    "router": ["router", "--listen", EP],
    "monitor": ["monitor", "--connect", EP, "--duration", "1"],
    "chaos": ["chaos", "--connect", EP, "--kill", "3"],
    "info": ["info", MISSING + ".mcap"],
    "resim": ["resim", MISSING + ".mcap"],
    "replay": ["replay", MISSING + ".mcap", "--connect", EP],
    "plot": ["plot", MISSING + ".mcap"],
    "recover": ["recover", MISSING + ".mcap", "-o", "/tmp/zenform-fuzz-never-fixed.mcap"],
}
ZENOH_VERBS = ("world", "robot", "babble", "record", "router", "monitor", "chaos", "replay")


def _refused(parse, text: str) -> bool:
    try:
        parse(text)
    except (argparse.ArgumentTypeError, ValueError, TypeError, OverflowError, BadInput):
        return True
    return False


def _bad_for(parse) -> st.SearchStrategy[str]:
    candidates = st.one_of(st.sampled_from(["", "x", "1.5", "-1", "1e3", "nan", "inf", "-inf", "0x10", "--", "1 2",
                                            "٣", "1e999", "9" * 400, "5 parsecs", "1\n2", "-0.5", "0"]),
                           st.text(string.printable, max_size=8))
    return candidates.filter(lambda t: _refused(parse, t))


# Per verb: (option, a parser that refuses the value) for its typed options: the zenform.args types
# each option is declared with.
WHOLE, SECONDS, POSITIVE, AT_LEAST_0 = integer(0), duration(0, strict=True), number(0, strict=True), duration(0)
TYPED = {
    "run": [("--robots", WHOLE), ("--duration", SECONDS), ("--seed", WHOLE), ("--start-timeout", SECONDS)],
    "world": [("--robots", WHOLE), ("--duration", SECONDS), ("--seed", WHOLE), ("--start-timeout", SECONDS),
              ("--relays", WHOLE), ("--connect-timeout", SECONDS)],
    "robot": [("--id", WHOLE), ("--connect-timeout", SECONDS)],
    "babble": [("--id", WHOLE), ("--rate", POSITIVE)],
    "record": [("--split-size", size(MIN_SPLIT_SIZE)), ("--split-duration", SECONDS)],
    "monitor": [("--duration", SECONDS), ("--interval", SECONDS)],
    "chaos": [("--at", AT_LEAST_0), ("--for", AT_LEAST_0), ("--delay", AT_LEAST_0), ("--jitter", AT_LEAST_0),
              ("--drop", number(0, maximum=1)), ("--noise", number(0)), ("--timeout", AT_LEAST_0),
              ("--kill", robot_ids(allow_all=True)), ("--robots", robot_ids(allow_all=True))],
    "replay": [("--rate", POSITIVE), ("--start", AT_LEAST_0), ("--end", AT_LEAST_0),
               ("--wait-subscribers", AT_LEAST_0)],
}


@st.composite
def wrong_argv(draw) -> tuple[str, list[str], str]:
    verb = draw(st.sampled_from(sorted(BASES)))
    argv = list(BASES[verb])
    kinds = ["unknown option", "missing file"]
    if verb in TYPED:
        kinds.append("typed value")
    if verb in ZENOH_VERBS:
        kinds += ["endpoint", "swarm", "zenoh config", "lease"]
    if verb == "run":
        kinds += ["listen", "swarm"]
    if verb in ("robot", "babble", "record", "recover"):
        kinds.append("missing required")
    if verb in ("world", "chaos"):
        kinds.append("choice")
    kind = draw(st.sampled_from(kinds))
    if kind == "unknown option":
        argv.insert(draw(st.integers(1, len(argv))), "--zz-" + draw(st.text(string.ascii_letters + "-\n=é", max_size=6)))
    elif kind == "missing file":
        name = MISSING + draw(st.text(string.ascii_letters + " \n.é", max_size=8))
        if verb in ("run", "world"):
            argv[1] = name + ".toml"
        elif verb in ("info", "resim", "replay", "plot", "recover"):
            argv[1] = name + ".mcap"
        elif verb == "chaos":
            argv = ["chaos", name + ".toml", "--connect", EP]
        else:
            argv += ["--zenoh-config", name + ".json5"]
    elif kind == "typed value":
        option, parse = draw(st.sampled_from(TYPED[verb]))
        argv += [option, draw(_bad_for(parse))]
    elif kind in ("endpoint", "listen"):
        text = draw(st.one_of(st.text(string.printable, max_size=20), st.sampled_from(
            ["tcp/nowhere", "tcp/127.0.0.1:99999", "tcp/:7447", "7447", "http://x:1", "tcp/127.0.0.1:-1"])))
        assume(_refused(check_endpoint, text) or kind == "listen")
        if kind == "listen":
            assume(_refused(check_endpoint, text) or not text.startswith(("tcp/127.0.0.1:", "tcp/localhost:")))
            argv[argv.index("--listen") + 1] = text
        else:
            argv += ["--connect", text]
    elif kind == "swarm":
        argv += ["--swarm", draw(st.text(string.printable + "é/", max_size=70).filter(lambda t: _refused(check_swarm, t)))]
    elif kind == "zenoh config":
        argv += ["--zenoh-config", MISSING + ".json5"]
    elif kind == "lease":
        argv += ["--lease-ms", draw(st.sampled_from(["-5", "0", "x", "1.5", "99999999999999999999999"]))]
    elif kind == "missing required":
        required = {"robot": "--id", "babble": "--id", "record": "-o", "recover": "-o"}[verb]
        i = argv.index(required)
        del argv[i:i + 2]
    elif kind == "choice":
        argv += (["--process-faults", draw(st.text(max_size=6).filter(lambda t: t not in ("wait", "stdio", "none")))]
                 if verb == "world" else ["--link", draw(st.text(max_size=6).filter(lambda t: t not in ("sense", "cmd")))])
    return verb, argv, kind


@fuzz_settings(150)
@given(wrong_argv())
def test_every_wrong_argument_is_one_line_and_exit_2(case):
    verb, argv, kind = case
    CASES[f"cli {verb}"] += 1
    code, stderr = run_main(argv)
    lines = stderr.strip().splitlines()
    assert code == 2, (argv, kind, code, stderr)
    assert len(lines) == 1 and "Traceback" not in stderr, (argv, kind, stderr)
    assert "error" in lines[0]


@fuzz_settings(80)
@given(st.lists(st.text(string.printable + "é", max_size=12), max_size=5))
def test_random_argv(argv):
    """Any argv at all: never a traceback, always one line when refused (a verb's first argument is
    random text here, so nothing can start)."""
    assume(not any(a.startswith(("-h", "--h")) for a in argv))  # help prints many lines, exit 0
    assume(not argv or argv[0] not in BASES)  # a real verb with random args: the test above
    CASES["cli random argv"] += 1
    code, stderr = run_main(argv)
    assert code == 2 and len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr, (argv, stderr)


@pytest.mark.parametrize("argv", [
    ["robot", "--id", "1", "--connect", EP, "--zenoh-config", MISSING + ".json5"],  # was exit code 1
    ["robot", "--id", "1", "--connect", EP, "--lease-ms", "-5"],  # was exit code 1 (Zenoh refused it)
    ["run", MISSING + "\n.toml"],  # was two lines
    ["robot", "--zz-a\nb"],  # was two lines
    ["replay", MISSING + ".mcap", "--connect", EP, "--start", "nan"],  # was accepted (float("nan"))
    ["chaos", "--connect", EP, "--kill", "03"],  # robot ids are canonical decimals
])
def test_regression_cli_cases_the_fuzzing_found(argv):
    code, stderr = run_main(argv)
    assert code == 2 and len(stderr.strip().splitlines()) == 1, stderr
