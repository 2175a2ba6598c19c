"""The scenario, loaded: a TOML file in, one frozen, validated `Scenario` out, before any process starts.

`specs` (what a scenario is), `file` (reading and checking one), `toml_reader` (the typed
TOML getters and `ScenarioError`), `faultplan` (the `[[faults]]` and chaos plans),
`placement` (where the robots start) and `target` (how the target moves). Imports nothing
of the world's other layers (docs/development.md, "Layers").
"""
