"""`zenform info`: what a log holds, and the run's metrics recomputed from the log alone.

Several files of one run (a split recording, a recorder restarted mid-run, a world
resumed) are described as one run, with each file and each seam (`zenform.logs.multi`);
what the publishers say they sent is set against what the files hold.
"""

from __future__ import annotations

from collections import Counter

from protocol import EventKind, payload_as
from protocol.events import DeadlineMiss, RejectedMessage
from world.model.metrics import Metrics
from zenform.summary import robot_model_summary, robots_word

from .reader import RunLog


def recompute_summary(run: RunLog) -> dict:
    """The run summary's keys, from the logged world states and events only.

    The metrics are recomputed with the world's own Metrics over the logged states;
    counts come from the events (each deadline_miss / rejected_message event carries
    how many it stands for). `wall_time_s` is the span of the logged world states.
    A robot model other than points adds `robot_model`: its name and limits, from the
    run_start scenario (`zenform.summary.robot_model_of`), and for a double integrator the
    inner gain below which its linearised loop is unstable (`world.model.theory`, at the tick).
    """
    sc = run.scenario()
    metrics = Metrics(sc.radii_m, sc.gaps_rad)
    for state in run.states:
        metrics.record(state.tick / sc.tick_hz, state.pos, state.target[:2], state.present)
    m = metrics.summary()
    ticks = run.states[-1].tick if run.states else 0
    wall = (run.state_log_ns[-1] - run.state_log_ns[0]) * 1e-9 if len(run.state_log_ns) > 1 else 0.0
    out = {
        "scenario": sc.name, "robots": run.robots, "ticks": ticks, "sim_time_s": ticks / sc.tick_hz,
        "radial_error_max_m": m["radial_error_max_m"], "spacing_error_max_rad": m["spacing_error_max_rad"],
        "min_pair_distance_m": m["min_pair_distance_m"],
        "initial_min_pair_distance_m": m["initial_min_pair_distance_m"],
        "order_violations": m["order_violations"], "convergence_time_s": m["convergence_time_s"],
        "deadline_misses": _count(run, EventKind.DEADLINE_MISS, DeadlineMiss),
        "rejected_messages": _count(run, EventKind.REJECTED_MESSAGE, RejectedMessage),
        "wall_time_s": round(wall, 3), "log_path": str(run.path),
    }
    model = robot_model_summary(sc)
    if model is not None:
        out["robot_model"] = model
    return out


def _count(run: RunLog, kind: EventKind, payload: type[DeadlineMiss | RejectedMessage]) -> int:
    return sum(payload_as(e, payload).count for e in run.events_of(kind))


def describe(run: RunLog) -> dict:
    """Everything `zenform info` reports, as one JSON-able dict."""
    starts = [t for t in run.first_log_ns.values()]
    ends = [t for t in run.last_log_ns.values()]
    duration = (max(ends) - min(starts)) * 1e-9 if starts else 0.0
    channels = []
    for topic in run.topics:
        span = (run.last_log_ns[topic] - run.first_log_ns[topic]) * 1e-9
        n = run.counts[topic]
        channels.append({"topic": topic, "messages": n, "rate_hz": round((n - 1) / span, 3) if span > 0 else None})
    events = Counter(e.kind for e in run.events)
    out = {
        "path": str(run.path), "complete": run.complete, "swarm": run.swarm, "duration_s": round(duration, 3),
        "robots": run.robots, "messages": sum(run.counts.values()), "channels": channels,
        "events": dict(sorted(events.items())), "undecodable_messages": run.undecodable,
    }
    if run.files:
        from .multi import reconcile

        out["paths"] = [str(f.path) for f in run.files]
        out["files"] = [f.as_dict() for f in run.files]
        out["seams"] = [s.as_dict() for s in run.seams]
        out["published_vs_recorded"] = reconcile(run)
    out["summary"] = recompute_summary(run) if run.scenario_dict is not None else None
    law = run.law()
    if law is not None:
        failures, unexited = run.law_failure_tally()
        out["law"] = {**law, "failures": failures, "unexited": unexited}
    return out


