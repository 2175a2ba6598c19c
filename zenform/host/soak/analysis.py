"""The soak's log, accounted for (`analyse`): every process's published count against what the
MCAP log holds, every difference explained or a failure; the faults and whether the swarm came
back after each; memory (memory.py), leftovers and the final errors."""

from __future__ import annotations

import math
import time
from array import array
from bisect import bisect_right
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import memory
from .plan import (
    FREEZE_MARGIN_TICKS,
    KINDS,
    OUTAGE_MARGIN_TICKS,
    PROCESS_STEPS,
    RECONNECT_S,
    RECOVERY_LIMIT_S,
    ChaosStep,
)

if TYPE_CHECKING:
    from .run import SoakRecord

@dataclass
class _LogTally:
    """What the MCAP log holds, as the accounting needs it."""

    counts: Counter = field(default_factory=Counter)  # per topic
    state_ticks: array = field(default_factory=lambda: array("q"))
    state_log_ns: array = field(default_factory=lambda: array("q"))
    sense_ticks: dict[int, array] = field(default_factory=dict)
    inc_ticks: dict[str, array] = field(default_factory=dict)  # robot incarnation -> its command ticks
    inc_slot: dict[str, int] = field(default_factory=dict)
    babble_inc: Counter = field(default_factory=Counter)  # babbler incarnation -> its commands
    babble_inc_span: dict[str, list[int]] = field(default_factory=dict)  # log times, first and last
    garbage: dict[int, array] = field(default_factory=dict)  # slot -> log times of bad bytes on its cmd
    events: list = field(default_factory=list)
    other_topics: Counter = field(default_factory=Counter)


def _tally(paths: list[Path], keys, robots: int, tick_hz: float) -> _LogTally:
    from protocol import Cmd, Event, ProtocolError

    from ...logs.multi import iter_messages

    t = _LogTally()
    ns = keys.ns + "/"
    per_tick_ns = 1e9 / tick_hz
    for m in iter_messages(paths):
        t.counts[m.topic] += 1
        if not m.topic.startswith(ns):
            continue
        rest = m.topic[len(ns):]
        if rest == "world/state":
            t.state_ticks.append(round(m.publish_time_ns / per_tick_ns))
            t.state_log_ns.append(m.log_time_ns)
        elif rest == "events":
            try:
                t.events.append(Event.decode(m.data))
            except ProtocolError:
                t.other_topics["events (undecodable)"] += 1
        elif rest.startswith("robot/"):
            parts = rest.split("/")
            if len(parts) != 3 or not parts[1].isdigit():
                t.other_topics[m.topic] += 1
                continue
            rid, leaf = int(parts[1]), parts[2]
            if leaf == "sense":
                t.sense_ticks.setdefault(rid, array("q")).append(round(m.publish_time_ns / per_tick_ns))
            elif leaf == "cmd":
                try:
                    cmd = Cmd.decode(m.data)
                except ProtocolError:
                    t.garbage.setdefault(rid, array("q")).append(m.log_time_ns)
                    continue
                if cmd.inc.startswith("babbler-"):
                    t.babble_inc[cmd.inc] += 1
                    span = t.babble_inc_span.setdefault(cmd.inc, [m.log_time_ns, m.log_time_ns])
                    span[0], span[1] = min(span[0], m.log_time_ns), max(span[1], m.log_time_ns)
                else:
                    t.inc_ticks.setdefault(cmd.inc, array("q")).append(cmd.tick)
                    t.inc_slot.setdefault(cmd.inc, rid)
        # goals, and anything else: counted per topic only
    return t


def _runs(ticks: list[int]) -> list[tuple[int, int]]:
    """Sorted ticks as (first, last) runs of consecutive ones."""
    out: list[tuple[int, int]] = []
    for k in ticks:
        if out and k == out[-1][1] + 1:
            out[-1] = (out[-1][0], k)
        else:
            out.append((k, k))
    return out


