"""`zenform foxglove`: a running swarm in Foxglove, live, over the Foxglove WebSocket protocol.

A Foxglove WebSocket server (the official `foxglove-sdk`) fed from the bus, as an
observer: world states, goals, commands, events and liveliness (in secure mode with
the operator identity, as `zenform monitor`). Open Foxglove, "Open connection",
`ws://HOST:8765`. It serves, at `--rate` Hz (20 by default):

| topic | encoding | for |
|---|---|---|
| `/foxglove/scene` | protobuf `foxglove.SceneUpdate` | the 3D panel (see `zenform.viz.scene`) |
| `/zenform/errors` | json | Plot: `radial_error_max_m`, `spacing_error_rad[3]`, `min_pair_distance_m` |
| `/zenform/latency` | json | Plot: `cmd_age_ms[i]`, `cmd_age_max_ms` |
| `/zenform/events` | json | Table: every event, as it comes |

`zenform replay LOG --foxglove` serves a log the same way (`serve_log`).
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass

import foxglove
from foxglove.channels import SceneUpdateChannel
from foxglove.websocket import ServerListener

from protocol import Goal, Keys, ProtocolError, WorldState, decode_event
from protocol.bus import Bus, query_typed
from protocol.errors import BadInput

from .scene import (
    ERRORS_SCHEMA,
    ERRORS_TOPIC,
    EVENTS_SCHEMA,
    EVENTS_TOPIC,
    LATENCY_SCHEMA,
    LATENCY_TOPIC,
    SCENE_TOPIC,
    SwarmScene,
)


def check_port_free(host: str, port: int) -> None:
    """Refuse, in one line, a port something already listens on (before any connection is made)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise BadInput(f"--port {port}: cannot listen on {host}:{port} ({exc.strerror})") from None


@dataclass
class Served:
    """What a server sent, for the caller's last line."""

    scenes: int = 0
    rows: int = 0
    events: int = 0


class _Subscriptions(ServerListener):
    """The server's listener: which topics clients subscribe to (SDK threads: a set under a lock)."""

    def __init__(self) -> None:
        self.topics: set[str] = set()
        self.changed = threading.Condition()

    def on_subscribe(self, client, channel) -> None:
        with self.changed:
            self.topics.add(channel.topic)
            self.changed.notify_all()

    def on_unsubscribe(self, client, channel) -> None:
        pass  # a topic once watched stays counted: this is for waiting, not for routing


class FoxgloveServer:
    """The WebSocket server and its four channels, in a context of its own."""

    def __init__(self, host: str, port: int, name: str = "zenform") -> None:
        check_port_free(host, port)
        self.context = foxglove.Context()
        self.subscriptions = _Subscriptions()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context,
                                                server_listener=self.subscriptions)
        except Exception as exc:  # the SDK's own error on a port taken meanwhile
            raise BadInput(f"--port {port}: cannot start the Foxglove server ({exc})") from None
        self.scene = SceneUpdateChannel(SCENE_TOPIC, context=self.context)
        self.errors = foxglove.Channel(ERRORS_TOPIC, schema=ERRORS_SCHEMA, message_encoding="json",
                                       context=self.context)
        self.latency = foxglove.Channel(LATENCY_TOPIC, schema=LATENCY_SCHEMA, message_encoding="json",
                                        context=self.context)
        self.events = foxglove.Channel(EVENTS_TOPIC, schema=EVENTS_SCHEMA, message_encoding="json",
                                       context=self.context)
        self.served = Served()

    def wait_for_client(self, timeout_s: float, stop: threading.Event, settle_s: float = 0.5) -> bool:
        """Until a client subscribes (then `settle_s` more, for its other subscriptions), `timeout_s`
        or `stop`; True if one did. A log served at once would be over before a viewer looked."""
        deadline = time.monotonic() + timeout_s
        subs = self.subscriptions
        with subs.changed:
            while not subs.topics and not stop.is_set() and time.monotonic() < deadline:
                subs.changed.wait(0.1)
            seen = bool(subs.topics)
        if seen:
            stop.wait(settle_s)
        return seen

    @property
    def port(self) -> int:
        """The port it listens on."""
        return int(self.server.port)

    def publish(self, view: SwarmScene, log_time_ns: int | None = None) -> None:
        """One frame of `view`: its scene, errors and command ages, and the events since the last frame.
        `log_time_ns`: a log's time (served from a log: command ages on that clock too)."""
        now = time.time_ns() if log_time_ns is None else log_time_ns
        scene = view.scene(now)
        if scene is not None:
            self.scene.log(scene, log_time=now)
            self.served.scenes += 1
        latency = view.latency(None if log_time_ns is None else log_time_ns * 1e-9)
        for channel, row in ((self.errors, view.errors()), (self.latency, latency)):
            if row is not None:
                channel.log(row, log_time=now)
                self.served.rows += 1
        for row in view.take_events():
            self.events.log(row, log_time=now)
            self.served.events += 1

    def stop(self) -> None:
        """Stop serving (clients see the connection close)."""
        self.server.stop()


