"""zenform.host.soak.memory: RSS judged by its growth over the run's second half, not against a
start taken while a process still warms up."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenform.host.soak.memory import GROWTH_LIMIT, resources, second_half, slope


def _samples(rss, every=5.0, pid=7, fds=20):
    return [{"t_s": round(i * every, 1), "pid": pid, "rss_kb": int(v), "fds": fds} for i, v in enumerate(rss)]


def test_slope_is_least_squares():
    rng = np.random.default_rng(1)
    x = np.arange(100.0)
    y = 3.0 * x + 10.0 + rng.normal(0, 0.5, 100)
    assert slope(list(zip(x, y, strict=True))) == pytest.approx(np.polyfit(x, y, 1)[0])


def test_a_warm_up_in_the_first_half_is_not_growth():
    # 60 MiB rising by 15 % over the first 45 s, then level with noise: the old start-to-end figure
    # sees the tail of the warm-up; the second half sees nothing.
    t = np.arange(0, 601, 5.0)
    rng = np.random.default_rng(2)
    rss = 60 * 1024 * (1 + 0.15 * np.minimum(t, 45) / 45) + rng.normal(0, 200, t.size)
    samples = _samples(rss)
    h = second_half(samples, 600.0)
    assert h is not None and h["from_s"] == 300.0 and h["to_s"] == 600.0 and h["samples"] == 61
    assert abs(h["growth"]) < 0.005
    out, failures = resources({"recorder": samples}, 600.0)
    assert failures == [] and out["recorder"]["rss_second_half"] == h
    assert "informational" in out["recorder"]["rss_growth_note"]


def test_a_steady_leak_fails_with_its_figures():
    # 2 kB/s on about 80 MiB: over the second half of 600 s, 600 kB = 0.7 %; of 1800 s, 1800 kB = 2.1 %.
    for duration, fails in ((600.0, False), (1800.0, True)):
        t = np.arange(0, duration + 1, 5.0)
        samples = _samples(80 * 1024 + 2.0 * t)
        h = second_half(samples, duration)
        assert h["slope_kb_per_s"] == pytest.approx(2.0)
        assert h["growth"] == pytest.approx(2.0 * duration / 2 / h["mean_rss_kb"], abs=1e-4)
        assert h["growth_per_10min"] == pytest.approx(1200 / h["mean_rss_kb"], abs=1e-4)
        _, failures = resources({"world": samples}, duration)
        assert bool(failures) is fails and (h["growth"] > GROWTH_LIMIT) is fails
        if fails:
            assert "the world's RSS grew by 2.1% over the second half (900-1800 s" in failures[0]


def test_the_router_role_across_restarts():
    # Each new router starts at the same size and grows a little while it lives: the role does not grow.
    samples = []
    for k in range(20):
        samples += [{"t_s": 30.0 * k + 5.0 * j, "pid": 100 + k, "rss_kb": 43000 + 100 * j, "fds": 80}
                    for j in range(6)]
    h = second_half(samples, 600.0)
    assert abs(h["growth"]) < 0.002
    out, failures = resources({"router": samples}, 600.0)
    assert failures == [] and out["router"]["processes"] == 20


def test_too_few_samples_or_more_descriptors_fail():
    _, failures = resources({"world": _samples([1000, 1000, 1000], every=10.0)}, 40.0)
    assert len(failures) == 1 and "fewer than 3 RSS samples in the second half" in failures[0]
    samples = _samples([5000] * 20)
    for x in samples[-3:]:
        x["fds"] = 30
    _, failures = resources({"recorder": samples}, 95.0)
    assert failures == ["the recorder's open descriptors grew by 50.0% (limit 10%)"]
    _, failures = resources({"router": []}, 95.0)
    assert failures == ["no resource sample of the router"]
    assert not math.isnan(second_half(_samples([5000] * 20), 95.0)["growth"])