def analyse(rec: SoakRecord, log_path: Path, scenario, steps: list[ChaosStep],
            files: list[Path] | None = None) -> dict:
    """The report: the log read against what the soak did and what every process said it sent.
    `files`: the recording's files in order (its split parts), `[log_path]` by default."""
    from protocol import Keys

    from ...logs.reader import is_complete

    keys = Keys(rec.swarm)
    n, hz = scenario.count, scenario.tick_hz
    files = files or [log_path]
    t = _tally(files, keys, n, hz)
    failures: list[str] = []
    open_files = [f for f in files if not is_complete(f)]
    complete = not open_files  # the recorder is stopped last but the world and router: nothing cut
    if not complete:
        failures.append(f"{open_files[0]} has no summary section: the recorder did not close it")
    ev_by_kind: defaultdict[str, list] = defaultdict(list)
    for ev in t.events:
        ev_by_kind[ev.kind].append(ev)
    run_end = next((e for e in ev_by_kind["run_end"] if e.source == "world"), None)
    if run_end is None:
        failures.append("the log holds no run_end event")
    published = dict(run_end.data.get("published", {})) if run_end else {}
    ticks = int(run_end.data["summary"]["ticks"]) if run_end else (max(t.state_ticks) if t.state_ticks else 0)
    rows: list[dict] = []

    def row(process: str, key: str, pub: int | None, logged: int, explanation: str, ok: bool,
            unexplained: int | None = None) -> None:
        diff = None if pub is None else pub - logged
        rows.append({"process": process, "key": key, "published": pub, "logged": logged, "difference": diff,
                     "explanation": explanation, "ok": ok,
                     "unexplained": 0 if ok else (abs(diff or 0) if unexplained is None else unexplained)})
        if not ok:
            failures.append(f"{process} {key}: published {pub}, logged {logged}: {explanation}")

    # The router's outages, as the log shows them: runs of world-state ticks missing.
    state_ticks = sorted(t.state_ticks)
    logged_states = Counter(state_ticks)
    doubled = sum(c - 1 for c in logged_states.values() if c > 1)
    missing = sorted(set(range(ticks + 1)) - set(logged_states))
    outages = rec.outages
    gaps: list[dict[str, Any]] = []
    order = sorted(range(len(t.state_ticks)), key=lambda i: t.state_ticks[i])
    by_tick_log = {t.state_ticks[i]: t.state_log_ns[i] for i in order}
    for first, last in _runs(missing):
        before = by_tick_log.get(first - 1)
        after = by_tick_log.get(last + 1)
        lo = (before or 0) * 1e-9
        hi = (after or 2**62) * 1e-9
        hit = [o for o in outages if lo <= o["up_wall"] + RECONNECT_S and o["killed_wall"] - 1.0 <= hi]
        gaps.append({"ticks": [first, last], "count": last - first + 1,
                     "outage_step": hit[0]["step"] if hit else None, "log_span": [lo, min(hi, 2**61 * 1e-9)]})
    gap_ticks = sum(g["count"] for g in gaps)
    unexplained_gaps = [g for g in gaps if g["outage_step"] is None]
    for g in unexplained_gaps:  # what the soak's own session saw then: whose link to the router went?
        lo, hi = g["log_span"]
        gone = sorted({k for w, k, alive in rec.liveliness if not alive and lo - 2.0 <= w <= hi + 1.0})
        g["tokens_gone"] = gone
        # The recorder's memory around it: a backlog (its FIFO in Zenoh filling) shows as a jump.
        near = [x for x in rec.samples.get("recorder", []) if lo - 30.0 <= rec.t0_wall + x["t_s"] <= hi + 10.0]
        g["recorder_rss_kb"] = [[x["t_s"], x["rss_kb"]] for x in near]
    ws_pub = published.get("world_state")
    row("world", "world/state", ws_pub, len(state_ticks),
        (f"{gap_ticks} ticks missing, all while the router was down ({len(gaps)} gaps)" if gaps and not unexplained_gaps
         else "exact" if not gaps and not doubled else
         f"{doubled} doubled; ticks missing with no router outage: "
         + "; ".join(f"{g['ticks'][0]}-{g['ticks'][1]} (liveliness tokens gone then: "
                     f"{', '.join(g['tokens_gone']) or 'none'}{_rss_note(g['recorder_rss_kb'])})"
                     for g in unexplained_gaps)),
        ws_pub == len(state_ticks) + gap_ticks and not doubled and not unexplained_gaps if ws_pub is not None
        else False, unexplained=doubled + sum(g["count"] for g in unexplained_gaps) if ws_pub is not None else None)
    # Sensing and goals: the world counts what it sent, and what the recorder missed of it went out
    # in the ticks whose state it missed too: at most one sensing message a robot a tick (no
    # duplicate fault, and no delay near an outage, in a soak), and one goal for each robot
    # returning.
    for kind, what in (("sense", "sense"), ("goal", "goal")):
        logged = sum(c for topic, c in t.counts.items() if topic.startswith(keys.ns + "/robot/")
                     and topic.endswith("/" + what))
        pub = published.get(kind)
        if pub is None:
            row("world", f"robot/*/{what}", None, logged, "no count in run_end", False)
            continue
        diff = pub - logged
        bound = n * gap_ticks if kind == "sense" else n * len(gaps)
        if diff == 0:
            row("world", f"robot/*/{what}", pub, logged, "exact", True)
        elif 0 < diff <= bound and gaps:
            row("world", f"robot/*/{what}", pub, logged,
                f"published while the router was down (at most {bound} could be)", True)
        else:
            row("world", f"robot/*/{what}", pub, logged,
                f"unexplained ({'more logged than published' if diff < 0 else f'bound {bound}'})", False)
    world_events = sum(1 for e in t.events if e.source == "world")
    pub = published.get("event")
    if pub is not None:
        diff = pub - world_events
        # In an outage the world loses sight of every robot and sees it come back (a robot_lost and
        # a robot_alive each), and may announce rejections (20 a second at most) and a deadline miss.
        bound = sum(2 * n + 1 + math.ceil(20 * g["count"] / hz) for g in gaps)
        if diff == 0:
            row("world", "events", pub, world_events, "exact", True)
        elif 0 < diff <= bound and gaps:
            row("world", "events", pub, world_events, f"published while the router was down (at most {bound})", True)
        else:
            row("world", "events", pub, world_events, f"unexplained (bound {bound})", False)
    else:
        row("world", "events", None, world_events, "no count in run_end", False)

    # Robots: each incarnation (robot_ready names them in order), its commands in the log, and the
    # count its process announced when it stopped (robot_exit; none after a SIGKILL).
    ready: defaultdict[int, list[tuple[str, int]]] = defaultdict(list)
    for ev in ev_by_kind["robot_ready"]:
        if ev.robot is not None and isinstance(ev.data.get("inc"), str):
            ready[ev.robot].append((ev.data["inc"], ev.t_ns))
    exits: defaultdict[int, list] = defaultdict(list)
    for ev in ev_by_kind["robot_exit"]:
        if ev.robot is not None:
            exits[ev.robot].append(ev)
    kills_done: Counter[int] = Counter({int(rid): n for rid, n in rec.killed.items()})  # (str keys: read back)
    windows = _fault_windows(ev_by_kind, hz)
    freezes: defaultdict[int, list[tuple[int, int]]] = defaultdict(list)
    for w in windows.values():
        if w["kind"] == "freeze":
            for r in w["robots"]:
                freezes[r].append((w["start_tick"], w["end_tick"] if w["end_tick"] is not None else ticks))
    for rid in range(n):
        incs = [inc for inc, _ in ready[rid]]
        ex = exits[rid]
        if len(ex) > len(incs):
            row(f"robot-{rid}", f"robot/{rid}/cmd", sum(e.data["published"]["cmd"] for e in ex), 0,
                f"{len(ex)} robot_exit events for {len(incs)} processes that took the slot", False)
            continue
        exited = dict(zip(incs[len(incs) - len(ex):], ex, strict=True))
        replaced = incs[:len(incs) - len(ex)]
        if len(replaced) > kills_done[rid]:
            failures.append(f"robot-{rid}: {len(replaced)} processes ended without robot_exit, "
                            f"{kills_done[rid]} were killed by the soak")
        for inc, (_inc, ready_ns) in zip(incs, ready[rid], strict=True):
            logged_ticks = t.inc_ticks.get(inc, array("q"))
            logged = len(logged_ticks)
            process = f"robot-{rid} ({inc})"
            if inc in replaced:
                row(process, f"robot/{rid}/cmd", None, logged, "SIGKILLed by the soak: it sent no robot_exit", True)
                continue
            pub = int(exited[inc].data["published"]["cmd"])
            diff = pub - logged
            if diff == 0:
                row(process, f"robot/{rid}/cmd", pub, logged, "exact", True)
                continue
            # Commands computed (and counted) but never delivered. A frozen process's last ones: its
            # link was closed while it was stopped; each answers a sensing message the log holds (the
            # router was up), of a tick around the freeze, with no command of this process in the
            # log. And those put while the router was down, or before every client was back on the
            # new one: at most one a tick, in the ticks around the outage where the log has none of
            # this process's commands (a loaded robot answers late, so the window reaches back).
            frozen = [(a, b) for a, b in freezes[rid] if b * 1e9 / hz >= ready_ns]
            answered = set(logged_ticks)
            life = (min(logged_ticks), max(logged_ticks)) if logged_ticks else (0, -1)
            down = [(max(life[0], g["ticks"][0] - OUTAGE_MARGIN_TICKS), g["ticks"][1] + OUTAGE_MARGIN_TICKS)
                    for g in gaps if g["outage_step"] is not None and g["ticks"][1] >= life[0]]
            in_freeze = _unanswered(t.sense_ticks.get(rid, array("q")), answered, frozen)
            in_outage = {k for a, b in down for k in range(a, b + 1) if k not in answered}
            unanswered = in_freeze | in_outage
            why = " and ".join(x for x in (
                f"frozen ({len(in_freeze)} unanswered sensings around {len(frozen)} freeze(s))" if in_freeze else "",
                f"the router was down ({len(in_outage)} ticks without its command around {len(down)} restart(s))"
                if in_outage else "") if x) or "neither frozen nor cut off by a router restart"
            if 0 < diff <= len(unanswered):
                row(process, f"robot/{rid}/cmd", pub, logged, f"never delivered: {why}", True)
            else:
                row(process, f"robot/{rid}/cmd", pub, logged, f"unexplained ({why})", False)
    stray = sorted(inc for inc in t.inc_ticks if inc not in {i for r in ready.values() for i, _ in r})
    for inc in stray:
        row(f"unknown ({inc})", f"robot/{t.inc_slot[inc]}/cmd", None, len(t.inc_ticks[inc]),
            "commands of a process the world never granted the slot", False)

    # Babblers: garbage on their own slot's key, well-formed commands with their own incarnation on
    # every other key; each says how many it sent in its log.
    babblers = sorted(rec.babblers, key=lambda b: b["started"])
    claimed: set[str] = set()
    garbage_claimed = 0
    for b in babblers:
        lo, hi = b["started"] * 1e9, ((b["stopped"] or time.time()) + 2.0) * 1e9
        incs = [inc for inc, (a, z) in t.babble_inc_span.items() if inc not in claimed and lo <= a and z <= hi]
        claimed.update(incs)
        bad = sum(1 for x in t.garbage.get(b["slot"], ()) if lo <= x <= hi)
        garbage_claimed += bad
        logged = sum(t.babble_inc[i] for i in incs) + bad
        pub = b.get("published")
        process = f"babbler-{b['slot']}"
        if pub is None and logged == 0:
            row(process, "robot/*/cmd", 0, 0, "stopped before it began (no count in its log, none of its "
                "messages in the log)", True)
        elif pub is None:
            row(process, "robot/*/cmd", None, logged, "it left no count in its log", False)
        else:
            row(process, "robot/*/cmd", pub, logged, "exact" if pub == logged else "unexplained", pub == logged)
    loose = sum(c for inc, c in t.babble_inc.items() if inc not in claimed)
    loose += sum(len(v) for v in t.garbage.values()) - garbage_claimed
    if loose:
        row("unknown", "robot/*/cmd", None, loose, "bad or babbling commands no babbler of the soak sent", False)
    unrecorded = sum(int(e.data.get("total", 0)) for e in ev_by_kind["unrecorded_messages"])
    if unrecorded:
        failures.append(f"the recorder left {unrecorded} messages out (flood budget)")
    if t.other_topics:
        failures.append(f"unexpected topics or messages in the log: {dict(t.other_topics)}")

    # Faults: what each step did, whether the swarm came back.
    cmd_ticks: defaultdict[int, list[int]] = defaultdict(list)
    for inc, tk in t.inc_ticks.items():
        cmd_ticks[t.inc_slot[inc]].extend(tk)
    for v in cmd_ticks.values():
        v.sort()
    faults_out = []
    by_step = {a["step"]: a for a in rec.applied}
    for i, step in enumerate(steps):
        a = by_step.get(i)
        entry: dict[str, Any] = {"step": i, "kind": step.kind, "planned_at_s": step.at_s, "what": step.describe()}
        if a is None:
            entry.update(applied=False, survived=False)
            failures.append(f"chaos step {i} ({step.describe()}) was not applied")
            faults_out.append(entry)
            continue
        entry["applied"] = True
        entry["accepted"] = a.get("accepted")
        if step.kind == "router":
            o = next((o for o in rec.outages if o["step"] == i), None)
            gap = next((g for g in gaps if g["outage_step"] == i), None)
            end_tick = gap["ticks"][1] + 1 if gap else _tick_at_wall(o["up_wall"] if o else 0.0, by_tick_log, hz)
            entry.update(down_s=o["down_s"] if o else None, lost_ticks=gap["count"] if gap else 0)
        else:
            idx = a["indices"]
            ws = [windows.get(j) for j in idx]
            if any(w is None for w in ws):
                entry.update(survived=False, note="a fault window has no fault_start in the log")
                failures.append(f"chaos step {i} ({step.describe()}): no fault_start in the log")
                faults_out.append(entry)
                continue
            end_tick = max((w["end_tick"] if w["end_tick"] is not None else w["start_tick"]) for w in ws)  # type: ignore[index]
            entry["window_ticks"] = [min(w["start_tick"] for w in ws), end_tick]  # type: ignore[index]
            if step.kind in PROCESS_STEPS:
                edges = ["fault_start", "fault_end"] if step.kind in ("freeze", "babble") else ["fault_start"]
                entry["carried_out"] = all(rec.carried_out.get(str(j)) == edges for j in idx)
                if not entry["carried_out"]:
                    failures.append(f"chaos step {i} ({step.describe()}) was not carried out on the processes")
        back = []
        for rid in range(n):
            ticks_r = cmd_ticks.get(rid, [])
            j = bisect_right(ticks_r, end_tick)
            back.append(ticks_r[j] if j < len(ticks_r) else None)
        if any(b is None for b in back):
            entry.update(survived=False, recovered_s=None)
        else:
            rs = (max(b for b in back if b is not None) - end_tick) / hz
            entry.update(recovered_s=round(rs, 2), survived=rs <= RECOVERY_LIMIT_S)
        if not entry["survived"]:
            failures.append(f"chaos step {i} ({step.describe()}): the swarm did not answer again within "
                            f"{RECOVERY_LIMIT_S:g} s of its end")
        faults_out.append(entry)

    losses = [{"t_s": round(e.t_ns * 1e-9, 2), "robot": e.robot, "kind": e.kind,
               "reason": e.data.get("reason", "liveliness")} for e in t.events
              if e.source == "world" and e.kind in ("robot_lost", "robot_alive")]
    # The world announces a robot's loss and return alternately; a return with no loss logged
    # before it is a loss announced while the router was down (it never reached the recorder).
    unlogged_losses = 0
    last_kind: dict[int, str] = {}
    for x in losses:
        if x["kind"] == "robot_alive" and last_kind.get(x["robot"], "robot_alive") == "robot_alive":
            unlogged_losses += 1
        last_kind[x["robot"]] = x["kind"]
    resources, memory_failures = memory.resources(rec.samples, scenario.duration_s)
    failures.extend(memory_failures)
    for text in rec.leftovers:
        failures.append(f"left over: {text}")
    for text in rec.unexpected_exits:
        failures.append(f"a robot died on its own: {text}")
    for text in rec.errors:
        failures.append(text)
    for p in rec.left_pending:
        failures.append(f"a process fault was never carried out: {p}")
    summary = rec.summary or (run_end.data.get("summary") if run_end else None)
    convergence = None if summary is None else {k: summary.get(k) for k in (
        "radial_error_max_m", "spacing_error_max_rad", "min_pair_distance_m", "order_violations",
        "convergence_time_s", "deadline_misses", "rejected_messages", "robots_lost", "divergence_events")}
    kinds_applied = Counter(f["kind"] for f in faults_out if f.get("applied"))
    kinds_survived = Counter(f["kind"] for f in faults_out if f.get("survived"))
    loads = [x[1] for x in rec.load]
    return {
        "verdict": "pass" if not failures else "fail",
        "failures": failures,
        "swarm": rec.swarm, "robots": n, "duration_s": scenario.duration_s, "ticks": ticks,
        "log": str(log_path), "log_files": [str(f) for f in files], "log_complete": complete,
        "faults": {"applied": sum(kinds_applied.values()), "survived": sum(kinds_survived.values()),
                   "by_kind": {k: [kinds_applied[k], kinds_survived[k]] for k in KINDS if kinds_applied[k]},
                   "steps": faults_out},
        "world_saw": {"robot_lost": sum(1 for x in losses if x["kind"] == "robot_lost"),
                      "robot_lost_unlogged": unlogged_losses,
                      "robot_alive": sum(1 for x in losses if x["kind"] == "robot_alive"),
                      "robot_ready": len(ev_by_kind["robot_ready"]),
                      "events": losses},
        "router_outages": [{**o, "gap_ticks": next((g["count"] for g in gaps if g["outage_step"] == o["step"]), 0)}
                           for o in rec.outages],
        "messages": {"rows": rows, "log_topics": dict(t.counts),
                     "lost": sum(r["difference"] for r in rows if r["difference"]),
                     "lost_unexplained": sum(r["unexplained"] for r in rows)},
        "resources": resources,
        "load_average": {"start": rec.load[0][1:] if rec.load else None, "end": rec.load[-1][1:] if rec.load else None,
                         "max_1min": max(loads) if loads else None},
        "leftovers": rec.leftovers,
        "convergence": convergence,
    }


