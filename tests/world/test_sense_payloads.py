"""The world's batch sensing codec gives the bytes `Sense.encode` gives, whatever the scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import Sense
from protocol.messages import encode_senses
from world.model.sim import WorldSim
from world.scenario.file import ScenarioError, load_scenario

from ..conftest import SCENARIOS


def test_encode_senses_matches_sense_encode_row_by_row() -> None:
    rng = np.random.default_rng(3)
    n = 40
    target, nxt, prv = (rng.normal(0.0, 50.0, size=(n, 4)) for _ in range(3))
    nxt[[3, 7]] = np.nan  # neighbours not sensed
    prv[[7, 11]] = np.nan
    target[0, 0], nxt[1, 2], prv[2, 1] = -0.0, 1e11, 5e-324  # the odd floats travel unchanged too
    for tick, t_ns in ((0, 0), (5, 50_000_000), (70_000, 700_000_000_000), (2**40, 2**62)):
        out = encode_senses(tick, t_ns, target, nxt, prv, (0.5, -2.0))
        for i in range(n):
            rn, rp = nxt[i].tolist(), prv[i].tolist()
            expected = Sense(tick, t_ns, tuple(target[i].tolist()), None if math.isnan(rn[0]) else tuple(rn),
                             None if math.isnan(rp[0]) else tuple(rp), (0.5, -2.0)).encode()
            assert out[i] == expected
            assert Sense.decode(out[i]).tick == tick
    none = np.zeros((0, 4))
    assert encode_senses(3, 30_000_000, none, none, none, (0.5, -2.0)) == []


def _load(path, robots: int | None):
    """The scenario, at `robots` robots when its fields allow that many (else None)."""
    if robots is None:
        return load_scenario(path)
    try:
        return load_scenario(path, robots=robots)
    except ScenarioError:  # points for nine, faults naming robot 3: refused at this size
        return None


@pytest.mark.parametrize("robots", [None, 1, 2, 3], ids=lambda n: "as-shipped" if n is None else f"n{n}")
@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_world_payloads_equal_encoded_senses(path, robots) -> None:
    scenario = _load(path, robots)
    if scenario is None:
        pytest.skip(f"{path.name} needs more than {robots} robots")
    fast, slow = WorldSim(scenario), WorldSim(scenario)
    for k in range(min(scenario.ticks, 40)):
        if k == 10 and scenario.count > 1:  # a robot lost, and with "remove" a ring with a gap
            alive = np.ones(scenario.count, dtype=bool)
            alive[1] = False
            fast.set_alive(alive)
            slow.set_alive(alive)
        tf, ts = fast.observe(k), slow.observe(k)
        assert fast.sense_payloads(tf) == [tuple(s.encode() for s in d) for d in slow.senses(ts)]
        fast.apply_commands(tf, {i: (0.1 * i, -0.2) for i in range(scenario.count)})
        slow.apply_commands(ts, {i: (0.1 * i, -0.2) for i in range(scenario.count)})
        fast.advance(tf)
        slow.advance(ts)
