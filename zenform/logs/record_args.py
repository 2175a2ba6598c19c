"""`zenform record`'s options, apart from the recorder: every zenform process builds the CLI's
parser (a robot too), and none but `zenform record` should import the recorder for it."""

from __future__ import annotations

import argparse
import math
import re

MIN_SPLIT_SIZE = 1000  # bytes: a smaller split limit would give a file per message

_SIZE_UNITS = {"": 1, "b": 1, "k": 1000, "kb": 1000, "m": 1000**2, "mb": 1000**2, "g": 1000**3, "gb": 1000**3,
               "ki": 1024, "kib": 1024, "mi": 1024**2, "mib": 1024**2, "gi": 1024**3, "gib": 1024**3}
_DURATION_UNITS = {"": 1.0, "s": 1.0, "sec": 1.0, "ms": 1e-3, "m": 60.0, "min": 60.0, "h": 3600.0}
_NUMBER_RE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)(?:e([+-]?\d+))?\s*([A-Za-z]*)\s*$")


def parse_size(text: str) -> int:
    """`200000`, `200kB`, `50MB`, `1.5GiB` -> bytes (k/M/G = 1000^n, Ki/Mi/Gi = 1024^n)."""
    m = _NUMBER_RE.match(text)
    unit = m.group(3).lower() if m else ""
    if not m or unit not in _SIZE_UNITS:
        raise argparse.ArgumentTypeError(f"expected a size such as 200000, 200kB, 50MB or 1GiB, got {text!r}")
    value = float(m.group(1) + (f"e{m.group(2)}" if m.group(2) else "")) * _SIZE_UNITS[unit]
    if not math.isfinite(value) or value < MIN_SPLIT_SIZE:
        raise argparse.ArgumentTypeError(f"expected a size of at least {MIN_SPLIT_SIZE} bytes, got {text!r}")
    return int(value)


def parse_duration(text: str) -> float:
    """`30`, `30s`, `500ms`, `2min`, `1h` -> seconds (> 0)."""
    m = _NUMBER_RE.match(text)
    unit = m.group(3).lower() if m else ""
    if not m or unit not in _DURATION_UNITS:
        raise argparse.ArgumentTypeError(f"expected a duration such as 30, 30s, 500ms or 2min, got {text!r}")
    value = float(m.group(1) + (f"e{m.group(2)}" if m.group(2) else "")) * _DURATION_UNITS[unit]
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a duration > 0, got {text!r}")
    return value


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    """`--split-size` and `--split-duration` for `zenform record` (values land in args.split_size,
    args.split_duration; pass them with `record_options(args)`)."""
    parser.add_argument("--skip-sensing", action="store_true",
                        help="do not record the robots' sensing (with sensing relays, it would cross to this "
                             "host only for the recorder; resim and info need only states and commands)")
    g = parser.add_argument_group("splitting (files <stem>_0.mcap, <stem>_1.mcap, ...)")
    g.add_argument("--split-size", type=parse_size, metavar="BYTES",
                   help="start the next file once this one passes BYTES (e.g. 50MB, 200kB, 1GiB)")
    g.add_argument("--split-duration", type=parse_duration, metavar="S",
                   help="start the next file once its first message is older than S (e.g. 30s, 500ms, 5min)")


def record_options(args: argparse.Namespace) -> dict:
    """The Recorder keyword arguments the options of `add_record_arguments` gave."""
    return {"split_size": getattr(args, "split_size", None), "split_duration_s": getattr(args, "split_duration", None),
            "sensing": not getattr(args, "skip_sensing", False)}
