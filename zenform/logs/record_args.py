"""`zenform record`'s options, apart from the recorder: every zenform process builds the CLI's
parser (a robot too), and none but `zenform record` should import the recorder for it."""

from __future__ import annotations

import argparse

from ..args import duration, size

MIN_SPLIT_SIZE = 1000  # bytes: a smaller split limit would give a file per message


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    """`--split-size` and `--split-duration` for `zenform record` (values land in args.split_size,
    args.split_duration; pass them with `record_options(args)`)."""
    parser.add_argument("--skip-sensing", action="store_true",
                        help="do not record the robots' sensing (with sensing relays, it would cross to this "
                             "host only for the recorder; resim and info need only states and commands)")
    parser.add_argument("--scene", choices=("auto", "protobuf", "json", "none"), default="auto",
                        help="Foxglove's channels: protobuf (the SDK's SceneUpdate, with the plot and event "
                             "channels of `zenform foxglove`; needs zenform[foxglove]), json (the scene alone, "
                             "no SDK needed), none; auto: protobuf if the SDK is installed (default)")
    g = parser.add_argument_group("splitting (files <stem>_0.mcap, <stem>_1.mcap, ...)")
    g.add_argument("--split-size", type=size(MIN_SPLIT_SIZE), metavar="BYTES",
                   help="start the next file once this one passes BYTES (e.g. 50MB, 200kB, 1GiB)")
    g.add_argument("--split-duration", type=duration(0, strict=True), metavar="S",
                   help="start the next file once its first message is older than S (e.g. 30s, 500ms, 5min)")


def record_options(args: argparse.Namespace) -> dict:
    """The Recorder keyword arguments the options of `add_record_arguments` gave."""
    return {"split_size": getattr(args, "split_size", None), "split_duration_s": getattr(args, "split_duration", None),
            "sensing": not getattr(args, "skip_sensing", False),
            "scene": getattr(args, "scene", "auto") != "none", "scene_format": getattr(args, "scene", "auto")}