def _unanswered(sense_ticks, answered: set[int], windows: list[tuple[int, int]]) -> set[int]:
    """The ticks of sensing messages in (or within FREEZE_MARGIN_TICKS of) the windows that have no
    command in `answered`."""
    return {k for k in sense_ticks if k not in answered
            and any(a - FREEZE_MARGIN_TICKS <= k <= b + FREEZE_MARGIN_TICKS for a, b in windows)}


def _rss_note(samples: list[list]) -> str:
    """The recorder's RSS over the samples around a gap, in a few words."""
    if not samples:
        return ""
    rss = [kb for _t, kb in samples]
    return f"; recorder RSS {rss[0] / 1024:.1f} -> max {max(rss) / 1024:.1f} MiB around it"


def _tick_at_wall(wall_s: float, by_tick_log: dict[int, int], hz: float) -> int:
    """The first logged world-state tick received at or after `wall_s`."""
    later = [k for k, ns in by_tick_log.items() if ns * 1e-9 >= wall_s]
    return min(later) if later else max(by_tick_log, default=0)


def _fault_windows(ev_by_kind, hz: float) -> dict[int, dict]:
    """Fault index -> kind, robots and the ticks its window opened and closed, from the log."""
    out: dict[int, dict] = {}
    for ev in ev_by_kind["fault_start"]:
        idx = ev.data.get("fault")
        if isinstance(idx, int):
            out[idx] = {"kind": ev.data.get("fault_kind"), "robots": list(ev.data.get("robots") or []),
                        "start_tick": round(ev.t_ns * hz / 1e9), "end_tick": None}
    for ev in ev_by_kind["fault_end"]:
        idx = ev.data.get("fault")
        if isinstance(idx, int) and idx in out:
            out[idx]["end_tick"] = round(ev.t_ns * hz / 1e9)
    return out
