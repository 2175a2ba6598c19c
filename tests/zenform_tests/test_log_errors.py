"""Every log verb on a file that is not a good zenform log: one line, non-zero, no traceback."""

from __future__ import annotations

import pytest
from mcap.writer import Writer

from tests.conftest import Procs


def _other_tools_mcap(path) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone-else")
        sid = w.register_schema("Imu", "jsonschema", b"{}")
        cid = w.register_channel("/imu", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    (tmp / "text.mcap").write_text("this is not an MCAP file\n")
    _other_tools_mcap(tmp / "other.mcap")
    full = (tmp / "other.mcap").read_bytes()
    (tmp / "truncated.mcap").write_bytes(full[:12])  # magic and a torn header: nothing zenform in it
    return {"missing": tmp / "missing.mcap", "not mcap": tmp / "text.mcap", "truncated": tmp / "truncated.mcap",
            "no zenform channels": tmp / "other.mcap"}


@pytest.mark.parametrize("verb", [["info", "--json"], ["resim"], ["plot"], ["replay", "--max-speed"]])
@pytest.mark.parametrize("case", ["missing", "not mcap", "truncated", "no zenform channels"])
def test_bad_log_gives_one_line(tmp_path, bad_files, verb, case):
    procs = Procs(tmp_path)
    try:
        args = [verb[0], str(bad_files[case]), *verb[1:]]
        if verb[0] == "replay":
            args += ["--connect", "tcp/127.0.0.1:1", "--wait-subscribers", "0"]
        res = procs.run(*args, timeout=60)
    finally:
        procs.cleanup()
    assert res.returncode != 0, (case, res.stdout)
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert str(bad_files[case].name) in lines[0] or case == "missing" and "no such file" in lines[0]


def test_summary_of_one_robot_has_no_pair_distance():
    """One robot has no pair: the summary says "none" instead of raising (issue 17's traceback)."""
    from zenform.summary import format_summary

    s = {"scenario": "solo", "robots": 1, "ticks": 10, "sim_time_s": 0.1, "wall_time_s": 0.5,
         "radial_error_max_m": 0.25, "spacing_error_max_rad": None, "min_pair_distance_m": None,
         "initial_min_pair_distance_m": None, "order_violations": 0, "convergence_time_s": None,
         "deadline_misses": 0, "rejected_messages": 0}
    text = format_summary(s)
    assert "min distance    none (initially none)" in text and "spacing error  none" in text
    assert "radial error    0.2500 m" in text
