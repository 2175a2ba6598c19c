"""Every number the `zenform` command line takes, parsed one way: durations, sizes, whole
numbers, plain numbers and robot id sets, as argparse types.

Each factory here returns a function of one string that gives the value or raises
`argparse.ArgumentTypeError` with a one-line message (argparse puts the option in front).
The grammars, the same for every flag:

- number: what Python's `float()` reads (`2`, `0.5`, `1e3`), finite: `nan` and `inf` are
  refused; a minimum (inclusive, or exclusive with `strict=True`) and an optional maximum.
- whole number: what `int()` reads (`5`, `+5`, ` 5 `), with a minimum and optional maximum.
- duration: a number and an optional unit, any case, a space allowed between: `ms`,
  `s`/`sec`, `m`/`min`, `h`; no unit is seconds (`30`, `30s`, `500ms`, `2m`, `2min`, `1h`).
- size: a number and an optional unit, any case: `B`, `k`/`kB`, `M`/`MB`, `G`/`GB` (powers
  of 1000), `Ki`/`KiB`, `Mi`/`MiB`, `Gi`/`GiB` (powers of 1024); no unit is bytes.
- robot ids: ids and `low-high` ranges separated by commas (`3`, `0-4`, `0,2,5-7`), each id
  a canonical ASCII decimal (`3`, never `03`, `٣` or `+3`) below `MAX_ROBOT_ID`; `all` where
  the flag allows it.
- output paths (`output_file`, `output_dir`): every file or directory a verb writes is checked
  when the command line is parsed, before anything connects or starts, so that a run is never
  lost at its end to a path it could not write. Missing directories on the way are fine (the
  writers create them) as long as the nearest one that exists is a directory this process may
  write in.

`OneLineParser` is the parser every verb (and a forked robot's own) is built with: a wrong
argument is one line, `zenform VERB: error: ...`, and exit code 2.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import re
import stat
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

T = TypeVar("T")

MAX_ROBOT_ID = (1 << 20) - 1  # a range is checked against this before it is expanded

_DURATION_UNITS = {"": 1.0, "s": 1.0, "sec": 1.0, "ms": 1e-3, "m": 60.0, "min": 60.0, "h": 3600.0}
_SIZE_UNITS = {"": 1, "b": 1, "k": 1000, "kb": 1000, "m": 1000**2, "mb": 1000**2, "g": 1000**3, "gb": 1000**3,
               "ki": 1024, "kib": 1024, "mi": 1024**2, "mib": 1024**2, "gi": 1024**3, "gib": 1024**3}
_WITH_UNIT = re.compile(r"\s*(.*?)\s*([A-Za-z]*)\s*", re.DOTALL)
_ID = re.compile(r"0|[1-9][0-9]{0,17}")
_DURATION_EXAMPLES = "30, 30s, 500ms, 2m or 1h"


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a wrong argument in one line instead of usage + line (exit code 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        """Exit 2 with `prog: error: MESSAGE` on one line (no usage)."""
        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")


def one_line(text: str) -> str:
    """An argument may hold a newline (a quoted one in the shell): an error stays one line."""
    return text.replace("\r", "\\r").replace("\n", "\\n")


def _show(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _bound(minimum: float, strict: bool, maximum: float | None, unit: str = "") -> str:
    if maximum is None:
        return f"{'>' if strict else '>='} {_show(minimum)}{unit}"
    return f"{'>' if strict else '>='} {_show(minimum)} and <= {_show(maximum)}{unit}"


def _in_range(value: float, minimum: float, strict: bool, maximum: float | None) -> bool:
    return (value > minimum if strict else value >= minimum) and (maximum is None or value <= maximum)


def _float(text: str) -> float | None:
    """float(text) if it is a finite number, else None."""
    try:
        value = float(text)
    except (ValueError, OverflowError):
        return None
    return value if math.isfinite(value) else None


def _typed(name: str, parse: Callable[[str], T]) -> Callable[[str], T]:
    parse.__name__ = name  # argparse names the type in the (unlikely) errors it words itself
    return parse


def number(minimum: float = 0.0, *, strict: bool = False, maximum: float | None = None) -> Callable[[str], float]:
    """A finite number >= minimum (> with strict), <= maximum if given."""
    def parse(text: str) -> float:
        value = _float(text)
        if value is None:
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if not _in_range(value, minimum, strict, maximum):
            raise argparse.ArgumentTypeError(f"expected a number {_bound(minimum, strict, maximum)}, got {text!r}")
        return value
    return _typed("number", parse)


def integer(minimum: int = 0, maximum: int | None = None) -> Callable[[str], int]:
    """A whole number >= minimum, <= maximum if given."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if not _in_range(value, minimum, False, maximum):
            raise argparse.ArgumentTypeError(f"expected a whole number {_bound(minimum, False, maximum)}, "
                                             f"got {text!r}")
        return value
    return _typed("integer", parse)


