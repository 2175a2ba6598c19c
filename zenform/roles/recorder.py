"""The recorder role (`zenform record`): write every message of the swarm to an MCAP file until a
signal stops it or writing fails; the file is complete before the session closes."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

from protocol.errors import ZenformError

from ..args import output_file
from ..logs.record_args import add_record_arguments
from .common import ZenohOptions, add_zenoh_arguments, close_bus, open_bus, zenoh_options

VERB = "record"


@dataclass(frozen=True)
class RecorderConfig:
    """One recorder: where it writes, which keys, how it splits, and the Foxglove channels."""

    output: str  # the MCAP file (split: <stem>_0.mcap, <stem>_1.mcap, ... beside it)
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    keep_existing: bool = False  # a file there already: record to <stem>.restart-K.mcap instead
    topics: tuple[str, ...] = ()  # Zenoh key expressions to record (none: every key of the swarm)
    exclude: tuple[str, ...] = ()  # ... and not these
    sensing: bool = True
    scene: str = "auto"  # Foxglove's channels: auto, protobuf, json or none
    split_size: int | None = None  # bytes
    split_duration_s: float | None = None

    def split(self) -> bool:
        """Is the recording split into several files?"""
        return bool(self.split_size or self.split_duration_s)


def add_arguments(c: argparse.ArgumentParser) -> None:
    """The flags of `zenform record` (its Zenoh options included)."""
    c.add_argument("--output", "-o", required=True, type=output_file, metavar="FILE",
                   help="the MCAP file (with splitting, <stem>_0.mcap, <stem>_1.mcap, ... beside it)")
    c.add_argument("--keep-existing", action="store_true",
                   help="if FILE holds a recording already (a recorder restarted by its supervisor), record "
                        "to FILE's stem.restart-K.mcap beside it instead of overwriting it")
    add_record_arguments(c)
    add_zenoh_arguments(c)


def config_from(args: argparse.Namespace) -> RecorderConfig:
    """The config the flags of `add_arguments` gave."""
    return RecorderConfig(output=args.output, zenoh=zenoh_options(args), keep_existing=args.keep_existing,
                          topics=tuple(args.topics or ()), exclude=tuple(args.exclude or ()),
                          sensing=not args.skip_sensing, scene=args.scene, split_size=args.split_size,
                          split_duration_s=args.split_duration)


def main(config: RecorderConfig) -> int:
    """Record until a signal: exit code 0, or a ZenformError if writing failed."""
    from protocol.process import stop_on_signals

    from ..logs.record_args import TopicFilter
    from ..logs.recorder import Recorder, bound_heap

    stop = stop_on_signals()
    bound_heap()  # before the session's threads start
    keys, bus = open_bus(config.zenoh, VERB)
    output: str | Path = config.output
    if config.keep_existing:
        from ..logs.recorder import free_path

        output = free_path(config.output, split=config.split())
        if output != Path(config.output):
            print(f"zenform record: {config.output} holds a recording already: recording to {output}",
                  file=sys.stderr, flush=True)
    select = TopicFilter(config.topics, config.exclude) if config.topics or config.exclude else None
    recorder = Recorder(bus, keys, output, split_size=config.split_size, split_duration_s=config.split_duration_s,
                        sensing=config.sensing, scene=config.scene != "none", scene_format=config.scene,
                        select=select)
    try:
        while not stop.is_set() and recorder.error is None:
            stop.wait(0.2)
    finally:
        bus.barrier()  # what the router already had for this recorder (robots' exits) arrives first
        bus.stop_receiving()  # no more callbacks: everything received is now in the queue
        counts = recorder.close()  # the file is complete before Zenoh is asked to close
        from protocol.bus import linger_after

        close_bus(bus, linger_after(recorder.last_put_s))  # its own events are all it puts
    if recorder.error is not None:
        raise ZenformError(f"recording to {output} failed: {recorder.error}")
    print(f"recorded {sum(counts.values())} messages on {len(counts)} channels to {recorder.describe_output()}",
          file=sys.stderr)
    return 0
