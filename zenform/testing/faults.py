"""Fault helpers for `zenform_swarm`: each builds one `[[faults]]` entry of the scenario.

They cover every kind of docs/faults.md (`world.scenario.faultplan.KINDS`): link faults (`delay`,
`drop`, `burst`, `duplicate`, `reorder`), sensor faults (`noise`, `bias`, `occlude`), `partition`
and process faults (`kill`, `restart`, `freeze`, `babble`). Each takes the robots it hits as
`robots` (ids `[0, 3]`, a range string `"0-4"`, one id, or `"all"`, the default), or, for link
faults, `links`: the share of the robots' links it hits (`links=0.3`: round(0.3 N) robots, at
least one, drawn from the scenario's seed so the same test picks the same robots every time).
The entry is checked by the scenario's own validator when the swarm is built, so a bad value is
the scenario's one-line error.

Only the standard library here: a test suite that imports these pays nothing at start-up.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Any

__all__ = ["FaultSpec", "babble", "bias", "burst", "delay", "drop", "duplicate", "freeze", "kill", "noise",
           "occlude", "partition", "reorder", "restart"]

Robots = Any  # list[int] | int | str ("0-4", "all")


@dataclass(frozen=True)
class FaultSpec:
    """One fault entry before the swarm's size is known: its kind, its keys, whom it hits."""

    kind: str
    keys: dict[str, Any] = field(default_factory=dict)
    robots: Robots = "all"
    links: float | None = None

    def table(self, count: int, seed: int, index: int) -> dict[str, Any]:
        """The `[[faults]]` table for a swarm of `count` robots (the `index`-th fault, for the draw)."""
        out: dict[str, Any] = {"kind": self.kind, **{k: v for k, v in self.keys.items() if v is not None}}
        if self.links is not None:
            share = self.links
            if isinstance(share, bool) or not isinstance(share, (int, float)) or not 0.0 < share <= 1.0:
                raise ValueError(f"{self.kind}(links={share!r}): links is the share of the robots' links "
                                 "it hits, in (0, 1]")
            k = min(count, max(1, round(share * count)))
            out["robots"] = sorted(random.Random(f"zenform.testing:{seed}:{index}").sample(range(count), k))
        else:
            out["robots"] = [self.robots] if isinstance(self.robots, int) and not isinstance(self.robots, bool) \
                else self.robots
        return out


def _who(kind: str, robots: Robots, links: float | None) -> tuple[Robots, float | None]:
    if links is not None and robots != "all":
        raise ValueError(f"{kind}(): give robots or links, not both")
    return robots, links


def _link(kind: str, link: str, robots: Robots, links: float | None, start_s: float, end_s: float | None,
          **keys: Any) -> FaultSpec:
    robots, links = _who(kind, robots, links)
    return FaultSpec(kind, {"link": link, "start_s": start_s, "end_s": end_s, **keys}, robots, links)


def delay(ms: float, *, jitter_ms: float = 0.0, links: float | None = None, robots: Robots = "all",
          link: str = "sense", start_s: float = 0.0, end_s: float | None = None) -> FaultSpec:
    """Every message on the hit links `ms` late (plus a normal jitter of `jitter_ms`); link "sense" or "cmd"."""
    return _link("delay", link, robots, links, start_s, end_s, delay_ms=ms, jitter_ms=jitter_ms)


def drop(p: float, *, links: float | None = None, robots: Robots = "all", link: str = "sense",
         start_s: float = 0.0, end_s: float | None = None) -> FaultSpec:
    """Each message on the hit links lost with probability `p`."""
    return _link("drop", link, robots, links, start_s, end_s, probability=p)


def burst(p: float, *, burst_ticks: float = 5.0, links: float | None = None, robots: Robots = "all",
          link: str = "sense", start_s: float = 0.0, end_s: float | None = None) -> FaultSpec:
    """Bursts of loss: a burst starts with probability `p` and lasts `burst_ticks` on average."""
    return _link("burst", link, robots, links, start_s, end_s, probability=p, burst_ticks=burst_ticks)


def duplicate(p: float, *, links: float | None = None, robots: Robots = "all", link: str = "sense",
              start_s: float = 0.0, end_s: float | None = None) -> FaultSpec:
    """Each message on the hit links sent twice with probability `p`."""
    return _link("duplicate", link, robots, links, start_s, end_s, probability=p)


def reorder(p: float, *, links: float | None = None, robots: Robots = "all", link: str = "sense",
            start_s: float = 0.0, end_s: float | None = None) -> FaultSpec:
    """Each message on the hit links swapped with the next with probability `p`."""
    return _link("reorder", link, robots, links, start_s, end_s, probability=p)


def noise(std_m: float = 0.0, std_mps: float = 0.0, *, robots: Robots = "all", start_s: float = 0.0,
          end_s: float | None = None) -> FaultSpec:
    """Gaussian noise on the hit robots' sensing (positions and velocities)."""
    return FaultSpec("noise", {"std_m": std_m, "std_mps": std_mps, "start_s": start_s, "end_s": end_s}, robots)


def bias(m: tuple[float, float] = (0.0, 0.0), mps: tuple[float, float] = (0.0, 0.0), *, robots: Robots = "all",
         start_s: float = 0.0, end_s: float | None = None) -> FaultSpec:
    """A constant bias on the hit robots' sensed positions (m) and velocities (m/s)."""
    return FaultSpec("bias", {"bias_m": list(m), "bias_mps": list(mps), "start_s": start_s, "end_s": end_s}, robots)


def occlude(side: str = "next", *, robots: Robots = "all", start_s: float = 0.0,
            end_s: float | None = None) -> FaultSpec:
    """The hit robots do not sense their "next", "prev" or "both" neighbours."""
    return FaultSpec("occlude", {"side": side, "start_s": start_s, "end_s": end_s}, robots)


def partition(robots: Robots, *, start_s: float = 0.0, end_s: float | None = None) -> FaultSpec:
    """The robots cut off from the world for [start_s, end_s)."""
    return FaultSpec("partition", {"start_s": start_s, "end_s": end_s}, robots)


def kill(robots: Robots, *, at_s: float) -> FaultSpec:
    """SIGKILL the robots' processes at `at_s` (in process: they stop answering and forget their state)."""
    return FaultSpec("kill", {"start_s": at_s}, robots)


def restart(robots: Robots, *, at_s: float) -> FaultSpec:
    """A fresh process for each robot at `at_s` (its law starts from its initial state)."""
    return FaultSpec("restart", {"start_s": at_s}, robots)


def freeze(robots: Robots, *, start_s: float, end_s: float | None = None) -> FaultSpec:
    """SIGSTOP the robots' processes for [start_s, end_s): real processes only (mode="processes")."""
    return FaultSpec("freeze", {"start_s": start_s, "end_s": end_s}, robots)


def babble(robots: Robots, *, start_s: float, end_s: float | None = None) -> FaultSpec:
    """A babbling process beside each robot for [start_s, end_s): real processes only."""
    return FaultSpec("babble", {"start_s": start_s, "end_s": end_s}, robots)
