"""What Foxglove shows of a swarm, built with Foxglove's own SDK types (`foxglove-sdk`).

`SwarmScene` takes in what an observer sees on the bus (world states, goals, events,
commands, liveliness) and, when asked, gives:

- `scene()`: a `foxglove.messages.SceneUpdate` for the 3D panel: each robot a sphere
  (blue alive, red lost, translucent grey off the plane) with its id and, for a robot
  model with a heading (a unicycle), an arrow of its colour along the heading, a short trail
  of where it went, the target (orange), and the goal formation as a green loop
  around the target (slot i at robot 0's bearing plus the gaps of the slots before it);
- `errors()`: a JSON row for the Plot panel: the largest radial and spacing errors,
  the closest pair, and each robot's radial and spacing error (`radial_error_m[3]`);
- `latency()`: each robot's command age (time since its last command) and the largest;
- `events`: the events seen since the last call, as JSON rows for the Table panel.

The JSON channels' schemas are here too (`ERRORS_SCHEMA`, ...), so the live server
and a log's channels cannot drift apart. Nothing here raises on bus input: a message
that does not decode is counted in `skipped` and not drawn.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from typing import Any

import msgpack
import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from protocol import Event, Goal, Keys, WorldState
from protocol.messages import MAX_BYTES
from world.model.metrics import min_pair_distance, radial_errors, spacing_errors

# the scene's content: one definition for this scene and the logs' JSON one
from ..logs.scene_content import (
    LABEL,
    LABEL_FONT_SIZE,
    RGBA,
    Entity,
    heading_quaternion,
    scene_content,
)

SCENE_TOPIC = "/foxglove/scene"
ERRORS_TOPIC = "/zenform/errors"
LATENCY_TOPIC = "/zenform/latency"
EVENTS_TOPIC = "/zenform/events"
FRAME_ID = "world"
QUIET_EVENTS = frozenset({"commands_applied"})  # one a tick, for resim: not something to look at
TRAIL_S = 3.0  # how much of each robot's path the scene draws
TRAIL_POINTS = 30  # sampled evenly over TRAIL_S

_NUMBER = {"type": ["number", "null"]}
_NUMBERS = {"type": "array", "items": _NUMBER}
ERRORS_SCHEMA: dict[str, Any] = {
    "title": "zenform.Errors", "type": "object", "description": "Formation errors at one world tick",
    "properties": {"tick": {"type": "integer"}, "t_s": {"type": "number"}, "alive": {"type": "integer"},
                   "radial_error_max_m": _NUMBER, "spacing_error_max_rad": _NUMBER,
                   "min_pair_distance_m": _NUMBER, "radial_error_m": _NUMBERS, "spacing_error_rad": _NUMBERS}}
LATENCY_SCHEMA: dict[str, Any] = {
    "title": "zenform.Latency", "type": "object", "description": "Each robot's command age, ms",
    "properties": {"cmd_age_ms": _NUMBERS, "cmd_age_max_ms": _NUMBER}}
EVENTS_SCHEMA: dict[str, Any] = {
    "title": "zenform.Event", "type": "object", "description": "One zenform event",
    "properties": {"t_s": {"type": "number"}, "kind": {"type": "string"}, "source": {"type": "string"},
                   "robot": {"type": ["integer", "null"]}, "detail": {"type": "string"}}}


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _pose(x: float, y: float) -> Pose:
    return Pose(position=Vector3(x=float(x), y=float(y), z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def _stamp(ns: int) -> Timestamp:
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


class SwarmScene:
    """The latest of a swarm as Foxglove draws and plots it (see the module docstring)."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self._lock = threading.Lock()
        self.state: WorldState | None = None
        self.goals: dict[int, Goal] = {}
        self.last_cmd_s: dict[int, float] = {}
        self.states_seen = 0
        self.skipped = 0
        self._trail: collections.deque[tuple[float, np.ndarray]] = collections.deque()
        self._events: list[Event] = []

    # --- what comes in (bus callbacks: short, never raising) ------------------------------
    def on_state(self, state: WorldState) -> None:
        """A world state: the newest one is drawn; a sample of them makes the trails."""
        with self._lock:
            self.state = state
            self.states_seen += 1
            t = state.t_ns * 1e-9
            trail = self._trail
            if trail and (t < trail[-1][0] or len(trail[-1][1]) != len(state.pos)):
                trail.clear()  # a new run, or the world resumed earlier: start the trail again
            if not trail or t - trail[-1][0] >= TRAIL_S / TRAIL_POINTS:
                trail.append((t, np.array(state.pos, dtype=float)))
            while trail and t - trail[0][0] > TRAIL_S:
                trail.popleft()

    def on_goal(self, robot: int, goal: Goal) -> None:
        """A robot's goal (for the formation loop and the errors)."""
        with self._lock:
            if robot not in self.goals or goal.seq >= self.goals[robot].seq:
                self.goals[robot] = goal

    def on_cmd(self, robot: int, at_s: float | None = None) -> None:
        """A robot's command was seen (its age is measured from here)."""
        self.last_cmd_s[robot] = time.monotonic() if at_s is None else at_s

    def on_event(self, event: Event) -> None:
        """An event, for the Table panel (not the world's per-tick `commands_applied` record)."""
        if event.kind in QUIET_EVENTS:
            return
        with self._lock:
            self._events.append(event)
            del self._events[:-1000]  # nobody took them: keep the newest

    # --- what goes out ----------------------------------------------------------------------
    def take_events(self) -> list[dict[str, Any]]:
        """The events seen since the last call, as rows of `EVENTS_SCHEMA`."""
        with self._lock:
            events, self._events = self._events, []
        return [{"t_s": e.t_ns * 1e-9, "kind": str(e.kind), "source": e.source, "robot": e.robot,
                 "detail": e.detail} for e in events]

    def _snapshot(self) -> tuple[WorldState | None, dict[int, Goal], list[tuple[float, np.ndarray]]]:
        with self._lock:
            return self.state, dict(self.goals), list(self._trail)

    def _goal_arrays(self, n: int, goals: dict[int, Goal]) -> tuple[np.ndarray, np.ndarray] | None:
        if n == 0 or any(i not in goals for i in range(n)):
            return None
        return (np.array([goals[i].radius_m for i in range(n)]),
                np.array([goals[i].gap_next_rad for i in range(n)]))

    def errors(self) -> dict[str, Any] | None:
        """The newest state's errors as a row of `ERRORS_SCHEMA` (None before the first state)."""
        state, goals, _ = self._snapshot()
        if state is None:
            return None
        n = len(state.alive)
        present = np.ones(n, bool) if state.present is None else np.asarray(state.present, bool)
        tpos = np.asarray(state.target[:2], dtype=float)
        row: dict[str, Any] = {"tick": state.tick, "t_s": state.t_ns * 1e-9, "alive": int(np.count_nonzero(state.alive)),
                               "radial_error_max_m": None, "spacing_error_max_rad": None,
                               "min_pair_distance_m": _finite(min_pair_distance(state.pos[present]))
                               if present.sum() > 1 else None,
                               "radial_error_m": [], "spacing_error_rad": []}
        arrays = self._goal_arrays(n, goals)
        if arrays is not None:
            rad = radial_errors(state.pos, tpos, arrays[0], present)
            spc = spacing_errors(state.pos, tpos, arrays[1], present) if n > 1 else np.full(n, np.nan)
            row["radial_error_m"] = [_finite(x) for x in rad.tolist()]
            row["spacing_error_rad"] = [_finite(x) for x in spc.tolist()]
            if np.isfinite(rad).any():
                row["radial_error_max_m"] = float(np.nanmax(np.abs(rad)))
            if np.isfinite(spc).any():
                row["spacing_error_max_rad"] = float(np.nanmax(np.abs(spc)))
        return row

    def latency(self, now_s: float | None = None) -> dict[str, Any] | None:
        """Each robot's command age, as a row of `LATENCY_SCHEMA` (None before the first state)."""
        state = self.state
        if state is None:
            return None
        now = time.monotonic() if now_s is None else now_s
        ages = [None if i not in self.last_cmd_s else (now - self.last_cmd_s[i]) * 1e3 for i in range(len(state.alive))]
        known = [a for a in ages if a is not None]
        return {"cmd_age_ms": ages, "cmd_age_max_ms": max(known) if known else None}

    def scene(self, stamp_ns: int | None = None) -> SceneUpdate | None:
        """The 3D scene of the newest state (None before the first state): `scene_content` with
        trails and status labels, as foxglove-sdk messages."""
        state, goals, trail = self._snapshot()
        if state is None:
            return None
        ts = _stamp(time.time_ns() if stamp_ns is None else stamp_ns)
        content = scene_content(state, goals, trail=[p for _, p in trail] if len(trail) > 1 else [],
                                status_labels=True)
        return SceneUpdate(entities=[_entity(e, ts) for e in content])


