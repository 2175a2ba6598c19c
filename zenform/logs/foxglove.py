"""A Foxglove viewing channel derived from the recorded world states: `/foxglove/scene`.

Foxglove cannot decode msgpack, so the recorder also writes, next to the unchanged
msgpack channels, a channel `/foxglove/scene` with message encoding `json` and the
schema `foxglove.SceneUpdate` (schema encoding `jsonschema`). Foxglove's 3D panel
draws it as it is:

- every robot as a sphere (blue when its process is alive, red when it is lost,
  translucent grey when its body has left the plane), with its id as a text label;
- for a robot model with a heading (a unicycle: `WorldState.heading`), an arrow of the
  sphere's colour from the robot's reference point along its heading; a point model's
  state has no heading and its scene no arrow (the same bytes as before headings);
- the target as an orange sphere;
- the goal formation as a green LINE_LOOP around the current target: slot i sits at
  the bearing of robot 0 plus the sum of gap_next_rad of slots 0..i-1, at radius_m
  of slot i (from the latest Goal of each robot). It is drawn once every robot's goal
  is known;
- all at z = 0 in frame "world".

Scenes are decimated on the receive clock (the state's log_time, which is Foxglove's
playback clock): at most one per 1/max_hz s bucket, so 20 Hz at most by default, and
never more than there are states. Each scene message carries the state's log_time
and publish_time. Nothing here may stop a recording: a state or goal that does not
decode is simply not drawn (and counted in `SceneBuilder.skipped`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from protocol import Goal, WorldState, message_type_of_topic

from .scene_content import (  # noqa: F401  (formation_points, heading_arrow_size: re-exported)
    LABEL,
    LABEL_FONT_SIZE,
    RGBA,
    Entity,
    formation_points,
    heading_arrow_size,
    heading_quaternion,
    scene_content,
)

SCENE_TOPIC = "/foxglove/scene"
SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"
SCENE_SCHEMA_ENCODING = "jsonschema"
SCENE_MESSAGE_ENCODING = "json"
FRAME_ID = "world"
DEFAULT_MAX_HZ = 20.0

_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


# --- the JSON schema: a faithful subset of foxglove's own jsonschema/SceneUpdate.json ---

def _num(description: str) -> dict:
    return {"type": "number", "description": description}


def _xyz(title: str, description: str, what: str = "coordinate length") -> dict:
    return {"title": title, "description": description, "type": "object",
            "properties": {axis: _num(f"{axis} {what}") for axis in "xyz"}}


def _quaternion() -> dict:
    return {"title": "foxglove.Quaternion", "description": "Quaternion denoting orientation in 3D space",
            "type": "object", "properties": {c: _num(f"{c} value") for c in "xyzw"}}


def _pose(description: str) -> dict:
    return {"title": "foxglove.Pose", "description": description, "type": "object",
            "properties": {"position": _xyz("foxglove.Vector3", "Point denoting position in 3D space"),
                           "orientation": _quaternion()}}


def _color(description: str = "A color in RGBA format") -> dict:
    return {"title": "foxglove.Color", "description": description, "type": "object",
            "properties": {"r": _num("Red value between 0 and 1"), "g": _num("Green value between 0 and 1"),
                           "b": _num("Blue value between 0 and 1"), "a": _num("Alpha value between 0 and 1")}}


def _time(description: str, *, duration: bool = False) -> dict:
    sec: dict[str, Any] = {"type": "integer"} if duration else {"type": "integer", "minimum": 0}
    return {"type": "object", "title": "duration" if duration else "time", "description": description,
            "properties": {"sec": sec, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}


def _array(items: dict, description: str) -> dict:
    return {"type": "array", "items": items, "description": description}


def _primitive(name: str, description: str, props: dict) -> dict:
    return {"title": f"foxglove.{name}", "description": description, "type": "object", "properties": props}


def _point3() -> dict:
    return _xyz("foxglove.Point3", "A point representing a position in 3D space", "coordinate position")


def scene_update_schema() -> dict:
    """The JSON schema of foxglove.SceneUpdate (field names and enums as foxglove publishes them)."""
    line_type = {"title": "foxglove.LineType", "description": "Drawing primitive to use for lines", "oneOf": [
        {"title": "LINE_STRIP", "const": 0, "description": "Connected line segments: 0-1, 1-2, ..., (n-1)-n"},
        {"title": "LINE_LOOP", "const": 1, "description": "Closed polygon: 0-1, 1-2, ..., (n-1)-n, n-0"},
        {"title": "LINE_LIST", "const": 2, "description": "Individual line segments: 0-1, 2-3, 4-5, ..."}]}
    indices = _array({"type": "integer", "minimum": 0},
                     "Indices into the `points` and `colors` attribute arrays")
    entity = _primitive("SceneEntity", "A visual element in a 3D scene. An entity may be composed of multiple "
                        "primitives which all share the same frame of reference.", {
        "timestamp": _time("Timestamp of the entity"),
        "frame_id": {"type": "string", "description": "Frame of reference"},
        "id": {"type": "string", "description": "Identifier for the entity. A entity will replace any prior "
                                                "entity on the same topic with the same `id`."},
        "lifetime": _time("Length of time (relative to `timestamp`) after which the entity should be "
                          "automatically removed. Zero value indicates the entity should remain visible until "
                          "it is replaced or deleted.", duration=True),
        "frame_locked": {"type": "boolean", "description": "Whether the entity should keep its location in the "
                         "fixed frame (false) or follow the frame specified in `frame_id` (true)"},
        "metadata": _array(_primitive("KeyValuePair", "A key with its associated value", {
            "key": {"type": "string", "description": "Key"},
            "value": {"type": "string", "description": "Value"}}),
            "Additional user-provided metadata associated with the entity. Keys must be unique."),
        "arrows": _array(_primitive("ArrowPrimitive", "A primitive representing an arrow", {
            "pose": _pose("Position of the arrow's tail and orientation of the arrow"),
            "shaft_length": _num("Length of the arrow shaft"), "shaft_diameter": _num("Diameter of the arrow shaft"),
            "head_length": _num("Length of the arrow head"), "head_diameter": _num("Diameter of the arrow head"),
            "color": _color("Color of the arrow")}), "Arrow primitives"),
        "cubes": _array(_primitive("CubePrimitive", "A primitive representing a cube or rectangular prism", {
            "pose": _pose("Position of the center of the cube and orientation of the cube"),
            "size": _xyz("foxglove.Vector3", "Size of the cube along each axis"),
            "color": _color("Color of the cube")}), "Cube primitives"),
        "spheres": _array(_primitive("SpherePrimitive", "A primitive representing a sphere or ellipsoid", {
            "pose": _pose("Position of the center of the sphere and orientation of the sphere"),
            "size": _xyz("foxglove.Vector3", "Size (diameter) of the sphere along each axis"),
            "color": _color("Color of the sphere")}), "Sphere primitives"),
        "cylinders": _array(_primitive("CylinderPrimitive", "A primitive representing a cylinder, elliptic "
                                       "cylinder, or truncated cone", {
            "pose": _pose("Position of the center of the cylinder and orientation of the cylinder"),
            "size": _xyz("foxglove.Vector3", "Size of the cylinder's bounding box"),
            "bottom_scale": _num("0-1, ratio of the diameter of the cylinder's bottom face"),
            "top_scale": _num("0-1, ratio of the diameter of the cylinder's top face"),
            "color": _color("Color of the cylinder")}), "Cylinder primitives"),
        "lines": _array(_primitive("LinePrimitive", "A primitive representing a series of points connected by "
                                   "lines", {
            "type": line_type,
            "pose": _pose("Origin of lines relative to reference frame"),
            "thickness": _num("Line thickness"),
            "scale_invariant": {"type": "boolean", "description": "Whether `thickness` is a fixed size in screen "
                                "pixels (true), or in world coordinates and scales with distance (false)"},
            "points": _array(_point3(), "Points along the line"),
            "color": _color("Solid color to use for the whole line. One of `color` or `colors` must be provided."),
            "colors": _array(_color(), "Per-point colors (if specified, must have the same length as `points`)."),
            "indices": indices}), "Line primitives"),
        "triangles": _array(_primitive("TriangleListPrimitive", "A primitive representing a set of triangles or "
                                       "a surface tiled by triangles", {
            "pose": _pose("Origin of triangles relative to reference frame"),
            "points": _array(_point3(), "Vertices to use for triangles, interpreted as a list of triples"),
            "color": _color("Solid color to use for the whole shape."),
            "colors": _array(_color(), "Per-vertex colors (if specified, must have the same length as `points`)."),
            "indices": indices}), "Triangle list primitives"),
        "texts": _array(_primitive("TextPrimitive", "A primitive representing a text label", {
            "pose": _pose("Position of the center of the text box and orientation of the text"),
            "billboard": {"type": "boolean", "description": "Whether the text should respect `pose.orientation` "
                          "(false) or always face the camera (true)"},
            "font_size": _num("Font size (height of one line of text)"),
            "scale_invariant": {"type": "boolean", "description": "Whether `font_size` is a fixed size in screen "
                                "pixels (true), or in world coordinates and scales with distance (false)"},
            "color": _color("Color of the text"),
            "text": {"type": "string", "description": "Text"}}), "Text primitives"),
        "models": _array(_primitive("ModelPrimitive", "A primitive representing a 3D model file loaded from an "
                                    "external URL or embedded data", {
            "pose": _pose("Origin of model relative to reference frame"),
            "scale": _xyz("foxglove.Vector3", "Scale factor to apply to the model along each axis"),
            "color": _color("Solid color to use for the whole model if `override_color` is true."),
            "override_color": {"type": "boolean", "description": "Whether to use the color specified in `color`"},
            "url": {"type": "string", "description": "URL pointing to model file"},
            "media_type": {"type": "string", "description": "Media type of embedded model"},
            "data": {"type": "string", "contentEncoding": "base64", "description": "Embedded model"}}),
            "Model primitives"),
    })
    deletion = _primitive("SceneEntityDeletion", "Command to remove previously published entities", {
        "timestamp": _time("Timestamp of the deletion. Only matching entities earlier than this timestamp will "
                           "be deleted."),
        "type": {"title": "foxglove.SceneEntityDeletionType", "description": "Type of deletion action to perform",
                 "oneOf": [{"title": "MATCHING_ID", "const": 0,
                            "description": "Delete the existing entity on the same topic that has the provided `id`"},
                           {"title": "ALL", "const": 1,
                            "description": "Delete all existing entities on the same topic"}]},
        "id": {"type": "string", "description": "Identifier which must match if `type` is `MATCHING_ID`."}})
    return {"title": SCENE_SCHEMA_NAME, "description": "An update to the entities displayed in a 3D scene",
            "type": "object", "properties": {
                "deletions": _array(deletion, "Scene entities to delete"),
                "entities": _array(entity, "Scene entities to add or replace")}}


def scene_schema_bytes() -> bytes:
    """The scene-update JSON Schema as the bytes the recorder registers for the scene channel."""
    return json.dumps(scene_update_schema(), sort_keys=True).encode()


# --- the scene itself ---

def _r(x: float) -> float:
    return round(float(x), 4)  # 0.1 mm: plenty to look at, and the JSON stays short


def _stamp(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def _pose_at(x: float, y: float) -> dict:
    return {"position": {"x": _r(x), "y": _r(y), "z": 0.0}, "orientation": dict(_IDENTITY)}


def _rgba(c: RGBA) -> dict:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


def _entity(entity: Entity, stamp_ns: int) -> dict:
    size = lambda d: {"x": _r(d), "y": _r(d), "z": _r(d)}  # noqa: E731
    arrows = []
    for a in entity.arrows:
        qx, qy, qz, qw = heading_quaternion(a.heading)
        shaft, shaft_d, head, head_d = a.size
        arrows.append({"pose": {"position": {"x": _r(a.x), "y": _r(a.y), "z": 0.0},
                                "orientation": {"x": qx, "y": qy, "z": round(qz, 6), "w": round(qw, 6)}},
                       "shaft_length": _r(shaft), "shaft_diameter": _r(shaft_d),
                       "head_length": _r(head), "head_diameter": _r(head_d), "color": _rgba(a.color)})
    return {"timestamp": _stamp(stamp_ns), "frame_id": FRAME_ID, "id": entity.id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
            "metadata": [{"key": k, "value": v} for k, v in entity.metadata],
            "arrows": arrows, "cubes": [],
            "spheres": [{"pose": _pose_at(s.x, s.y), "size": size(s.diameter), "color": _rgba(s.color)}
                        for s in entity.spheres],
            "cylinders": [],
            "lines": [{"type": 1 if line.loop else 0, "pose": _pose_at(0.0, 0.0), "thickness": line.thickness,
                       "scale_invariant": True, "points": [{"x": _r(x), "y": _r(y), "z": 0.0} for x, y in line.points],
                       "color": _rgba(line.color), "colors": [], "indices": []} for line in entity.lines],
            "triangles": [],
            "texts": [{"pose": _pose_at(t.x, t.y), "billboard": True, "font_size": LABEL_FONT_SIZE,
                       "scale_invariant": True, "color": _rgba(LABEL), "text": t.text} for t in entity.texts],
            "models": []}


def scene_update(state: WorldState, goals: Mapping[int, Goal], stamp_ns: int) -> dict:
    """The SceneUpdate (as a JSON-ready dict) of one world state and the robots' latest goals
    (`scene_content`, no trails, bare ids as labels: the bytes of the logs before it)."""
    return {"deletions": [], "entities": [_entity(e, stamp_ns) for e in scene_content(state, goals)]}


class SceneBuilder:
    """Follows the recorded messages and says when (and what) to write on `/foxglove/scene`.

    `observe(topic, payload, log_time_ns)` returns `(json_bytes, publish_time_ns)` for a
    world state that opens a new 1/max_hz bucket of the receive clock, else None. It
    never raises.
    """

    def __init__(self, max_hz: float = DEFAULT_MAX_HZ) -> None:
        if not max_hz > 0:
            raise ValueError(f"max_hz must be > 0, got {max_hz}")
        self.bucket_ns = max(1, int(round(1e9 / max_hz)))
        self._goals: dict[str, dict[int, Goal]] = {}
        self._last_bucket: dict[str, int] = {}
        self.scenes = 0
        self.skipped = 0

    def observe(self, topic: str, payload: bytes, log_time_ns: int) -> tuple[bytes, int] | None:
        """The scene for a world state that opens a new bucket, as (JSON, publish time), else None; never raises (a bad one is counted in `skipped`)."""
        try:
            return self._observe(topic, payload, log_time_ns)
        except Exception:  # whatever the bytes, the recording goes on; this state is not drawn
            self.skipped += 1
            return None

    def _observe(self, topic: str, payload: bytes, log_time_ns: int) -> tuple[bytes, int] | None:
        if topic.endswith("/world/state"):
            ns = topic[: -len("/world/state")]
            bucket = log_time_ns // self.bucket_ns
            if self._last_bucket.get(ns) == bucket or message_type_of_topic(topic) != "world_state":
                return None  # most states: one dict lookup
            state = WorldState.decode(payload)
            data = json.dumps(scene_update(state, self._goals.get(ns, {}), log_time_ns),
                              separators=(",", ":"), allow_nan=False).encode()
            self._last_bucket[ns] = bucket
            self.scenes += 1
            return data, state.t_ns
        if topic.endswith("/goal") and message_type_of_topic(topic) == "goal":
            ns, _, rest = topic.rpartition("/robot/")
            self._goals.setdefault(ns, {})[int(rest.split("/")[0])] = Goal.decode(payload)
        return None  # sense, cmd, events, ...: one string test each