def integers(minimum: int = 0) -> Callable[[str], list[int]]:
    """Whole numbers >= minimum separated by commas (`9,50,100`): sorted, each once."""
    one = integer(minimum)

    def parse(text: str) -> list[int]:
        try:
            return sorted({one(part) for part in text.split(",")})
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"expected whole numbers >= {minimum} separated by commas "
                                             f"(e.g. 9,50,100), got {text!r}") from None
    return _typed("integers", parse)


def _split_unit(text: str) -> tuple[float | None, str]:
    """(the finite number in front or None, the unit after it, lower case)."""
    m = _WITH_UNIT.fullmatch(text)
    assert m is not None  # the pattern matches any text
    return _float(m.group(1)) if m.group(1) else None, m.group(2).lower()


def duration(minimum: float = 0.0, *, strict: bool = False) -> Callable[[str], float]:
    """A duration in seconds >= minimum (> with strict): `30`, `30s`, `500ms`, `2m`, `2min`, `1h`."""
    def parse(text: str) -> float:
        value, unit = _split_unit(text)
        if value is None or unit not in _DURATION_UNITS:
            raise argparse.ArgumentTypeError(f"expected a duration such as {_DURATION_EXAMPLES}, got {text!r}")
        seconds = value * _DURATION_UNITS[unit]
        if not _in_range(seconds, minimum, strict, None):
            raise argparse.ArgumentTypeError(f"expected a duration {_bound(minimum, strict, None, ' s')}, "
                                             f"got {text!r}")
        return seconds
    return _typed("duration", parse)


def size(minimum: int = 0) -> Callable[[str], int]:
    """A size in bytes >= minimum: `200000`, `200kB`, `50MB`, `1.5GiB`."""
    def parse(text: str) -> int:
        value, unit = _split_unit(text)
        if value is None or unit not in _SIZE_UNITS:
            raise argparse.ArgumentTypeError(f"expected a size such as 200000, 200kB, 50MB or 1GiB, got {text!r}")
        n = value * _SIZE_UNITS[unit]
        if not (math.isfinite(n) and n >= minimum):
            raise argparse.ArgumentTypeError(f"expected a size of at least {minimum} bytes, got {text!r}")
        return int(n)
    return _typed("size", parse)


def start_after(text: str) -> tuple[str, float]:
    """`5` -> ("robots", 5) (a whole number >= 1); `30s`, `2m` -> ("seconds", 30.0) (a duration with its unit)."""
    value, unit = _split_unit(text)
    if value is not None and unit:
        try:
            return "seconds", duration(0.0)(text)
        except argparse.ArgumentTypeError:
            pass
    elif value is not None:
        try:
            return "robots", integer(1)(text)
        except argparse.ArgumentTypeError:
            pass
    raise argparse.ArgumentTypeError(f"expected a number of robots (e.g. 5) or a duration (e.g. 30s), got {text!r}")


@dataclass(frozen=True)
class RobotIds:
    """Robot ids from the command line: the text as given (what is shown and passed on) and the
    ids it names, sorted (None for `all`)."""

    text: str
    ids: tuple[int, ...] | None

    def __str__(self) -> str:
        return self.text


