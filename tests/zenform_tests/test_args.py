"""zenform.args: one grammar for every duration, size, count, number and robot id set of the CLI."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import pytest

from zenform import cli
from zenform.args import (
    RobotIds,
    duration,
    integer,
    integers,
    number,
    output_dir,
    output_file,
    robot_ids,
    size,
    start_after,
)


def _refused(parse, text: str) -> str:
    with pytest.raises(argparse.ArgumentTypeError) as err:
        parse(text)
    message = str(err.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize(("text", "seconds"), [
    ("30", 30.0), ("30s", 30.0), ("30 s", 30.0), ("30sec", 30.0), ("500ms", 0.5), ("2m", 120.0),
    ("2min", 120.0), ("1h", 3600.0), ("1.5", 1.5), (".5s", 0.5), ("1e3ms", 1.0), (" 2S ", 2.0), ("0", 0.0),
])
def test_durations(text, seconds):
    assert duration()(text) == pytest.approx(seconds)


@pytest.mark.parametrize("text", ["", "soon", "nan", "inf", "-inf", "infinity", "1e999", "5 parsecs", "2e",
                                  "1\n2", "-1", "-1s", "2 weeks", "0x10", "s"])
def test_durations_refused(text):
    _refused(duration(), text)


def test_duration_minimum():
    assert duration(0)("0") == 0.0
    assert "> 0 s" in _refused(duration(0, strict=True), "0s")
    assert ">= 5 s" in _refused(duration(5), "4s")
    assert duration(5)("5s") == 5.0


def test_sizes():
    parse = size(1000)
    assert parse("200000") == 200_000 and parse("200kB") == 200_000 and parse("50MB") == 50_000_000
    assert parse("1GiB") == 1 << 30 and parse("1.5k") == 1500 and parse("2 KiB") == 2048
    for bad in ("", "abc", "-5MB", "10 parsecs", "12", "0", "nan", "1e999", "inf kB"):
        _refused(parse, bad)


def test_whole_numbers_and_numbers():
    assert integer(0)("0") == 0 and integer(1)(" 7 ") == 7
    assert "whole number >= 1" in _refused(integer(1), "0")
    assert "<= 3600000" in _refused(integer(1, 3_600_000), "3600001")
    for bad in ("x", "1.5", "", "1e3"):
        _refused(integer(0), bad)
    assert integers(1)("100,9,50,9") == [9, 50, 100]
    for bad in ("", "9,,50", "0", "x"):
        _refused(integers(1), bad)
    assert number(0, strict=True)("0.25") == 0.25 and number(0, maximum=1)("1") == 1.0
    for bad in ("nan", "inf", "-inf", "0", "-1", "1e999", "x"):
        _refused(number(0, strict=True), bad)
    _refused(number(0, maximum=1), "1.5")


def test_robot_ids():
    parse = robot_ids()
    assert parse("3") == RobotIds("3", (3,))
    assert parse("0-4").ids == (0, 1, 2, 3, 4)
    assert parse("0,2,5-7").ids == (0, 2, 5, 6, 7) and str(parse("0,2,5-7")) == "0,2,5-7"
    assert parse(" 3 , 1").ids == (1, 3)
    for bad in ("", "x", "03", "0-04", "٣", "²", "+3", "-1", "3,", "1 - 2", "all", "1-99999999999999999999"):
        _refused(parse, bad)
    assert "runs backwards" in _refused(parse, "2-0")
    assert "beyond" in _refused(parse, "0-2000000")  # refused before it is expanded
    assert robot_ids(allow_all=True)("all") == RobotIds("all", None)


def test_start_after():
    assert start_after("5") == ("robots", 5)
    assert start_after("30s") == ("seconds", 30.0) and start_after("2m") == ("seconds", 120.0)
    assert start_after("0s") == ("seconds", 0.0)
    for bad in ("0", "soon", "5.5", "1e3", "inf s", "-1s", "nan s"):
        assert "expected a number of robots" in _refused(start_after, bad)


def _parse(*argv: str) -> argparse.Namespace:
    return cli.build_parser().parse_args(list(argv))


def test_every_verb_takes_the_same_duration_grammar():
    """`record --split-duration 2m` was accepted and `chaos --at 2m` refused: now both are 120 s."""
    assert _parse("chaos", "--at", "2m", "--kill", "3").at == 120.0
    assert _parse("chaos", "--at", "2min", "--for", "1h", "--freeze", "3").duration == 3600.0
    assert _parse("record", "-o", "x.mcap", "--split-duration", "2m").split_duration == 120.0
    assert _parse("monitor", "--duration", "2m").duration == 120.0
    assert _parse("run", "x.toml", "--duration", "1.5m").duration == 90.0
    assert _parse("replay", "x.mcap", "--start", "500ms").start == 0.5
    assert _parse("robot", "--id", "0", "--connect-timeout", "2s").connect_timeout == 2.0
    assert _parse("world", "x.toml", "--start-after", "1m").start_after == [("seconds", 60.0)]


@pytest.mark.parametrize("argv", [
    ["replay", "x.mcap", "--start", "nan"],
    ["replay", "x.mcap", "--end", "inf"],
    ["replay", "x.mcap", "--wait-subscribers", "-1"],
    ["chaos", "--drop", "nan", "--kill", "3"],
    ["chaos", "--noise", "inf", "--kill", "3"],
    ["chaos", "--kill", "03"],
    ["relay", "--robots", "0-04"],
])
def test_values_refused_by_argparse(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        _parse(*argv)
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "error: argument" in lines[0], lines


@pytest.fixture
def a_file(tmp_path: Path) -> Path:
    f = tmp_path / "file"
    f.write_text("not a directory\n")
    return f


def test_output_paths_that_can_be_written(tmp_path, a_file):
    for parse in (output_file, output_dir):
        assert parse(str(tmp_path / "new")) == str(tmp_path / "new")
        assert parse(str(tmp_path / "a" / "b" / "new")) == str(tmp_path / "a" / "b" / "new")  # made by the writer
    assert output_file(str(a_file)) == str(a_file)  # replaced
    assert output_dir(str(tmp_path)) == str(tmp_path)
    assert output_file("relative.json") == "relative.json" and output_dir("runs") == "runs"
    assert not (tmp_path / "a").exists() and not (tmp_path / "new").exists()  # checking makes nothing


@pytest.mark.parametrize("parse", [output_file, output_dir])
def test_output_paths_under_a_regular_file(parse, a_file):
    assert f"{a_file} is not a directory" in _refused(parse, str(a_file / "sub.mcap"))
    assert f"{a_file} is not a directory" in _refused(parse, str(a_file / "deeper" / "sub.mcap"))


def test_output_paths_of_the_wrong_kind(tmp_path, a_file):
    assert "it is a directory" in _refused(output_file, str(tmp_path))
    assert "it is a file, not a directory" in _refused(output_dir, str(a_file))
    for parse in (output_file, output_dir):
        assert "expected the path" in _refused(parse, "")
        assert "expected the path" in _refused(parse, "a\0b")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes whatever the permission bits say")
def test_output_paths_without_permission(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    try:
        assert "no permission to write in" in _refused(output_file, str(locked / "x.mcap"))
        assert "no permission to write in" in _refused(output_dir, str(locked / "out"))
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("argv", [
    ["record", "-o", "{f}/sub.mcap"],
    ["record", "--output", "{d}"],
    ["run", "x.toml", "--out", "{f}"],
    ["run", "x.toml", "--summary-json", "{f}/s.json"],
    ["run", "x.toml", "--timing-json", "{f}/t.json"],
    ["world", "x.toml", "--summary-json", "{f}/s.json"],
    ["world", "x.toml", "--timing-json", "{d}"],
    ["replay", "x.mcap", "--stats-json", "{f}/x.json"],
    ["robots", "--ids", "0", "--log-dir", "{f}/logs"],
    ["plot", "x.mcap", "--out", "{f}"],
    ["recover", "x.mcap", "-o", "{f}/fixed.mcap"],
    ["secure", "init", "{f}/sec", "--robots", "2"],
    ["bench", "--json", "{f}/b.json"],
    ["bench", "--out", "{f}/bench"],
])
def test_every_output_path_is_checked_when_parsed(argv, tmp_path, a_file, capsys):
    with pytest.raises(SystemExit) as exc:
        _parse(*(a.format(f=a_file, d=tmp_path) for a in argv))
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "error: argument" in lines[0] and "cannot write" in lines[0], lines


def test_default_output_paths_are_checked_too(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").write_text("a file where run's default output directory goes\n")
    with pytest.raises(SystemExit):
        _parse("run", "x.toml")
    assert "argument --out: cannot write 'runs': it is a file" in capsys.readouterr().err
