"""What each in-process executor can run: the refusals a study gives before any point runs.

`spec.load_study` asks these for every point; `fast.run_fast` asks again for its points.
Each returns why the executor cannot run a scenario, or None if it can. They read the
scenario alone, so the study's spec and its executors can all import them.
"""

from __future__ import annotations

from world.scenario.specs import Scenario

__all__ = ["exact_unsupported", "fast_unsupported"]


def exact_unsupported(scenario: Scenario) -> str | None:
    """Why `exact` cannot run this scenario (None: it can)."""
    for f in scenario.faults:
        if f.kind in ("freeze", "babble"):
            return (f"cannot run a {f.kind} fault: its effect depends on real time (a lease, a deadline); "
                    "use executor = \"processes\"")
    return None


def fast_unsupported(scenario: Scenario) -> str | None:
    """Why `fast` cannot run this scenario (None: it can)."""
    if scenario.control.law:
        return (f"runs only the paper's law, not the plug-in law {scenario.control.law!r} "
                "(its vectorised form is not wired into fast); use executor = \"exact\"")
    if scenario.robots.model.kind != "point":
        return f"emulates only point robots (robots.model = {scenario.robots.model.kind!r}); use executor = \"exact\""
    link = [f for f in scenario.faults if f.kind in ("delay", "drop", "burst", "duplicate", "reorder")]
    for f in scenario.faults:
        if f.kind in ("freeze", "babble"):
            return f"cannot run a {f.kind} fault (real time); use executor = \"processes\""
        if f.kind in ("partition", "noise", "bias", "occlude", "burst", "duplicate", "reorder"):
            return f"does not emulate {f.kind} faults; use executor = \"exact\""
    for f in link:
        if f.link != "sense":
            return "emulates only sensing-link faults (link = \"sense\"); use executor = \"exact\""
        if f.start_s != 0.0 or f.end_s is not None:
            return "emulates link faults only over the whole run (start_s = 0, no end_s); use executor = \"exact\""
        if f.kind == "delay" and f.jitter_ms > 0.0:
            return "does not emulate delay jitter; use executor = \"exact\""
    if link and any(f.kind in ("kill", "restart") for f in scenario.faults):
        return "does not emulate link faults together with kill or restart; use executor = \"exact\""
    return None
