"""A log given as a split recording's name, a directory or several files is one run; a hole in a
split set is refused naming the part; topic filters are Zenoh key expressions; progress bars
draw only on a terminal."""

from __future__ import annotations

import argparse
import io
import shutil
from collections import Counter

import pytest

from zenform.cli import main
from zenform.logs.multi import iter_messages, load_runs, resolve_logs
from zenform.logs.reader import LogError, read_messages
from zenform.logs.record_args import TopicFilter, key_expression
from zenform.logs.recorder import split_files
from zenform.logs.recover import recover
from zenform.progress import Bar, wanted

from .test_multi import run_messages, write


@pytest.fixture
def split(tmp_path):
    """A synthetic run recorded split into several parts: (stem, parts, the messages)."""
    full = run_messages(ticks=300)
    stem = tmp_path / "rec" / "run.mcap"
    stem.parent.mkdir()
    write(stem, full, split_size=20_000)
    parts = split_files(stem)
    assert len(parts) >= 3 and not stem.exists()  # the recorder never writes the stem itself
    return stem, parts, full


def test_a_stem_a_directory_and_the_parts_are_one_run(split):
    stem, parts, full = split
    assert resolve_logs([stem]) == parts
    assert resolve_logs([stem.parent]) == parts
    whole = Counter(t for t, _p, _l in full)
    for given in ([stem], [stem.parent], list(reversed(parts))):
        run = load_runs(given)
        assert run.counts == whole and len(run.states) == 301
        assert [f.path for f in run.files] == parts
    assert sum(1 for _ in iter_messages([stem])) == len(full)


def test_each_part_reads_alone(split, capsys):
    _stem, parts, _full = split
    for part in parts:
        run = load_runs([part])
        assert run.states and len(run.files) == 1
    assert main(["info", str(parts[1])]) == 0
    assert "run_1.mcap" in capsys.readouterr().out


def test_a_missing_middle_part_is_refused_naming_it(split, tmp_path, capsys):
    stem, parts, _full = split
    holed = tmp_path / "holed"
    holed.mkdir()
    for i, part in enumerate(parts):
        if i != 1:
            shutil.copy(part, holed / part.name)
    with pytest.raises(LogError) as err:
        resolve_logs([holed / "run.mcap"])
    assert str(err.value).startswith(f"{holed / 'run_1.mcap'}: missing: part 1 of the split recording")
    with pytest.raises(LogError) as err:  # the parts given by name, or the directory: the same hole
        load_runs([holed / parts[0].name, holed / parts[2].name])
    assert str(err.value).startswith(f"{holed / 'run_1.mcap'}: missing: part 1")
    with pytest.raises(LogError) as err:
        load_runs([holed])
    assert "run_1.mcap: missing: part 1" in str(err.value)
    for verb in (["info"], ["resim"], ["plot"], ["recover", "-o", str(tmp_path / "x.mcap")]):
        assert main([*verb, str(holed / "run.mcap")]) == 2
        err_text = capsys.readouterr().err
        assert len(err_text.strip().splitlines()) == 1 and "run_1.mcap: missing: part 1" in err_text, verb
    assert resolve_logs([holed / parts[0].name]) == [holed / parts[0].name]  # one part alone still reads


def test_recover_of_a_split_set_is_one_whole_file(split, tmp_path):
    stem, _parts, full = split
    out = tmp_path / "whole.mcap"
    result = recover(stem, out)
    assert result["files"] >= 3 and result["messages"] == len(full) and not result["truncated"]
    assert [m.data for m in read_messages(out)] == [p for _t, p, _l in full]
    one = load_runs([out])
    assert one.counts == Counter(t for t, _p, _l in full) and len(one.states) == 301


def test_topic_filters_are_zenoh_key_expressions():
    states = "zenform/m/world/state"
    cmd = "zenform/m/robot/3/cmd"
    assert TopicFilter(["zenform/*/world/state"])(states)
    assert not TopicFilter(["*/world/state"])(states)  # one chunk, not fnmatch's any-characters
    assert TopicFilter(["**/world/state"])(states)
    assert TopicFilter(["**/cmd"])(cmd) and not TopicFilter(["**/cmd"])(states)
    assert TopicFilter(["zenform/m/robot/3$*/cmd"])(cmd) and not TopicFilter(["zenform/m/robot/4$*/cmd"])(cmd)
    everything_but_cmds = TopicFilter(None, ["**/cmd"])
    assert everything_but_cmds(states) and not everything_but_cmds(cmd)
    assert not TopicFilter()("/foxglove/scene")  # a viewing channel is no Zenoh key
    for bad in ("a//b", "a*b", "/lead", "trail/", "a?b", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            key_expression(bad)


@pytest.mark.parametrize("argv", [["record", "-o", "x.mcap", "--topics", "zenform/a*b"],
                                  ["record", "-o", "x.mcap", "--exclude", "a//b"],
                                  ["replay", "x.mcap", "--topics", "**/state?"]])
def test_a_bad_key_expression_is_refused_in_one_line(argv, capsys):
    with pytest.raises(SystemExit) as code:
        main(argv)
    assert code.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "is not a Zenoh key expression" in err, err


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_bar_draws_only_on_a_terminal_and_not_when_quiet():
    assert not wanted(stream=io.StringIO()) and wanted(stream=_Tty()) and not wanted(True, _Tty())
    for stream, quiet, drawn in ((io.StringIO(), False, False), (_Tty(), True, False), (_Tty(), False, True)):
        with Bar("work", 1000, stream=stream, quiet=quiet) as b:
            for _ in b.track(range(1000)):
                pass
        assert b.completed == 1000
        assert ("work" in stream.getvalue()) is drawn and ("1000/1000" in stream.getvalue()) is drawn
