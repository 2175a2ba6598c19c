"""`zenform sweep STUDY.toml`: run a study's points, append their results, print the table and
draw the figures. Bad input is refused in one line before any point runs (exit code 2);
Ctrl-C stops cleanly (exit code 130) and keeps every finished point."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..args import integer

__all__ = ["cmd_sweep", "register"]


def register(sub) -> None:
    """Add the `sweep` verb to the `zenform` parser."""
    p = sub.add_parser("sweep", help="a study: a scenario swept over axes (seeds, N, gains, faults), "
                       "with its table and figures")
    p.add_argument("study", help="study TOML file (see docs/studies.md)")
    p.add_argument("--out", metavar="DIR", help="results and figures (default runs/studies/<study>/)")
    p.add_argument("--executor", choices=("exact", "fast", "processes"),
                   help="override the study's executor: exact (world and law in one process, as a real run), "
                        "fast (vectorised over robots and points), processes (a real zenform run per point)")
    p.add_argument("--jobs", "-j", type=integer(1), metavar="N",
                   help="points in parallel on this machine (default: every core)")
    p.add_argument("--dask", metavar="ADDR", help="run the points on a Dask cluster, e.g. tcp://scheduler:8786 "
                   "(pip install 'zenform[dask]')")
    p.add_argument("--fresh", action="store_true", help="discard earlier results instead of resuming")
    p.add_argument("--no-figures", action="store_true", help="the table only")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no table")
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    """Check everything, run the points not yet done, then the table and the figures."""
    from .runner import check_dask_address, load_results, run_points
    from .spec import load_study

    dask = check_dask_address(args.dask) if args.dask else None
    study = load_study(args.study, args.executor)
    if dask and study.executor == "processes":
        from protocol.errors import BadInput

        raise BadInput("--dask: the processes executor runs real swarms here, one at a time")
    out = Path(args.out) if args.out else Path("runs") / "studies" / Path(args.study).stem
    jobs = args.jobs or os.cpu_count() or 1
    say = (lambda s: None) if args.quiet else (lambda s: print(s, flush=True))
    say(f"{study.name}: {len(study.points)} points, executor {study.executor}"
        + (f" on {dask}" if dask else f", {jobs} job{'s' if jobs > 1 else ''}") + f"; results in {out}/")
    try:
        ran, before = run_points(study, out, executor=study.executor, jobs=jobs, dask=dask, fresh=args.fresh,
                                 progress=sys.stdout.isatty() and not args.quiet)
    except KeyboardInterrupt:
        kept = len(load_results(out, study))
        print(f"zenform sweep: interrupted; {kept} of {len(study.points)} points kept in {out}/results.csv "
              "(run again to resume)", file=sys.stderr, flush=True)
        return 130
    if before:
        say(f"{before} points were already done (resumed), {ran} run now")
    rows = load_results(out, study)
    if not args.quiet:
        from .figures import format_table

        print(format_table(study, rows))
    if not args.no_figures and study.figures:
        from .figures import draw_figures

        for path, facts in draw_figures(study, rows, out):
            extra = ""
            for fit in facts.get("fits", []):
                extra += f"  fitted exponent {fit['exponent']:.3f}"
            if "boundary" in facts:
                kd = [f"{b['last_stable_k_delay'] or 0:.3f}-{b['k_delay']:.3f} (k = {b['k']:g})"
                      for b in facts["boundary"]]
                extra += "  stable up to / diverged from k·delay " + (", ".join(kd) if kd else "never")
            say(f"figure {path}{extra}")
    return 0
