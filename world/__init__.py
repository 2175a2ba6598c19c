"""The world: scenario, physics, sensors, metrics, and the process that runs them over Zenoh."""

from .placement import initial_positions
from .scenario_file import ScenarioError, load_scenario, parse_scenario
from .sim import Tick, WorldSim, reference_run
from .specs import Scenario

__all__ = ["Scenario", "ScenarioError", "Tick", "WorldSim", "initial_positions", "load_scenario",
           "parse_scenario", "reference_run"]
