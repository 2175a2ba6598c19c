"""Heading arrows in both Foxglove scenes (the recorder's JSON one and the SDK's protobuf one):
a robot whose state has a heading gets an arrow along it; a point model's scene is unchanged."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from protocol import Goal, Keys, WorldState
from tests.zenform_tests.test_recorder import check_against_schema
from zenform.logs.foxglove import (
    SceneBuilder,
    heading_quaternion,
    scene_update,
    scene_update_schema,
)

N = 4
HEADING = np.array([0.0, math.pi / 2, -3.0, math.pi])


def _goals() -> dict[int, Goal]:
    return {i: Goal(seq=0, t_ns=0, radius_m=10.0, gap_next_rad=2 * math.pi / N, gap_prev_rad=2 * math.pi / N)
            for i in range(N)}


def _state(heading: np.ndarray | None = None, tick: int = 7) -> WorldState:
    angle = np.arange(N) * 2 * math.pi / N + 0.1
    pos = np.stack([10 * np.cos(angle), 10 * np.sin(angle)], axis=1) + [3.0, -2.0]
    return WorldState(tick, tick * 10_000_000, pos, np.zeros((N, 2)), np.array([True, True, False, True]),
                      (3.0, -2.0, 0.0, 0.0), np.array([True, True, True, False]), heading)


def _yaw(q) -> float:
    """The rotation about z of a unit quaternion (x, y, z, w) with x = y = 0."""
    return 2.0 * math.atan2(q["z"], q["w"]) if isinstance(q, dict) else 2.0 * math.atan2(q.z, q.w)


def _same_angle(a: float, b: float, tol: float = 1e-5) -> bool:
    return abs(math.remainder(a - b, 2 * math.pi)) < tol


def test_heading_quaternion_turns_x_onto_the_heading():
    for theta in (0.0, 0.3, math.pi / 2, math.pi, -2.5, 7.0):
        x, y, z, w = heading_quaternion(theta)
        assert (x, y) == (0.0, 0.0) and math.isclose(z * z + w * w, 1.0)
        # rotating the unit x axis by (0, 0, z, w) gives (1 - 2 z², 2 z w)
        assert math.isclose(1 - 2 * z * z, math.cos(theta), abs_tol=1e-12)
        assert math.isclose(2 * z * w, math.sin(theta), abs_tol=1e-12)


def test_json_scene_draws_an_arrow_per_robot_along_its_heading():
    state = _state(HEADING)
    scene = scene_update(state, _goals(), 123)
    check_against_schema(scene, scene_update_schema())
    robots = next(e for e in scene["entities"] if e["id"] == "robots")
    arrows, spheres = robots["arrows"], robots["spheres"]
    assert len(arrows) == len(spheres) == N
    for i, (arrow, sphere) in enumerate(zip(arrows, spheres, strict=True)):
        assert arrow["pose"]["position"] == sphere["pose"]["position"]  # from the reference point
        assert _same_angle(_yaw(arrow["pose"]["orientation"]), HEADING[i])
        assert arrow["color"] == sphere["color"]  # lost and absent robots' arrows as their spheres
        assert arrow["shaft_length"] > sphere["size"]["x"] / 2  # it sticks out of the sphere
        assert 0 < arrow["shaft_diameter"] < arrow["head_diameter"]
    json.dumps(scene, allow_nan=False)


def test_json_scene_of_a_point_model_has_no_arrow_and_is_otherwise_the_same():
    point, unicycle = scene_update(_state(), _goals(), 123), scene_update(_state(HEADING), _goals(), 123)
    robots = next(e for e in point["entities"] if e["id"] == "robots")
    assert robots["arrows"] == []
    for e in unicycle["entities"]:
        e["arrows"] = []
    assert json.dumps(point, sort_keys=True) == json.dumps(unicycle, sort_keys=True)


def test_scene_builder_draws_the_logged_heading():
    keys, sb = Keys("hd"), SceneBuilder(20.0)
    for i, g in _goals().items():
        sb.observe(keys.goal(i), g.encode(), 0)
    data, _ = sb.observe(keys.world_state, _state(HEADING).encode(), 10**9)
    robots = next(e for e in json.loads(data)["entities"] if e["id"] == "robots")
    assert [_same_angle(_yaw(a["pose"]["orientation"]), h) for a, h in zip(robots["arrows"], HEADING, strict=True)] == [True] * N
    data, _ = sb.observe(keys.world_state, _state().encode(), 2 * 10**9)
    assert next(e for e in json.loads(data)["entities"] if e["id"] == "robots")["arrows"] == []


def _sdk_scene(state: WorldState):
    from zenform.viz.scene import SwarmScene

    view = SwarmScene(Keys("hd"))
    for i, g in _goals().items():
        view.on_goal(i, g)
    for k in range(3):  # a trail too
        view.on_state(dataclasses.replace(state, tick=k, t_ns=k * 200_000_000, pos=state.pos + 0.5 * k))
    return view.scene(123)


def _scene_class():
    from foxglove.messages import SceneUpdate
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(bytes(SceneUpdate.get_schema().data))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate"))


def test_sdk_scene_draws_an_arrow_per_robot_along_its_heading():
    pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'zenform[foxglove]')")
    pytest.importorskip("google.protobuf", reason="protobuf is not installed")
    decoded = _scene_class().FromString(_sdk_scene(_state(HEADING)).encode())
    robots = next(e for e in decoded.entities if e.id == "robots")
    assert len(robots.arrows) == len(robots.spheres) == N
    for i, (arrow, sphere) in enumerate(zip(robots.arrows, robots.spheres, strict=True)):
        assert (arrow.pose.position.x, arrow.pose.position.y) == (sphere.pose.position.x, sphere.pose.position.y)
        assert _same_angle(_yaw(arrow.pose.orientation), HEADING[i], 1e-12)
        assert (arrow.color.r, arrow.color.a) == (sphere.color.r, sphere.color.a)
        assert arrow.shaft_length > sphere.size.x / 2 and 0 < arrow.shaft_diameter < arrow.head_diameter


def test_sdk_scene_of_a_point_model_is_the_same_bytes_without_the_arrows():
    pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'zenform[foxglove]')")
    pytest.importorskip("google.protobuf", reason="protobuf is not installed")
    point = _sdk_scene(_state()).encode()
    decoded = _scene_class().FromString(_sdk_scene(_state(HEADING)).encode())
    assert all(len(e.arrows) == 0 for e in _scene_class().FromString(point).entities)
    for e in decoded.entities:
        del e.arrows[:]
    assert decoded.SerializeToString(deterministic=True) == point
