"""The roles of a swarm, each with its own entry point: `main(config) -> exit code`.

One module a role: `world`, `robot`, `recorder` and `relay`. Each holds a frozen config
dataclass (what the role needs, typed, its Zenoh options as one `common.ZenohOptions`),
`main(config)`, and the role's command line: `add_arguments(parser)` adds its flags and
`config_from(args)` turns the parsed flags into its config. The two roles that start and
signal other processes, the supervisor (`zenform robots`) and chaos, have the same four
things in `zenform.host.robots` and `zenform.host.chaos`, the host layer above this one.

`zenform.cli` registers the roles as verbs and dispatches to them; a launcher, or a robot
forked by the fork server (`zenform.host.robot_entry`), starts a role without the parser of
every verb. Nothing here imports `zenform.cli` or `zenform.host`, and importing a role imports
only what its flags need (its work is imported inside `main`).
"""