class BusFeed:
    """Feeds a `SwarmScene` from the bus, as an observer (no put, no token)."""

    def __init__(self, bus: Bus, keys: Keys, view: SwarmScene) -> None:
        self.bus, self.keys, self.view = bus, keys, view
        bus.subscribe_typed(keys.world_state, WorldState.decode, lambda _k, s: view.on_state(s), self._skip)
        bus.subscribe_typed(keys.all_goals, Goal.decode, self._on_goal, self._skip)
        bus.subscribe(keys.all_cmds, self._on_cmd)
        bus.subscribe_typed(keys.events, decode_event, lambda _k, e: view.on_event(e), self._skip)

    def _skip(self, _key: str, _err: ProtocolError) -> None:
        self.view.skipped += 1

    def _on_goal(self, key: str, goal: Goal) -> None:
        rk = self.keys.robot_of(key)
        if rk is not None:
            self.view.on_goal(rk[0], goal)

    def _on_cmd(self, key: str, _payload: bytes) -> None:
        rk = self.keys.robot_of(key)
        if rk is not None:
            self.view.on_cmd(rk[0])

    def fetch_goals(self) -> None:
        """Ask the world for every goal (the formation loop and the errors need them)."""
        for key, goal in query_typed(self.bus, self.keys.all_goals, 1.0, Goal.decode):
            self._on_goal(key, goal)


def serve_bus(bus: Bus, keys: Keys, server: FoxgloveServer, stop: threading.Event, *, rate_hz: float = 20.0,
              duration_s: float | None = None) -> Served:
    """Serve the swarm on `keys` until `stop` (or `duration_s`); what was sent."""
    view = SwarmScene(keys)
    feed = BusFeed(bus, keys, view)
    feed.fetch_goals()
    end = None if duration_s is None else time.monotonic() + duration_s
    last_ask = time.monotonic()
    while not stop.is_set() and (end is None or time.monotonic() < end):
        state = view.state
        if state is not None and len(view.goals) < len(state.alive) and time.monotonic() - last_ask > 2.0:
            feed.fetch_goals()  # started before the world: ask again until every goal is known
            last_ask = time.monotonic()
        server.publish(view)
        stop.wait(1.0 / rate_hz)
    return server.served


def serve_log(messages: Iterable[tuple[str, bytes, int]], keys: Keys, server: FoxgloveServer,
              stop: threading.Event, *, rate: float = 1.0, frame_hz: float = 20.0) -> Served:
    """Serve a recorded run: `messages` are (topic, payload, log_time_ns) in log order, paced at
    `rate` × the recorded speed (0: as fast as possible), one frame per 1/frame_hz of log time."""
    view = SwarmScene(keys)
    frame_ns = int(1e9 / frame_hz)
    t0_log, t0_wall, next_frame = 0, 0.0, None
    for topic, payload, log_ns in messages:
        if stop.is_set():
            break
        if next_frame is None:
            t0_log, t0_wall, next_frame = log_ns, time.monotonic(), log_ns
        _ingest(view, keys, topic, payload, log_ns * 1e-9)
        if log_ns >= next_frame:
            if rate > 0:
                due = t0_wall + (log_ns - t0_log) * 1e-9 / rate
                stop.wait(max(0.0, due - time.monotonic()))
            server.publish(view, log_ns)
            next_frame = log_ns + frame_ns
    if next_frame is not None:
        server.publish(view, next_frame)
    return server.served


def _ingest(view: SwarmScene, keys: Keys, topic: str, payload: bytes, at_s: float) -> None:
    try:
        if topic == keys.world_state:
            view.on_state(WorldState.decode(payload))
        elif topic == keys.events:
            view.on_event(decode_event(payload))
        else:
            rk = keys.robot_of(topic)
            if rk is None:
                return
            if rk[1] == "goal":
                view.on_goal(rk[0], Goal.decode(payload))
            elif rk[1] == "cmd":
                view.on_cmd(rk[0], at_s)
    except (ProtocolError, ValueError):
        view.skipped += 1
