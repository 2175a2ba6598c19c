"""The world's processes over the bus: the world node and its tick loop, slots, inbox, relay.

`process` (`WorldNode`, `zenform world`), `clock` (where its loop reads the time, sleeps and
waits: the real clock, or a stepped one for tests), `slots` (which process holds each robot slot),
`inbox` (the commands a tick applies), `schedule` (when each fault's window opens and
closes), `run_summary` (what a run counts and the summary it ends with) and `relay` (a
robot host's sensing). The top layer of the world: it drives `world.model` (docs/development.md,
"Layers").
"""