def format_info(info: dict) -> str:
    """`describe(run)` as the lines `zenform info` prints (with the recomputed summary, when the log names its scenario)."""
    paths = info.get("paths") or [info["path"]]
    if len(paths) > 1:
        head = " + ".join(paths) + f"  (one run, {len(paths)} files)"
    else:
        head = f"{info['path']}{'' if info['complete'] else '  (truncated: no summary section; read by linear scan)'}"
    lines = [
        head,
        f"  swarm {info['swarm']}, {robots_word(info['robots'])}, {info['messages']} messages over "
        f"{info['duration_s']:.2f} s",
        "  channels:",
    ]
    width = max((len(c["topic"]) for c in info["channels"]), default=10)
    for c in info["channels"]:
        rate = "" if c["rate_hz"] is None else f"{c['rate_hz']:9.1f} Hz"
        lines.append(f"    {c['topic']:<{width}}  {c['messages']:8d}  {rate}")
    lines.append("  events: " + (", ".join(f"{k} {v}" for k, v in info["events"].items()) or "none"))
    law = info.get("law")
    if law is not None:
        version = f" ({law['distribution']} {law['version']})" if "version" in law else ""
        failures = ", ".join(f"{k} {v}" for k, v in sorted(law["failures"].items())) or "none"
        unexited = law.get("unexited", 0)
        source = "robot_exit" + (f"; for {unexited} robot process(es) without one, their last announcement"
                                 if unexited else "")
        lines.append(f"  law: {law['law']}{version}; its failures ({source}): {failures}")
    if info["undecodable_messages"]:
        lines.append(f"  undecodable messages kept as recorded: {info['undecodable_messages']}")
    lines.extend(_files_and_seams(info))
    lines.extend(_published_vs_recorded(info.get("published_vs_recorded")))
    s = info["summary"]
    if s is None:
        lines.append("  no run_start event (nor the scenario in the recorder's metadata): metrics cannot be recomputed")
    else:
        from ..summary import format_summary

        lines.append("  metrics recomputed from the log:")
        lines.extend("    " + line for line in format_summary(s).splitlines())
    return "\n".join(lines)


def _files_and_seams(info: dict) -> list[str]:
    files, seams = info.get("files") or [], info.get("seams") or []
    lines = []
    if len(files) > 1:
        lines.append("  files, in run order:")
        for f in files:
            ticks = "no world states" if f["first_tick"] is None else f"ticks {f['first_tick']}-{f['last_tick']}"
            state = "complete" if f["complete"] else "truncated"
            how = ", recorder stopped cleanly" if f["closed_cleanly"] else ""
            lines.append(f"    {f['path']}  ({state}{how}): {ticks}, {f['messages']} messages")
    if seams:
        from .multi import Seam

        for i, seam in enumerate(seams, 1):
            lines.append(f"  seam {i}: {Seam(**seam).describe()}")
    return lines


def _published_vs_recorded(rec: dict | None) -> list[str]:
    if rec is None:
        return []
    parts = []
    for kind, c in rec["world"].items():
        if kind == "sense" and not rec["sensing_recorded"]:
            parts.append(f"sense {c['published']} (not recorded: --skip-sensing)")
            continue
        parts.append(f"{kind} {c['recorded']}/{c['published']}" + (f" ({c['missing']} missing)" if c["missing"] else ""))
    robots = rec["robots_cmd"]
    if robots:
        pub = sum(r["published"] for r in robots.values())
        got = sum(r["recorded"] for r in robots.values())
        unknown = [rid for rid, r in robots.items() if not r["complete"]]
        parts.append(f"cmd {got}/{pub} from {len(robots)} robots' robot_exit"
                     + (f" ({pub - got} missing)" if pub != got else "")
                     + (f"; robots {', '.join(unknown)} died without one" if unknown else ""))
    return ["  recorded/published (run_end, robot_exit): " + ", ".join(parts)]
