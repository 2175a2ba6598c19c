"""The world: scenario, physics, sensors, metrics, and the process that runs them over Zenoh."""

from world.model.sim import Tick, WorldSim, reference_run
from world.scenario.file import ScenarioError, load_scenario, parse_scenario
from world.scenario.placement import initial_positions
from world.scenario.specs import Scenario

__all__ = ["Scenario", "ScenarioError", "Tick", "WorldSim", "initial_positions", "load_scenario",
           "parse_scenario", "reference_run"]
