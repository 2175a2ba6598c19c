"""The soak's report as the lines `zenform soak` prints."""

from __future__ import annotations


def format_report(r: dict) -> str:
    """The report as the lines `zenform soak` prints."""
    f = r["faults"]
    kinds = ", ".join(f"{k} {a}/{s}" for k, (a, s) in f["by_kind"].items())
    lines = [f"soak {r['swarm']}: {r['robots']} robots, {r['duration_s']:g} s realtime, {r['ticks']} ticks: "
             f"{r['verdict'].upper()}",
             f"  faults          {f['applied']} applied, {f['survived']} survived ({kinds}; applied/survived)"]
    for s in f["steps"]:
        rec = s.get("recovered_s")
        state = ("not applied" if not s.get("applied") else
                 f"back in {rec:.2f} s" if s.get("survived") else "NOT BACK")
        lines.append(f"    {s['planned_at_s']:7.1f} s  {s['what']:<48} {state}")
    w = r["world_saw"]
    unlogged = (f" (and {w['robot_lost_unlogged']} announced while the router was down, implied by returns)"
                if w["robot_lost_unlogged"] else "")
    lines.append(f"  world saw       {w['robot_lost']} losses{unlogged}, {w['robot_alive']} returns, "
                 f"{w['robot_ready']} processes taking a slot")
    for o in r["router_outages"]:
        lines.append(f"  router restart  down {o['down_s']:.2f} s, {o['gap_ticks']} world states missing from the log")
    m = r["messages"]
    lines.append(f"  messages        {m['lost']} published and not in the log, {m['lost_unexplained']} of them "
                 "unexplained")
    for row in m["rows"]:
        if row["explanation"] == "exact" and row["process"] != "world":
            continue
        pub = "-" if row["published"] is None else str(row["published"])
        lines.append(f"    {row['process']:<22} {row['key']:<16} published {pub:>8}  logged {row['logged']:>8}  "
                     f"{row['explanation']}")
    exact = sum(1 for row in m["rows"] if row["explanation"] == "exact" and row["process"] != "world")
    lines.append(f"    (and {exact} more processes whose counts match the log exactly)")
    for role, x in r["resources"].items():
        h = x.get("rss_second_half")
        half = ("RSS second half not measured (too few samples)" if h is None else
                f"RSS second half {h['growth']:+.2%} ({h['from_s']:.0f}-{h['to_s']:.0f} s, "
                f"{h['slope_kb_per_s']:+.2f} kB/s on {h['mean_rss_kb'] / 1024:.1f} MiB, "
                f"{h['growth_per_10min']:+.2%} per 10 min; limit {h['limit']:.0%})")
        lines.append(f"  {role:<15} {half}")
        lines.append(f"  {'':<15} RSS {x['start']['rss_kb'] / 1024:.1f} MiB at {x['start']['t_s']:.0f} s -> "
                     f"{x['end']['rss_kb'] / 1024:.1f} MiB at {x['end']['t_s']:.0f} s ({x['rss_growth']:+.1%}, "
                     f"informational; {x['first']['rss_kb'] / 1024:.1f} at {x['first']['t_s']:.0f} s, "
                     f"max {x['rss_max_kb'] / 1024:.1f}), fds {x['start']['fds']} -> "
                     f"{x['end']['fds']} ({x['fd_growth']:+.1%})"
                     + (f", {x['processes']} processes" if x["processes"] > 1 else ""))
    la = r["load_average"]
    if la["start"]:
        lines.append(f"  load average    {la['start'][0]:.2f} at the start, {la['end'][0]:.2f} at the end, "
                     f"max {la['max_1min']:.2f} (1 min)")
    lines.append(f"  left over       {'nothing' if not r['leftovers'] else '; '.join(r['leftovers'])}")
    c = r["convergence"]
    if c:
        def fig(v, fmt):
            return "none" if v is None else format(v, fmt)
        lines.append(f"  final errors    radial {fig(c['radial_error_max_m'], '.4f')} m, spacing "
                     f"{fig(c['spacing_error_max_rad'], '.4f')} rad, min distance {fig(c['min_pair_distance_m'], '.2f')} m, "
                     f"order violations {c['order_violations']}")
    for text in r["failures"]:
        lines.append(f"  FAILED: {text}")
    lines.append(f"  log             {r['log']}")
    return "\n".join(lines)
