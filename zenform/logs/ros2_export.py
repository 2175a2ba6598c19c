"""`zenform export LOG --ros2 DIR`: a log as a rosbag2 that ROS 2 tools read.

DIR becomes a rosbag2 directory (format version 9: `metadata.yaml` and one MCAP storage
file, CDR messages of standard types with their RIHS01 hashes), written by rosbags. The
topics and their conventions are `zenform.ros2.mapping`'s. Each message's bag time is the
log time of the zenform message it comes from (when the recorder received it); header
stamps are the simulated time (or, `--stamp log`, the log time too).

A split set, a recorder restarted mid-run or a resumed world's files are read as one run
(`zenform.logs.multi`). The commands written on cmd_vel are those the world applied, as
`zenform resim` finds them (its `commands_applied` events, or, in an older log, by inference).
A bag that cannot be finished is removed, so a failed export leaves nothing half-written.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol import EventKind
from protocol.errors import BadInput

from .multi import iter_messages, load_runs
from .resim import inferred_commands, logged_commands


@dataclass
class Exported:
    """What an export wrote: messages per topic, and the zenform messages it could not decode."""

    path: Path
    counts: Counter = field(default_factory=Counter)
    skipped: int = 0


def check_output(out: Path) -> None:
    """Refuse, in one line, an output that exists and is not an empty directory."""
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise BadInput(f"--ros2 {out}: exists and is not a directory")
        if any(out.iterdir()):
            raise BadInput(f"--ros2 {out}: directory is not empty (a bag is written into a new or empty one)")
    elif not out.parent.is_dir():
        raise BadInput(f"--ros2 {out}: no such directory {out.parent}")


def qos_profiles(transient_local: bool):
    """The QoS the bag says each topic was offered with: reliable, keep last 10 (the formation:
    transient local, depth 1, as the live bridge offers it)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    infinite = QosTime(sec=2147483647, nsec=4294967295)  # how rosbag2 writes an infinite duration
    return [Qos(history=QosHistory.KEEP_LAST, depth=1 if transient_local else 10,
                reliability=QosReliability.RELIABLE,
                durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
                deadline=infinite, lifespan=infinite, liveliness=QosLiveliness.AUTOMATIC,
                liveliness_lease_duration=infinite, avoid_ros_namespace_conventions=False)]


def export_ros2(logs: list[str], out: Path, *, prefix: str = "/zenform", stamp: str = "sim",
                quiet: bool = True) -> Exported:
    """Write the run `logs` names as a rosbag2 directory at `out` (see the module doc)."""
    from .. import ros2

    ros2.require()
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin

    from ..ros2.mapping import FORMATION, Converter, Topics, serialize, typestore

    check_output(out)
    run = load_runs(logs, states=False, cmds=True, progress="export: reading", quiet=quiet)
    applied = logged_commands(run) if run.events_of(EventKind.COMMANDS_APPLIED) else inferred_commands(run)
    converter = Converter(Topics(prefix), applied=applied, stamp=stamp)
    result = Exported(out)
    if out.is_dir():
        out.rmdir()  # empty (checked): rosbags writes only a directory it creates
    store = typestore()
    try:
        with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            writer.set_custom_data("zenform.swarm", str(run.swarm))
            writer.set_custom_data("zenform.source", " + ".join(str(f.path) for f in run.files) or str(run.path))
            writer.set_custom_data("zenform.stamp", stamp)
            connections: dict[str, Any] = {}
            for msg in iter_messages(logs):
                for o in converter.add(msg.topic, msg.data, msg.log_time_ns):
                    conn = connections.get(o.topic)
                    if conn is None:
                        conn = connections[o.topic] = writer.add_connection(
                            o.topic, o.msgtype, typestore=store, offered_qos_profiles=qos_profiles(o.msgtype == FORMATION))
                    writer.write(conn, o.log_time_ns, serialize(o.msg, o.msgtype))
                    result.counts[o.topic] += 1
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    result.skipped = converter.skipped
    return result


def cmd_export(args: argparse.Namespace) -> int:
    """`zenform export LOG --ros2 DIR`: print what was written, one line."""
    res = export_ros2(args.log, Path(args.ros2), prefix=args.prefix, stamp=args.stamp, quiet=args.quiet)
    total = sum(res.counts.values())
    robots = sum(1 for t in res.counts if t.endswith("/odom"))
    skipped = f"; {res.skipped} undecodable messages left out" if res.skipped else ""
    print(f"{res.path}: rosbag2 (MCAP, CDR) with {total} messages on {len(res.counts)} topics, "
          f"{res.counts.get(args.prefix + '/robots', 0)} ticks of {robots} robots{skipped}")
    sys.stdout.flush()
    return 0
