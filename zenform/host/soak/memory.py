"""The soak's memory and descriptors: is the world, the recorder or the router still growing?

The soak samples VmRSS and the open descriptors of each role every SAMPLE_EVERY_S. Memory is
judged by how fast RSS grows over the second half of the run, when every allocator, buffer and
cache has long filled: the least-squares slope of the second half's RSS samples against their
times (those from half the duration to its end: not the sample taken as the world stops), times
the second half's span, as a fraction of the second half's mean RSS. A process
that only warmed up scores about 0; one that keeps leaking scores its leak over that span. That
must stay within GROWTH_LIMIT. (The figure is also given per 10 minutes, to compare soaks of
other lengths.) For the router the samples are those of the role, whichever router process was
up: a restarted router starts afresh, so the role grows only if each new router starts bigger.

The end against a start after a warm-up, the criterion before, is kept as `rss_growth`:
informational, since a warm-up that outlasts it counts as growth. Descriptors are still judged
that way (end against start, FD_GROWTH_LIMIT): their counts are level, not noisy.
"""

from __future__ import annotations

GROWTH_LIMIT = 0.02  # RSS growth over the run's second half (slope x span / mean)
FD_GROWTH_LIMIT = 0.10  # open descriptors, end against start
MIN_SAMPLES = 3  # in the second half, for a slope
# The informational start: the samples once a warm-up is over (at most a minute, at most 40 % of
# the run). Measured, the recorder's RSS rises by 10-15 % over its first 45 s, then levels off.
RESOURCE_WARMUP_S, RESOURCE_WARMUP_FRACTION = 60.0, 0.4


def warmup_s(duration_s: float) -> float:
    """When the informational start of a soak of `duration_s` is measured (RSS, descriptors)."""
    return min(RESOURCE_WARMUP_S, RESOURCE_WARMUP_FRACTION * duration_s)


def _median(values) -> int:
    ordered = sorted(values)
    return ordered[len(ordered) // 2]


def slope(points: list[tuple[float, float]]) -> float:
    """The least-squares slope of y against x over `points` (at least two distinct x)."""
    n = len(points)
    mx = sum(x for x, _ in points) / n
    my = sum(y for _, y in points) / n
    sxx = sum((x - mx) ** 2 for x, _ in points)
    return sum((x - mx) * (y - my) for x, y in points) / sxx


def second_half(samples: list[dict], duration_s: float) -> dict | None:
    """RSS growth over the second half of a run of `duration_s`, from `samples` (t_s, rss_kb):
    None if the second half has fewer than MIN_SAMPLES."""
    half = [x for x in samples if duration_s / 2 <= x["t_s"] <= duration_s]  # not the stop's last sample
    if len(half) < MIN_SAMPLES or half[-1]["t_s"] <= half[0]["t_s"]:
        return None
    k = slope([(x["t_s"], x["rss_kb"]) for x in half])  # kB/s
    mean = sum(x["rss_kb"] for x in half) / len(half)
    span = half[-1]["t_s"] - half[0]["t_s"]
    return {"from_s": half[0]["t_s"], "to_s": half[-1]["t_s"], "samples": len(half),
            "slope_kb_per_s": round(k, 3), "mean_rss_kb": round(mean), "growth": round(k * span / mean, 4),
            "growth_per_10min": round(k * 600.0 / mean, 4), "limit": GROWTH_LIMIT}


def resources(samples_by_role: dict[str, list[dict]], duration_s: float) -> tuple[dict, list[str]]:
    """Each role's memory and descriptors, and the failures: RSS growing by more than
    GROWTH_LIMIT over the second half, descriptors by FD_GROWTH_LIMIT or more."""
    out: dict[str, dict] = {}
    failures: list[str] = []
    warm_s = warmup_s(duration_s)
    for role, samples in samples_by_role.items():
        if not samples:
            failures.append(f"no resource sample of the {role}")
            continue
        # Informational start: the samples once the warm-up is over; end: the last ones. Medians
        # of three, against a sample's noise.
        base = [x for x in samples if x["t_s"] >= warm_s][:3] or samples[:3]
        tail = samples[-3:]
        start = {"t_s": base[0]["t_s"], "rss_kb": _median(x["rss_kb"] for x in base),
                 "fds": _median(x["fds"] for x in base)}
        end = {"t_s": tail[-1]["t_s"], "rss_kb": _median(x["rss_kb"] for x in tail),
               "fds": _median(x["fds"] for x in tail)}
        rss_growth = (end["rss_kb"] - start["rss_kb"]) / max(1, start["rss_kb"])
        fd_growth = (end["fds"] - start["fds"]) / max(1, start["fds"])
        half = second_half(samples, duration_s)
        out[role] = {"first": samples[0], "start": start, "end": end,
                     "rss_growth": round(rss_growth, 4),
                     "rss_growth_note": "informational: end against the start after the warm-up; "
                                        "the criterion is rss_second_half.growth",
                     "rss_second_half": half,
                     "fd_growth": round(fd_growth, 4), "processes": len({x["pid"] for x in samples}),
                     "rss_max_kb": max(x["rss_kb"] for x in samples)}
        if half is None:
            failures.append(f"the {role}: fewer than {MIN_SAMPLES} RSS samples in the second half, "
                            "its growth is not measured")
        elif half["growth"] > GROWTH_LIMIT:
            failures.append(f"the {role}'s RSS grew by {half['growth']:.1%} over the second half "
                            f"({half['from_s']:.0f}-{half['to_s']:.0f} s, {half['slope_kb_per_s']:.2f} kB/s; "
                            f"limit {GROWTH_LIMIT:.0%})")
        if fd_growth >= FD_GROWTH_LIMIT:
            failures.append(f"the {role}'s open descriptors grew by {fd_growth:.1%} "
                            f"(limit {FD_GROWTH_LIMIT:.0%})")
    return out, failures