def robot_ids(*, allow_all: bool = False) -> Callable[[str], RobotIds]:
    """`3`, `0-4`, `0,2,5-7` (and `all` with allow_all) -> RobotIds."""
    examples = "3, 0-4 or 0,2,5-7" + (" or all" if allow_all else "")

    def parse(text: str) -> RobotIds:
        if allow_all and text.strip() == "all":
            return RobotIds(text, None)
        ids: set[int] = set()
        for part in text.split(","):
            lo, dash, hi = part.strip().partition("-")
            if not _ID.fullmatch(lo) or (dash and not _ID.fullmatch(hi)):
                raise argparse.ArgumentTypeError(f"expected robot ids such as {examples}, got {text!r}")
            a, b = int(lo), int(hi) if dash else int(lo)
            if b < a:
                where = f" in {text!r}" if part.strip() != text.strip() else ""
                raise argparse.ArgumentTypeError(f"range {part.strip()!r} runs backwards{where}")
            if b > MAX_ROBOT_ID:
                raise argparse.ArgumentTypeError(f"robot id {b} is beyond the largest, {MAX_ROBOT_ID}, in {text!r}")
            ids.update(range(a, b + 1))
        return RobotIds(text, tuple(sorted(ids)))
    return _typed("robot_ids", parse)



def _writable_dir(d: str) -> str | None:
    """Why this process may not create files in directory `d`, or None."""
    if os.access(d, os.W_OK | os.X_OK):  # the kernel's answer for us: a read-only mount even for root
        return None
    try:
        read_only = bool(os.statvfs(d).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    return f"{d} is on a read-only file system" if read_only else f"no permission to write in {d}"


def _nearest_dir(path: str) -> str | None:
    """Why `path` cannot be created, or None: its nearest existing ancestor must be a directory
    this process may write in (the directories between are made by the writer)."""
    parent = os.path.dirname(os.path.abspath(path))
    while True:
        try:
            st = os.stat(parent)
        except OSError as exc:
            if exc.errno not in (errno.ENOENT, errno.ENOTDIR):  # ENOTDIR: a file further up, found next
                return f"{parent}: {os.strerror(exc.errno or errno.EIO)}"
            parent = os.path.dirname(parent)  # the root always exists: this ends
            continue
        if not stat.S_ISDIR(st.st_mode):
            return f"{parent} is not a directory"
        return _writable_dir(parent)


def _check_output(text: str, want_dir: bool) -> str:
    what = "directory" if want_dir else "file"
    if not text.strip() or "\0" in text:
        raise argparse.ArgumentTypeError(f"expected the path of a {what} to write, got {text!r}")
    try:
        st: os.stat_result | None = os.stat(text)
    except FileNotFoundError:
        st = None
    except OSError as exc:  # ENOTDIR (a file on the way), ELOOP, ENAMETOOLONG, EACCES
        st = None
        if exc.errno != errno.ENOTDIR:
            raise argparse.ArgumentTypeError(f"cannot write {text!r}: {os.strerror(exc.errno or errno.EIO)}") from None
    if st is None:
        why = _nearest_dir(text)
    elif want_dir:
        why = _writable_dir(text) if stat.S_ISDIR(st.st_mode) else "it is a file, not a directory"
    elif stat.S_ISDIR(st.st_mode):
        why = "it is a directory"
    else:  # replaced in place, or beside it (a split, a recovered file's temporary): both need its directory
        why = _writable_dir(os.path.dirname(os.path.abspath(text))) or (
            None if os.access(text, os.W_OK) else f"no permission to write {text}")
    if why:
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: {why}")
    return text


def output_file(text: str) -> str:
    """The path of a file a verb will write (made, or replaced), checked now: not a directory,
    and in a directory that exists or can be made, writable by this process. Returned as given."""
    return _check_output(text, want_dir=False)


def output_dir(text: str) -> str:
    """The path of a directory a verb will write in (made if missing), checked now: not a file,
    and writable, or creatable, by this process. Returned as given."""
    return _check_output(text, want_dir=True)


_HOST = re.compile(r"[A-Za-z0-9_-]{1,64}")


def this_host() -> str:
    """This machine's host name as a key chunk (what `--host` and relay names default to): each
    character other than a letter, digit, '_' or '-' becomes '-', cut at 64; "host" if empty."""
    import socket

    name = re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname())[:64]
    return name or "host"


def host_name(text: str) -> str:
    """A host or relay name that becomes one key chunk: 1-64 letters, digits, '_' or '-'."""
    if not _HOST.fullmatch(text):
        raise argparse.ArgumentTypeError(f"expected 1-64 letters, digits, '_' or '-', got {text!r}")
    return text
