"""The world: scenario, physics, sensors, metrics, and the process that runs them over Zenoh."""

from .scenario import Scenario, ScenarioError, initial_positions, load_scenario, parse_scenario
from .sim import Tick, WorldSim, reference_run

__all__ = ["Scenario", "ScenarioError", "Tick", "WorldSim", "initial_positions", "load_scenario",
           "parse_scenario", "reference_run"]
