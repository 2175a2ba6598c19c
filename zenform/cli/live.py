"""The verbs that watch a running swarm: `monitor` (a terminal view), `foxglove` (a Foxglove
WebSocket server fed from the bus) and `ros2` (the swarm as live ROS 2 topics)."""

from __future__ import annotations

import argparse
import sys

from ..args import duration, integer, number
from ..roles.common import add_zenoh_arguments, close_bus, open_bus, zenoh_options
from .common import need_foxglove


def register_live(sub) -> None:
    """`monitor` and `foxglove`."""
    m = sub.add_parser("monitor", help="a live terminal view of a running swarm")
    m.add_argument("--duration", type=duration(0, strict=True), metavar="S", help="stop after S seconds")
    m.add_argument("--interval", type=duration(0, strict=True), default=0.2, metavar="S", help="refresh period (default 0.2)")
    m.add_argument("--plain", action="store_true", help="print snapshots instead of redrawing the terminal")
    add_zenoh_arguments(m)
    m.set_defaults(func=cmd_monitor)

    fx = sub.add_parser("foxglove", help="watch a running swarm in Foxglove (a WebSocket server fed from the bus)")
    fx.add_argument("--port", type=integer(1, 65535), default=8765, metavar="PORT", help="default 8765")
    fx.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; 0.0.0.0 for all)")
    fx.add_argument("--rate", type=number(0, strict=True), default=20.0, metavar="HZ",
                    help="frames a second (default 20)")
    fx.add_argument("--duration", type=duration(0, strict=True), metavar="S", help="stop after S seconds")
    add_zenoh_arguments(fx)
    fx.set_defaults(func=cmd_foxglove)


def cmd_monitor(args: argparse.Namespace) -> int:
    """`zenform monitor`: a live terminal view of a running swarm, redrawn every `--interval` (or
    printed as snapshots with `--plain`)."""
    from protocol.process import stop_on_signals

    from ..monitor import SwarmView, run_monitor

    stop = stop_on_signals()
    keys, bus = open_bus(zenoh_options(args), args.verb)
    try:
        run_monitor(SwarmView(bus, keys), stop, duration_s=args.duration, interval_s=args.interval, plain=args.plain)
    finally:
        close_bus(bus)
    return 0



def cmd_foxglove(args: argparse.Namespace) -> int:
    """`zenform foxglove`: a Foxglove WebSocket server fed from the bus (the scene, plot channels,
    events), until a signal or `--duration`."""
    from protocol.process import stop_on_signals

    need_foxglove()
    from ..viz.live import FoxgloveServer, serve_bus

    server = FoxgloveServer(args.host, args.port)  # a port in use is refused before connecting
    stop = stop_on_signals()
    try:
        keys, bus = open_bus(zenoh_options(args), args.verb)
        print(f"zenform foxglove: serving swarm {keys.swarm} on ws://{args.host}:{server.port} "
              "(Foxglove: Open connection)", file=sys.stderr, flush=True)
        try:
            served = serve_bus(bus, keys, server, stop, rate_hz=args.rate, duration_s=args.duration)
        finally:
            close_bus(bus)
    finally:
        server.stop()
    print(f"served {served.scenes} scenes, {served.rows} plot rows, {served.events} events", file=sys.stderr)
    return 0



def register_ros2(sub) -> None:
    """`ros2`."""
    from .. import ros2

    rb = sub.add_parser("ros2", help="a running swarm as live ROS 2 topics, in rmw_zenoh's wire format")
    ros2.bridge_arguments(rb)
    add_zenoh_arguments(rb)
    rb.set_defaults(func=cmd_ros2)


def cmd_ros2(args: argparse.Namespace) -> int:
    """`zenform ros2`: a running swarm as live ROS 2 topics (zenform.ros2.bridge), until a signal."""
    from ..ros2.bridge import run

    return run(args, close_bus)