def _quiet(payload: bytes) -> bool:
    """Whether this event's kind is one of QUIET_EVENTS, from its map alone (False if it is not
    one: the whole decode then says what it is, or refuses it)."""
    if len(payload) > MAX_BYTES["event"]:
        return False  # refused by the whole decode before it unpacks anything
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception:  # noqa: BLE001 - garbage: decode_event refuses it
        return False
    kind = obj.get("kind") if isinstance(obj, dict) else None
    return isinstance(kind, str) and kind in QUIET_EVENTS


def _color(c: RGBA) -> Color:
    return Color(r=c[0], g=c[1], b=c[2], a=c[3])


def _entity(e: Entity, ts: Timestamp) -> SceneEntity:
    arrows = []
    for a in e.arrows:
        qx, qy, qz, qw = heading_quaternion(a.heading)
        shaft, shaft_d, head, head_d = a.size
        arrows.append(ArrowPrimitive(
            pose=Pose(position=Vector3(x=a.x, y=a.y, z=0.0), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
            shaft_length=shaft, shaft_diameter=shaft_d, head_length=head, head_diameter=head_d, color=_color(a.color)))
    lines = [LinePrimitive(type=LinePrimitiveLineType.LineLoop if line.loop else LinePrimitiveLineType.LineStrip,
                           pose=_pose(0.0, 0.0), thickness=line.thickness, scale_invariant=True,
                           points=[Point3(x=x, y=y, z=0.0) for x, y in line.points], color=_color(line.color))
             for line in e.lines]
    return SceneEntity(
        timestamp=ts, frame_id=FRAME_ID, id=e.id,
        spheres=[SpherePrimitive(pose=_pose(s.x, s.y), size=Vector3(x=s.diameter, y=s.diameter, z=s.diameter),
                                 color=_color(s.color)) for s in e.spheres],
        texts=[TextPrimitive(pose=_pose(t.x, t.y), billboard=True, font_size=LABEL_FONT_SIZE, scale_invariant=True,
                             color=_color(LABEL), text=t.text) for t in e.texts],
        arrows=arrows, lines=lines, metadata=[KeyValuePair(key=k, value=v) for k, v in e.metadata])


class LogViews:
    """What the recorder writes for Foxglove next to the msgpack channels, when `foxglove-sdk` is
    installed: the same scene and plot channels `zenform foxglove` serves live, built by the same
    `SwarmScene`, so a recorded run opens in Foxglove with the same panels (docs/foxglove-layout.json).

    `observe(topic, payload, log_time_ns)` returns the records to write for this message, each
    `(topic, schema, data, publish_time_ns)` with `schema = (name, encoding, bytes)` and the
    message encoding implied (`protobuf` for the scene, `json` for the rest): on the first world
    state of every 1/max_hz bucket of the receive clock the scene, the errors and the command
    ages; on every event (but the per-tick `commands_applied`) its row. It never raises.
    """

    SCENE_ENCODING = "protobuf"

    def __init__(self, keys: Keys, max_hz: float = 20.0) -> None:
        import json

        from foxglove.messages import SceneUpdate as _SceneUpdate

        if not max_hz > 0:
            raise ValueError(f"max_hz must be > 0, got {max_hz}")
        self.keys = keys
        self.view = SwarmScene(keys)
        self.bucket_ns = max(1, int(round(1e9 / max_hz)))
        self._last_bucket: int | None = None
        sdk = _SceneUpdate.get_schema()
        self.scene_schema = (sdk.name, sdk.encoding, bytes(sdk.data))
        self.json_schemas = {topic: (schema["title"], "jsonschema", json.dumps(schema, sort_keys=True).encode())
                             for topic, schema in ((ERRORS_TOPIC, ERRORS_SCHEMA), (LATENCY_TOPIC, LATENCY_SCHEMA),
                                                   (EVENTS_TOPIC, EVENTS_SCHEMA))}
        self._dumps = json.dumps
        self.scenes = 0
        self.skipped = 0
        # topic -> what it is to the views, worked out once a topic: "state", "events", "cmd" (with
        # the robot's id), "goal" (with it), or "" (nothing to see: sensing, the rest)
        self._routes: dict[str, tuple[str, int]] = {}

    def observe(self, topic: str, payload: bytes, log_time_ns: int) -> list[tuple[str, tuple[str, str, bytes], bytes, int]]:
        """The records to write for this recorded message (usually none); never raises."""
        kind, robot = self._route(topic)
        if not kind:
            return []  # a key no view wants (the robots' sensing): one lookup
        try:
            return self._observe(kind, robot, payload, log_time_ns)
        except Exception:  # whatever the bytes, the recording goes on; this one is not drawn
            self.skipped += 1
            return []

    def _json(self, topic: str, row: dict[str, Any], publish_ns: int) -> tuple[str, tuple[str, str, bytes], bytes, int]:
        return topic, self.json_schemas[topic], self._dumps(row, separators=(",", ":"), allow_nan=False).encode(), publish_ns

    def _route(self, topic: str) -> tuple[str, int]:
        routes = self._routes
        route = routes.get(topic)
        if route is None:
            keys = self.keys
            rk = keys.robot_of(topic)
            if topic == keys.world_state:
                route = ("state", -1)
            elif topic == keys.events:
                route = ("events", -1)
            elif rk is not None and rk[1] in ("cmd", "goal"):
                route = (rk[1], rk[0])
            else:
                route = ("", -1)
            if len(routes) >= 100_000:  # a flood of new keys: the recorder admits a bounded number a second
                routes.clear()
            routes[topic] = route
        return route

    def _observe(self, kind: str, robot: int, payload: bytes,
                 log_time_ns: int) -> list[tuple[str, tuple[str, str, bytes], bytes, int]]:
        view = self.view
        if kind == "cmd":
            view.on_cmd(robot, log_time_ns * 1e-9)
            return []
        if kind == "state":
            bucket = log_time_ns // self.bucket_ns
            if bucket == self._last_bucket:
                return []  # most states: one division
            state = WorldState.decode(payload)
            view.on_state(state)
            self._last_bucket = bucket
            out = []
            scene = view.scene(log_time_ns)
            if scene is not None:
                out.append((SCENE_TOPIC, self.scene_schema, scene.encode(), state.t_ns))
                self.scenes += 1
            for t, row in ((ERRORS_TOPIC, view.errors()), (LATENCY_TOPIC, view.latency(log_time_ns * 1e-9))):
                if row is not None:
                    out.append(self._json(t, row, state.t_ns))
            return out
        if kind == "events":
            if _quiet(payload):
                return []  # the world's per-tick record, never drawn: not worth a whole decode
            from protocol import decode_event

            ev = decode_event(payload)
            if ev.kind in QUIET_EVENTS:
                return []
            view.on_event(ev)
            return [self._json(EVENTS_TOPIC, row, ev.t_ns) for row in view.take_events()]
        view.on_goal(robot, Goal.decode(payload))  # kind == "goal"
        return []
