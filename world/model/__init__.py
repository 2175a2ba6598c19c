"""The world's pure model: the transition of a state, its physics, sensors, emulated faults, metrics.

No bus, no clock, no process: `transition` (the state and its pure functions), `dynamics`,
`sensing`, `links` (link and sensor faults), `commands`, `metrics`, `monitors`, `sim` (the
one tick order, and `reference_run`), `theory` (the linearised closed loop) and
`resume_point` (where a crashed world's run picks up). Built on `world.scenario`, below
`world.node` (docs/development.md, "Layers").
"""
