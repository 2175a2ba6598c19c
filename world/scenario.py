"""The scenario, as one import: the names of `world.specs`, `world.scenario_file` and
`world.placement`, re-exported so `from world.scenario import ...` keeps working."""

from __future__ import annotations

from .placement import MAX_PLACEMENT_ATTEMPTS, initial_positions, target_start_m
from .scenario_file import (
    ANGLE_SUM_TOL_RAD,
    MAX_ROBOTS,
    MAX_TICK_HZ,
    ScenarioError,
    load_scenario,
    parse_scenario,
)
from .specs import (
    LOST_POLICIES,
    MODES,
    RNG_STREAMS,
    TWO_PI,
    CircleTarget,
    ConstantVelocityTarget,
    ControlSpec,
    DisturbanceSpec,
    Formation,
    InitialSpec,
    MonitorSpec,
    Points,
    PointsFormation,
    PointsInitial,
    RandomDisturbance,
    RandomInitial,
    RobotsSpec,
    Scenario,
    SensingSpec,
    SinusoidDisturbance,
    SpacingsFormation,
    SpiralFormation,
    StaticTarget,
    TargetSpec,
    UniformFormation,
    Vec2,
    VortexDisturbance,
    WaypointsTarget,
    WindDisturbance,
    spiral_arc_length_m,
)

__all__ = [
    "ANGLE_SUM_TOL_RAD", "LOST_POLICIES", "MAX_PLACEMENT_ATTEMPTS", "MAX_ROBOTS", "MAX_TICK_HZ", "MODES",
    "RNG_STREAMS", "TWO_PI", "CircleTarget", "ConstantVelocityTarget", "ControlSpec", "DisturbanceSpec",
    "Formation", "InitialSpec", "MonitorSpec", "Points", "PointsFormation", "PointsInitial",
    "RandomDisturbance", "RandomInitial", "RobotsSpec", "Scenario", "ScenarioError", "SensingSpec",
    "SinusoidDisturbance", "SpacingsFormation", "SpiralFormation", "StaticTarget", "TargetSpec",
    "UniformFormation", "Vec2", "VortexDisturbance", "WaypointsTarget", "WindDisturbance",
    "initial_positions", "load_scenario", "parse_scenario", "spiral_arc_length_m", "target_start_m",
]
