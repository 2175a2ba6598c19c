"""Faults, as one import: the plan (`world.faultplan`) and the world's emulation of it
(`world.links`), re-exported so `from world.faults import ...` keeps working."""

from __future__ import annotations

from .faultplan import (
    INSTANT_KINDS,
    KEYS,
    KINDS,
    LINK_KINDS,
    MAX_DELAY_MS,
    PROCESS_KINDS,
    SENSOR_KINDS,
    Fault,
    delay_margin_warnings,
    parse_chaos_plan,
    parse_fault,
    parse_robot_set,
)
from .links import LinkEmulator, apply_sensor_faults

__all__ = [
    "INSTANT_KINDS", "KEYS", "KINDS", "LINK_KINDS", "MAX_DELAY_MS", "PROCESS_KINDS", "SENSOR_KINDS",
    "Fault", "LinkEmulator", "apply_sensor_faults", "delay_margin_warnings", "parse_chaos_plan",
    "parse_fault", "parse_robot_set",
]
