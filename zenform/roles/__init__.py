"""The roles of a swarm, each with its own entry point: `main(config) -> exit code`.

One module a role: `world`, `robot`, `recorder`, `relay`, `supervisor` (`zenform robots`)
and `chaos`. Each holds a frozen config dataclass (what the role needs, typed, its Zenoh
options as one `common.ZenohOptions`), `main(config)`, and the role's command line:
`add_arguments(parser)` adds its flags and `config_from(args)` turns the parsed flags into
its config. `zenform.cli` registers these as verbs and dispatches to them; a launcher (or
a forked robot, `zenform.host.robot_entry`) can start a role without the 20-verb parser.

Nothing here imports `zenform.cli`, and importing a role imports only what its start needs
(its work is imported inside `main`).
"""
