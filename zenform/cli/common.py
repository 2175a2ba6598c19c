"""What several verbs of the command line share: help texts, and a few checks."""

from __future__ import annotations

from protocol.errors import BadInput

LOG_HELP = ("a log: an MCAP file, a split recording's name (runs/run.mcap for run_0.mcap, run_1.mcap, ...), "
            "a directory, or several files of one run")
QUIET_HELP = "no progress bar (one is drawn only when stderr is a terminal)"


def need_foxglove() -> None:
    """Refuse, in one line, a Foxglove server when foxglove-sdk is missing."""
    import importlib.util

    if importlib.util.find_spec("foxglove") is None:
        raise BadInput("the Foxglove server needs foxglove-sdk: pip install 'zenform[foxglove]'")


def log_keys(paths: list[str]):
    """The `Keys` of the swarm a log recorded (default if it names none)."""
    from protocol import Keys

    from ..logs.multi import load_runs

    return Keys(load_runs(paths, states=False).swarm or "default")
