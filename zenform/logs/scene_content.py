"""What a Foxglove scene of a swarm shows, once: `scene_content` computes it, two encoders write it.

The recorder's JSON scene (`zenform.logs.foxglove.scene_update`) and the foxglove-sdk scene
of the live server and of a log's protobuf channel (`zenform.viz.scene.SwarmScene.scene`)
are thin encoders of the same `Entity` list: every robot a sphere (blue alive, red lost,
translucent grey off the plane) with its id and, for a model with a heading, an arrow of
its colour along the heading; the target (orange); the goal formation as a green loop about
the target (slot i at robot 0's bearing plus the gaps of the slots before it); and, when a
trail is given, each robot's recent path. Raw floats here: each encoder rounds as it writes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol import Goal, WorldState

RGBA = tuple[float, float, float, float]
ALIVE: RGBA = (0.12, 0.47, 0.71, 1.0)
LOST: RGBA = (0.84, 0.15, 0.16, 1.0)
ABSENT: RGBA = (0.5, 0.5, 0.5, 0.3)
TARGET: RGBA = (1.0, 0.5, 0.05, 1.0)
FORMATION: RGBA = (0.17, 0.63, 0.17, 0.8)
TRAIL: RGBA = (0.12, 0.47, 0.71, 0.35)
LABEL: RGBA = (1.0, 1.0, 1.0, 1.0)
LABEL_FONT_SIZE = 14.0


@dataclass(frozen=True)
class Sphere:
    """A sphere at (x, y), z = 0."""

    x: float
    y: float
    diameter: float
    color: RGBA


@dataclass(frozen=True)
class Text:
    """A label at (x, y), facing the camera."""

    x: float
    y: float
    text: str


@dataclass(frozen=True)
class Arrow:
    """From (x, y) along `heading` (rad): its pose's quaternion is `heading_quaternion(heading)`."""

    x: float
    y: float
    heading: float
    size: tuple[float, float, float, float]  # `heading_arrow_size`
    color: RGBA


@dataclass(frozen=True)
class Line:
    """A line through points at z = 0."""

    loop: bool  # a closed loop, else a strip
    points: list[tuple[float, float]]
    thickness: float
    color: RGBA


@dataclass
class Entity:
    """One scene entity: its primitives and metadata (key, value)."""

    id: str
    spheres: list[Sphere] = field(default_factory=list)
    texts: list[Text] = field(default_factory=list)
    arrows: list[Arrow] = field(default_factory=list)
    lines: list[Line] = field(default_factory=list)
    metadata: list[tuple[str, str]] = field(default_factory=list)


def heading_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation by `theta` rad about z: an arrow's pose along a heading
    (Foxglove's arrow points along +x of its pose)."""
    return 0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta)


def heading_arrow_size(diameter: float) -> tuple[float, float, float, float]:
    """(shaft length, shaft diameter, head length, head diameter) of a heading arrow drawn on a
    robot sphere of this diameter: from its centre to one and a half diameters beyond its rim."""
    return 1.5 * diameter, 0.2 * diameter, 0.5 * diameter, 0.45 * diameter


def formation_points(target_xy: tuple[float, float], robot0_xy: tuple[float, float],
                     goals: list[Goal]) -> list[tuple[float, float]]:
    """Goal points of slots 0..N-1 about the target: slot i at robot 0's bearing plus the
    cumulative gap_next_rad of the slots before it, at slot i's radius_m."""
    tx, ty = target_xy
    theta = math.atan2(robot0_xy[1] - ty, robot0_xy[0] - tx)
    points = []
    for goal in goals:
        points.append((tx + goal.radius_m * math.cos(theta), ty + goal.radius_m * math.sin(theta)))
        theta += goal.gap_next_rad
    return points


def scene_content(state: WorldState, goals: Mapping[int, Goal], *, trail: Sequence[np.ndarray] | None = None,
                  status_labels: bool = False) -> list[Entity]:
    """The entities of one world state's scene: robots, target, formation (and trails, given a trail).

    `trail`: earlier positions, oldest first, each (N, 2) (the state's own are appended):
    a "trails" entity of each present robot's path. `status_labels`: a lost robot's label
    says "lost", an absent one's "gone" (the JSON scene of the logs keeps the bare id).
    """
    n = int(state.pos.shape[0])
    tx, ty = float(state.target[0]), float(state.target[1])
    slots = [goals.get(i) for i in range(n)]
    known = [g for g in slots if g is not None]
    if known:
        scale = max(g.radius_m for g in known)
    else:
        scale = max((math.hypot(float(x) - tx, float(y) - ty) for x, y in state.pos), default=1.0)
    d = min(max(0.04 * scale, 0.1), 50.0)
    alive = [bool(a) for a in state.alive]
    present = [bool(p) for p in state.present] if state.present is not None else [True] * n
    heading = None if state.heading is None else [float(h) for h in state.heading]
    size = heading_arrow_size(d)
    robots = Entity("robots", metadata=[("tick", str(state.tick)), ("t_s", f"{state.t_ns * 1e-9:.3f}"),
                                        ("alive", f"{sum(alive)}/{n}")])
    for i, (x, y) in enumerate(np.asarray(state.pos, dtype=float).tolist()):
        color = ALIVE if alive[i] else LOST if present[i] else ABSENT
        robots.spheres.append(Sphere(x, y, d, color))
        label = str(i) if alive[i] or not status_labels else f"{i} lost" if present[i] else f"{i} gone"
        robots.texts.append(Text(x, y + 0.9 * d, label))
        if heading is not None:
            robots.arrows.append(Arrow(x, y, heading[i], size, color))
    target = Entity("target", spheres=[Sphere(tx, ty, 1.5 * d, TARGET)])
    formation = Entity("formation")
    if n and len(known) == n:
        pts = formation_points((tx, ty), (float(state.pos[0][0]), float(state.pos[0][1])), known)
        formation.lines.append(Line(True, pts, 2.0, FORMATION))
    entities = [robots, target, formation]
    if trail is not None:
        trails = Entity("trails")
        if len(trail) > 0:
            stack = np.stack([*trail, np.asarray(state.pos, dtype=float)])  # (T, N, 2)
            for i in range(n):
                if present[i]:
                    trails.lines.append(Line(False, [(x, y) for x, y in stack[:, i].tolist()], 1.0, TRAIL))
        entities.append(trails)
    return entities
