"""`zenform plot`: the paper's figures (Figures 3/4 and 6/7) drawn from a run's log alone.

For a robot model with a heading (a unicycle), the trajectory figure also draws each
robot's heading: small arrows at HEADING_ARROWS + 1 points evenly spaced along its path,
and a larger one at its end.

The numbers come from `world.model.metrics`, evaluated on the logged world states exactly as
the world and `zenform info` evaluate them (a robot counts while its body is present),
so a figure and the run summary never disagree. matplotlib is imported inside the
functions that draw: `register` runs for every `zenform` verb, a robot included.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..args import output_dir

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .reader import RunLog

__all__ = ["FIGURES", "RunSeries", "Window", "event_marks", "event_windows", "plot_run", "register",
           "run_series"]

FIGURES = ("trajectories.png", "radial_error.png", "spacing_error.png", "min_distance.png")
DPI = 130
MAX_POINTS = 3000  # samples per drawn line; the metrics themselves use every tick
HEADING_ARROWS = 12  # equal lengths of each path between its heading arrows (a unicycle's)
LEGEND_MAX_ROBOTS = 12  # above this, a colour bar of robot ids instead of legend entries
FAULT_COLOURS = ("tab:orange", "tab:cyan", "tab:olive", "tab:pink", "tab:brown")  # by fault kind
LOST_COLOUR = "0.72"
VIOLATION_COLOUR = "tab:red"
MISS_COLOUR = "tab:purple"


@dataclass(frozen=True)
class Window:
    """A stretch of time to shade on the time plots: a fault, or a robot that was lost."""

    start_s: float
    end_s: float
    label: str
    colour: str
    robot: int | None = None  # the robot that was lost, for a loss


@dataclass
class RunSeries:
    """Everything the figures draw, computed once from a log (times in s, lengths in m)."""

    name: str
    n: int
    t_s: np.ndarray  # (T,)
    pos: np.ndarray  # (T, N, 2), NaN where a body is not present
    target: np.ndarray  # (T, 4): x, y, vx, vy
    radial_m: np.ndarray  # (T, N) |r_i - r_c| - R_i, NaN where not present
    spacing_rad: np.ndarray  # (T, N) alpha_i+ - a*_i, NaN where not present
    min_distance_m: np.ndarray  # (T,), NaN with fewer than two bodies present
    radii_m: np.ndarray  # (N,)
    goal_xy: np.ndarray | None  # (N, 2) slot goals about the final target, None if nobody is left
    goal_curve: np.ndarray | None  # (M, 2) closed curve through the goals
    convergence_time_s: float | None
    windows: list[Window] = field(default_factory=list)
    marks: dict[str, np.ndarray] = field(default_factory=dict)  # label -> event times (s)
    heading_rad: np.ndarray | None = None  # (T, N), NaN where not present; None: a model without one


def plot_run(run: RunLog, out_dir: Path, *, quiet: bool = True) -> list[Path]:
    """Write the run's figures (FIGURES) into out_dir and return their paths, in that order (with a
    bar of the figures on a terminal, unless `quiet`)."""
    from protocol.errors import BadInput

    from ..progress import bar

    series = run_series(run)
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"{out_dir}: cannot create the output directory ({exc.strerror or exc})") from None
    colours = robot_colours(series.n)
    figures = {
        "trajectories.png": _trajectories_figure(series, colours),
        "radial_error.png": _error_figure(
            series, colours, series.radial_m, title="radial error", quantity=r"$|r_i - r_c| - R_i$",
            unit="m", threshold=_radial_threshold(series.radii_m)),
        "spacing_error.png": _error_figure(
            series, colours, series.spacing_rad, title="spacing error", quantity=r"$\alpha_i^+ - \alpha_i^*$",
            unit="rad", threshold=(1e-3, 1e-3, r"$10^{-3}$ rad (convergence)")),
        "min_distance.png": _min_distance_figure(series),
    }
    paths = []
    with bar("plot: figures", len(FIGURES), quiet=quiet) as shown:
        for name in shown.track(FIGURES):
            path = out_dir / name
            try:
                figures[name].savefig(path, dpi=DPI)  # matplotlib draws here: the slow part
            except OSError as exc:
                raise BadInput(f"{path}: cannot write ({exc.strerror or exc})") from None
            paths.append(path)
    return paths


# --- the data ---------------------------------------------------------------------------------
def run_series(run: RunLog) -> RunSeries:
    """The per-tick metrics, goals and fault windows of a run (every tick, not decimated)."""
    from world.model.metrics import min_pair_distance, radial_errors, spacing_errors

    from .reader import LogError

    if not run.states:
        raise LogError(f"{run.path}: no world states in this log: nothing to plot")
    sc = run.scenario()
    n = run.robots
    radii, gaps = np.asarray(sc.radii_m, dtype=float), np.asarray(sc.gaps_rad, dtype=float)
    if radii.shape[0] != n:
        raise LogError(f"{run.path}: the world states hold {n} robots but the scenario has {radii.shape[0]}")
    states = run.states
    t_s = run.times_s()
    pos = run.positions().astype(float)
    target = run.targets().astype(float)
    present = np.stack([np.asarray(s.present, dtype=bool) for s in states])
    radial = np.empty((len(states), n))
    spacing = np.empty((len(states), n))
    d_min = np.empty(len(states))
    for k, s in enumerate(states):
        tpos = target[k, :2]
        radial[k] = radial_errors(s.pos, tpos, radii, present[k])
        spacing[k] = spacing_errors(s.pos, tpos, gaps, present[k])
        d_min[k] = min_pair_distance(s.pos[present[k]])
    d_min[~np.isfinite(d_min)] = np.nan
    pos[~present] = np.nan
    heading = _headings(states, present)
    goal_xy, goal_curve = _goals(pos[-1], target[-1, :2], radii, gaps, sc.formation.kind)
    return RunSeries(
        name=sc.name, n=n, t_s=t_s, pos=pos, target=target, radial_m=radial, spacing_rad=spacing,
        min_distance_m=d_min, radii_m=radii, goal_xy=goal_xy, goal_curve=goal_curve,
        convergence_time_s=_convergence_time(run),
        windows=sorted(event_windows(run.events, float(t_s[-1])) + seam_windows(run), key=lambda w: w.start_s),
        marks=event_marks(run.events), heading_rad=heading)


def _headings(states, present: np.ndarray) -> np.ndarray | None:
    """(T, N) each state's headings, NaN where a state has none or a body is not present; None
    when no state has one (a point model, or a log from before headings)."""
    if all(s.heading is None for s in states):
        return None
    out = np.full(present.shape, np.nan)
    for k, s in enumerate(states):
        if s.heading is not None:
            out[k] = s.heading
    out[~present] = np.nan
    return out


def _goals(final_pos: np.ndarray, target_xy: np.ndarray, radii: np.ndarray, gaps: np.ndarray,
           kind: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Slot goals about the final target, oriented like the final formation.

    Only relative angles are prescribed, so the orientation is taken from the final
    bearing of robot 0 (of the lowest id still present if robot 0 is gone).
    """
    here = np.flatnonzero(np.isfinite(final_pos[:, 0]))
    if here.size == 0:
        return None, None
    ref = int(here[0])
    cum = np.concatenate([[0.0], np.cumsum(gaps)])  # cum[N] = 2π
    bearing = math.atan2(final_pos[ref, 1] - target_xy[1], final_pos[ref, 0] - target_xy[0])
    theta = bearing + cum[:-1] - cum[ref]
    goal = target_xy + radii[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
    if kind == "points":  # a shape given by its corners: straight edges between them
        curve = np.vstack([goal, goal[:1]])
    else:  # r linear in the angle between slots: the circle itself, or the spiral's turn
        th = np.append(theta, theta[0] + cum[-1])
        rr = np.append(radii, radii[0])
        steps = [max(4, math.ceil(math.degrees(g))) for g in gaps]  # a point a degree
        pieces = [np.column_stack([np.linspace(th[i], th[i + 1], steps[i], endpoint=False),
                                   np.linspace(rr[i], rr[i + 1], steps[i], endpoint=False)])
                  for i in range(len(radii))]
        polar = np.vstack([*pieces, [[th[-1], rr[-1]]]])
        curve = target_xy + polar[:, 1:2] * np.column_stack([np.cos(polar[:, 0]), np.sin(polar[:, 0])])
    return goal, curve


def _convergence_time(run: RunLog) -> float | None:
    from protocol import EventKind, payload_as
    from protocol.events import RunEnd

    for ev in run.events_of(EventKind.RUN_END):
        t = payload_as(ev, RunEnd).summary.get("convergence_time_s")
        if isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t):
            return float(t)
    return None


def _fault_of(ev) -> tuple[str | None, str | None]:
    """(fault id, fault kind or None) of an event that names a fault, else (None, None).

    The world's fault events by their typed payload; a kind this build does not know by its
    raw `data["fault"]` and `data["fault_kind"]`, as a newer or older build may name faults."""
    from protocol import EventKind, ProtocolError

    kind = EventKind.of(ev.kind)
    if kind in (EventKind.FAULT_START, EventKind.FAULT_END, EventKind.FAULT_SKIPPED):
        try:
            payload = ev.payload
        except ProtocolError:
            return None, None  # malformed (a RunLog never holds one)
        return repr(payload.fault), getattr(payload, "fault_kind", None) or None
    if kind is None and isinstance(ev.data, dict) and "fault" in ev.data:
        what = ev.data.get("fault_kind")
        return repr(ev.data["fault"]), what if isinstance(what, str) and what else None
    return None, None


def event_windows(events, end_s: float) -> list[Window]:
    """Fault windows (`*_start` … `*_end` sharing a fault index, labelled by its `fault_kind`
    or the kind's prefix) and robot losses (`robot_lost` … `robot_alive`).

    A window never closed lasts to end_s, except an instant fault (a kill, a restart: no end by
    nature), which is a window of zero length, drawn as a line. A fault the world reported as
    `fault_skipped` did not happen and is left out.
    """
    from protocol import EventKind
    from world.scenario.faultplan import INSTANT_KINDS

    faults: dict[str, tuple[float, str]] = {}
    skipped: set[str] = set()
    lost: dict[int, float] = {}
    out: list[tuple[str | None, Window]] = []  # (fault id, window)
    colours: dict[str, str] = {}

    def fault_window(fid: str, t0: float, t1: float, what: str) -> tuple[str, Window]:
        colour = colours.setdefault(what, FAULT_COLOURS[len(colours) % len(FAULT_COLOURS)])
        return fid, Window(t0, t1, f"fault: {what}", colour)

    for ev in sorted(events, key=lambda e: e.t_ns):
        t = ev.t_ns * 1e-9
        fid, what = _fault_of(ev)
        if fid is not None and ev.kind == EventKind.FAULT_SKIPPED:
            skipped.add(fid)
        elif fid is not None and ev.kind.endswith("_start"):
            what = what or ev.kind[: -len("_start")]
            if what in INSTANT_KINDS:
                out.append(fault_window(fid, t, t, what))
            else:
                faults.setdefault(fid, (t, what))
        elif fid is not None and ev.kind.endswith("_end") and fid in faults:
            t0, what = faults.pop(fid)
            out.append(fault_window(fid, t0, t, what))
        elif ev.kind == EventKind.ROBOT_LOST and ev.robot is not None:
            lost.setdefault(ev.robot, t)
        elif ev.kind == EventKind.ROBOT_ALIVE and ev.robot in lost:
            out.append((None, Window(lost.pop(ev.robot), t, "robot lost", LOST_COLOUR, ev.robot)))
    out += [fault_window(fid, t0, end_s, what) for fid, (t0, what) in faults.items()]
    out += [(None, Window(t0, end_s, "robot lost", LOST_COLOUR, rid)) for rid, t0 in lost.items()]
    return sorted((w for fid, w in out if fid not in skipped), key=lambda w: w.start_s)


SEAM_COLOUR = "tab:gray"


def seam_windows(run: RunLog) -> list[Window]:
    """The seams of a run read from several files (`zenform.logs.multi`): the ticks no file
    holds, shaded; a seam that lost nothing (an overlap, a split), and a world resumed, as a line."""
    out = []
    hz = float(run.scenario().tick_hz) if run.scenario_dict is not None else None
    for seam in run.seams:
        if seam.kind == "world":
            if hz is not None and seam.tick_after is not None:
                t = seam.tick_after / hz
                out.append(Window(t, t, "world resumed", "tab:brown"))
            continue
        if seam.kind == "split" or seam.t_before_s is None or seam.t_after_s is None:
            continue
        if seam.lost_ticks:
            out.append(Window(seam.t_before_s, seam.t_after_s, "not recorded (recorder restarted)", SEAM_COLOUR))
        else:
            out.append(Window(seam.t_after_s, seam.t_after_s, "recorder restarted", SEAM_COLOUR))
    return out


def event_marks(events) -> dict[str, np.ndarray]:
    """Times (s) of the instantaneous events drawn as thin vertical lines."""
    marks = {}
    from protocol import EventKind

    for kind, label in ((EventKind.ORDER_VIOLATION, "order violation"), (EventKind.DEADLINE_MISS, "deadline miss")):
        times = np.array([e.t_ns * 1e-9 for e in events if e.kind == kind])
        if times.size:
            marks[label] = times
    return marks


def _radial_threshold(radii: np.ndarray) -> tuple[float, float, str]:
    lo, hi = 1e-3 * float(radii.min()), 1e-3 * float(radii.max())
    if math.isclose(lo, hi):
        return lo, hi, rf"$10^{{-3}} R$ = {lo:.3g} m (convergence)"
    return lo, hi, rf"$10^{{-3}} R_i$ = {lo:.3g}…{hi:.3g} m (convergence)"


def _decimate(count: int, keep: tuple[int, ...] = ()) -> np.ndarray:
    """Indices of at most ~MAX_POINTS samples, always the first, the last and `keep`."""
    step = max(1, math.ceil(count / MAX_POINTS))
    return np.unique(np.concatenate([np.arange(0, count, step), [count - 1], np.asarray(keep, dtype=int)]))


# --- drawing ----------------------------------------------------------------------------------
def robot_colours(n: int) -> np.ndarray:
    """One RGBA colour per robot id, the same in every figure."""
    from matplotlib import colormaps

    if n <= 10:
        return colormaps["tab10"](np.arange(n))
    if n <= 20:
        return colormaps["tab20"](np.arange(n))
    return colormaps["turbo"](np.linspace(0.05, 0.95, n))


def _figure(size: tuple[float, float] = (8.0, 6.0)) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=size, dpi=DPI, layout="constrained")


def _robot_key(fig: Figure, colours: np.ndarray, extra: list | None = None, axes=None) -> None:
    """Robots' colours as legend entries (few robots) or a colour bar of ids (many), plus `extra`."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.lines import Line2D

    n = len(colours)
    extra = extra or []
    handles = []
    if n <= LEGEND_MAX_ROBOTS:
        handles = [Line2D([], [], color=c, lw=2, label=f"robot {i}") for i, c in enumerate(colours)]
    else:
        from matplotlib.cm import ScalarMappable
        from matplotlib.ticker import MaxNLocator

        mappable = ScalarMappable(BoundaryNorm(np.arange(n + 1) - 0.5, n), ListedColormap(colours))
        bar = fig.colorbar(mappable, ax=axes, location="right", shrink=0.9, pad=0.01)
        bar.set_label("robot id")
        bar.ax.yaxis.set_major_locator(MaxNLocator(nbins=6, integer=True))
    if handles or extra:
        fig.legend(handles=handles + extra, loc="outside right center", fontsize=8, frameon=False)


def _title(series: RunSeries, what: str) -> str:
    return f"{series.name}: {what}, N = {series.n}, t ∈ [{series.t_s[0]:.3g}, {series.t_s[-1]:.3g}] s"


def _trajectories_figure(series: RunSeries, colours: np.ndarray) -> Figure:
    from matplotlib.lines import Line2D

    fig = _figure((8.0, 6.5))
    ax = fig.add_subplot()
    idx = _decimate(len(series.t_s))
    pos = series.pos
    many = series.n > LEGEND_MAX_ROBOTS
    dot = 14 if many else 36
    for i in range(series.n):
        ax.plot(pos[idx, i, 0], pos[idx, i, 1], color=colours[i], lw=0.7 if many else 1.2, zorder=2)
    first = _first_finite(pos)
    last = _first_finite(pos[::-1])
    # an (N, 4) array of RGBA rows is a sequence of colours to matplotlib, not to its stubs
    ax.scatter(first[:, 0], first[:, 1], s=dot, facecolors="none", edgecolors=colours,  # type: ignore[arg-type]
               lw=1.2, zorder=4)
    ax.scatter(last[:, 0], last[:, 1], s=dot, c=colours, edgecolors="black", lw=0.5, zorder=5)
    extra = [Line2D([], [], ls="none", marker="o", mfc="none", mec="0.2", label="start"),
             Line2D([], [], ls="none", marker="o", mfc="0.2", mec="black", label="end")]
    if series.heading_rad is not None:
        extra += _headings_on(ax, series, colours)
    if series.goal_xy is not None and series.goal_curve is not None:  # None together: nobody left
        ax.plot(series.goal_curve[:, 0], series.goal_curve[:, 1], ls="--", lw=1.0, color="0.45", zorder=1)
        ax.scatter(series.goal_xy[:, 0], series.goal_xy[:, 1], marker="x", s=dot * 1.7, c=colours,
                   lw=1.0 if many else 1.6, zorder=6)
        extra += [Line2D([], [], ls="none", marker="x", mec="0.2", mew=1.6, label="goal (final)"),
                  Line2D([], [], ls="--", color="0.45", label="desired formation")]
    tgt = series.target[:, :2]
    moved = float(np.hypot(*(tgt.max(axis=0) - tgt.min(axis=0)))) > 1e-9
    if moved:
        ax.plot(tgt[idx, 0], tgt[idx, 1], color="black", lw=1.8, zorder=3)
        ax.plot(*tgt[0], ls="none", marker="s", ms=7, mfc="white", mec="black", zorder=6)
        ax.plot(*tgt[-1], ls="none", marker="s", ms=7, mfc="black", mec="black", zorder=6)
        extra += [Line2D([], [], color="black", lw=1.8, label="target path"),
                  Line2D([], [], ls="none", marker="s", mfc="white", mec="black", label="target start"),
                  Line2D([], [], ls="none", marker="s", mfc="black", mec="black", label="target end")]
    else:
        ax.plot(*tgt[-1], ls="none", marker="*", ms=12, mfc="black", mec="black", zorder=6)
        extra.append(Line2D([], [], ls="none", marker="*", ms=10, mfc="black", mec="black",
                            label="target (static)"))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set_title(_title(series, "trajectories"), fontsize=11)
    _robot_key(fig, colours, extra, axes=ax)
    return fig


def heading_samples(series: RunSeries) -> tuple[list[np.ndarray], np.ndarray]:
    """Where the trajectory figure draws headings: per robot, the ticks that split its drawn path
    into HEADING_ARROWS equal lengths (so arrows are spread along the path, not bunched where it
    stands still), and each robot's last tick with a heading (-1: none), as indices into the series."""
    assert series.heading_rad is not None
    ok = np.isfinite(series.heading_rad) & np.isfinite(series.pos[:, :, 0])
    count = len(series.t_s)
    last = count - 1 - np.argmax(ok[::-1], axis=0)
    last[~ok.any(axis=0)] = -1
    along = []
    for i in range(series.n):
        ticks = np.flatnonzero(ok[:, i])
        if ticks.size == 0:
            along.append(ticks)
            continue
        steps = np.hypot(*np.diff(series.pos[ticks, i], axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(steps)])
        if s[-1] <= 0.0:  # it never moved: one arrow where it stood
            along.append(ticks[:1])
            continue
        at = np.searchsorted(s, np.linspace(0.0, s[-1], HEADING_ARROWS + 1)).clip(0, ticks.size - 1)
        along.append(np.unique(ticks[at]))
    return along, last


def _headings_on(ax: Axes, series: RunSeries, colours: np.ndarray) -> list:
    """Each robot's heading as arrows along its path and a larger one at its end; the legend entry."""
    from matplotlib.lines import Line2D

    assert series.heading_rad is not None
    along, last = heading_samples(series)
    xy = series.pos.reshape(-1, 2)
    span = np.nanmax(xy, axis=0) - np.nanmin(xy, axis=0) if np.isfinite(xy).any() else np.ones(2)
    length = 0.035 * max(float(np.nanmax(span)), 1e-6)  # in data units: the axes are equal
    for ends, size, edge, z in ((False, length, "none", 3), (True, 1.6 * length, "black", 7)):
        x, y, th, c = [], [], [], []
        for i in range(series.n):
            ks = ([last[i]] if last[i] >= 0 else []) if ends else along[i]
            for k in ks:
                p, h = series.pos[k, i], series.heading_rad[k, i]
                x.append(p[0])
                y.append(p[1])
                th.append(h)
                c.append(colours[i])
        if x:
            ang = np.asarray(th)
            ax.quiver(x, y, size * np.cos(ang), size * np.sin(ang), color=c, angles="xy", scale_units="xy",
                      scale=1.0, width=0.004 if edge == "none" else 0.006, headwidth=4, headlength=5,
                      edgecolor=edge, linewidth=0.4 if edge != "none" else 0.0, zorder=z)
    return [Line2D([], [], ls="none", marker=r"$\rightarrow$", ms=12, color="0.2", label="heading")]


def _first_finite(pos: np.ndarray) -> np.ndarray:
    """Each robot's first present position along axis 0 (NaN if never present)."""
    ok = np.isfinite(pos[:, :, 0])
    k = np.argmax(ok, axis=0)
    out = pos[k, np.arange(pos.shape[1])]
    out[~ok.any(axis=0)] = np.nan
    return out


def _events_on(ax: Axes, series: RunSeries) -> list:
    """Shade the windows and draw the marks on one time axis; legend handles for what is there."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: dict[str, object] = {}
    lost = sorted({w.robot for w in series.windows if w.robot is not None})
    for w in series.windows:
        label = _lost_label(lost) if w.robot is not None else w.label
        if w.robot is not None:  # hatched, so that a loss inside a fault window reads as both
            ax.axvspan(w.start_s, w.end_s, facecolor="none", edgecolor=w.colour, hatch="//", lw=0,
                       zorder=0)
            handles.setdefault(label, Patch(facecolor="none", edgecolor=w.colour, hatch="//",
                                            label=label))
        elif w.end_s > w.start_s:
            ax.axvspan(w.start_s, w.end_s, color=w.colour, alpha=0.18, lw=0, zorder=0)
            handles.setdefault(label, Patch(color=w.colour, alpha=0.3, label=label))
        else:  # an instant fault
            ax.axvline(w.start_s, color=w.colour, ls="--", lw=1.2, zorder=1)
            handles.setdefault(label, Line2D([], [], color=w.colour, ls="--", lw=1.2, label=label))
    for label, colour in (("order violation", VIOLATION_COLOUR), ("deadline miss", MISS_COLOUR)):
        times = series.marks.get(label)
        if times is not None:
            ax.vlines(times, 0, 1, transform=ax.get_xaxis_transform(), colors=colour, lw=0.6,
                      alpha=0.8, zorder=1)
            handles[label] = Line2D([], [], color=colour, lw=0.8, label=f"{label} ({times.size})")
    if series.convergence_time_s is not None:
        ax.axvline(series.convergence_time_s, color="tab:green", ls=":", lw=1.2, zorder=1)
        handles["converged"] = Line2D([], [], color="tab:green", ls=":", lw=1.2,
                                      label=f"converged at {series.convergence_time_s:.2f} s")
    return list(handles.values())


def _lost_label(ids: list[int]) -> str:
    if len(ids) == 1:
        return f"robot {ids[0]} lost"
    if len(ids) <= 4:
        return f"robots {', '.join(map(str, ids))} lost"
    return f"robots lost ({len(ids)})"


def _error_figure(series: RunSeries, colours: np.ndarray, err: np.ndarray, *, title: str,
                  quantity: str, unit: str, threshold: tuple[float, float, str]) -> Figure:
    """Two panels: the signed error (linear) and its magnitude (log), per robot."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    fig = _figure((8.0, 6.5))
    top, bottom = fig.subplots(2, 1, sharex=True)
    idx = _decimate(len(series.t_s))
    t = series.t_s[idx]
    mag = np.abs(err[idx])
    mag[mag <= 0] = np.nan  # exact zeros have no place on a log axis
    lw = 1.1 if series.n <= LEGEND_MAX_ROBOTS else 0.6
    for i in range(series.n):
        top.plot(t, err[idx, i], color=colours[i], lw=lw)
        bottom.plot(t, mag[:, i], color=colours[i], lw=lw)
    top.axhline(0.0, color="black", lw=0.6)
    lo, hi, label = threshold  # one convergence threshold, or a band of per-slot ones
    threshold_key: Artist
    if lo == hi:
        bottom.axhline(lo, color="0.3", ls="--", lw=0.9)
        threshold_key = Line2D([], [], color="0.3", ls="--", lw=0.9, label=label)
    else:
        bottom.axhspan(lo, hi, color="0.3", alpha=0.15, lw=0)
        threshold_key = Patch(color="0.3", alpha=0.25, label=label)
    bottom.set_yscale("log")
    finite = mag[np.isfinite(mag)]
    if finite.size:
        # Down to a little below the threshold or the final level, whichever is lower: zero
        # crossings (and a 1e-15 numerical floor after convergence) would otherwise set the scale.
        recent = mag[-max(1, len(idx) // 20):]
        recent = recent[:, np.isfinite(recent).any(axis=0)]
        level = min(lo, float(np.nanmedian(recent, axis=0).min())) if recent.size else lo
        floor = max(float(finite.min()), float(finite.max()) * 1e-8, level / 30)
        bottom.set_ylim(floor / 2, float(finite.max()) * 2)
    else:
        bottom.text(0.5, 0.5, "identically zero" if np.isfinite(err).any() else "no robot present",
                    transform=bottom.transAxes, ha="center", va="center", color="0.3")
    extra = _events_on(top, series)
    _events_on(bottom, series)
    top.set_ylabel(f"{quantity} ({unit})")
    bottom.set_ylabel(f"magnitude ({unit})")
    bottom.set_xlabel("t (s)")
    top.set_title("(a) signed", fontsize=10, loc="left")
    bottom.set_title("(b) magnitude, log scale", fontsize=10, loc="left")
    for ax in (top, bottom):
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.set_xlim(series.t_s[0], series.t_s[-1])
    bottom.grid(True, which="minor", lw=0.25, alpha=0.3)
    fig.suptitle(_title(series, title), fontsize=11)
    _robot_key(fig, colours, [threshold_key, *extra], axes=[top, bottom])
    return fig


def _min_distance_figure(series: RunSeries) -> Figure:
    from matplotlib.lines import Line2D

    fig = _figure((8.0, 5.0))
    ax = fig.add_subplot()
    d = series.min_distance_m
    handles: list = []
    if np.isfinite(d).any():
        k_min = int(np.nanargmin(d))
        idx = _decimate(len(d), keep=(k_min,))
        ax.plot(series.t_s[idx], d[idx], color="black", lw=1.4)
        handles.append(Line2D([], [], color="black", lw=1.4, label=r"$\min_{i \neq j} |r_i - r_j|$"))
        k0 = int(np.flatnonzero(np.isfinite(d))[0])
        ax.axhline(d[k0], color="tab:blue", ls="--", lw=0.9)
        ax.plot(series.t_s[k0], d[k0], ls="none", marker="o", ms=8, mfc="white", mec="tab:blue", mew=1.5,
                zorder=5, clip_on=False)
        handles.append(Line2D([], [], color="tab:blue", ls="--", marker="o", mfc="white",
                              label=f"initial: {d[k0]:.2f} m"))
        ax.plot(series.t_s[k_min], d[k_min], ls="none", marker="v", ms=6, color="tab:red", zorder=6,
                clip_on=False)
        handles.append(Line2D([], [], ls="none", marker="v", color="tab:red",
                              label=f"minimum: {d[k_min]:.2f} m at t = {series.t_s[k_min]:.2f} s"))
        ax.set_ylim(0.0, float(np.nanmax(d)) * 1.08)
    else:
        ax.text(0.5, 0.5, "fewer than two robots present: no pair distance", transform=ax.transAxes,
                ha="center", va="center", color="0.3")
        ax.set_ylim(0.0, 1.0)
    handles += _events_on(ax, series)
    ax.set_xlim(series.t_s[0], series.t_s[-1])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("minimum pair distance (m)")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set_title(_title(series, "minimum distance between robots"), fontsize=11)
    if handles:
        fig.legend(handles=handles, loc="outside right center", fontsize=8, frameon=False)
    return fig


# --- the verb ---------------------------------------------------------------------------------
def register(subparsers) -> argparse.ArgumentParser:
    """Add `plot LOG... [--out DIR]` to the `zenform` command's subparsers."""
    p = subparsers.add_parser("plot", help="the paper's figures from a log: trajectories, errors, separation")
    p.add_argument("log", nargs="+", help="an MCAP file written by zenform, or several files of one run")
    p.add_argument("--out", metavar="DIR", type=output_dir,
                   help="directory for the PNG figures (default: <log stem>-plots/ next to the (first) log)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_plot)
    return p


def cmd_plot(args: argparse.Namespace) -> int:
    """Load the log (or the files of one run), draw its figures, print each written path on its
    own line; the seams between files go to stderr, one line each."""
    import importlib.util
    import sys

    from protocol.errors import ZenformError

    from .multi import load_runs

    if importlib.util.find_spec("matplotlib") is None:  # the slim image, or `pip install zenform`
        raise ZenformError("zenform plot needs matplotlib, which is not installed: pip install 'zenform[plot]'")

    logs = [Path(p) for p in (args.log if isinstance(args.log, list) else [args.log])]
    quiet = getattr(args, "quiet", False)
    run = load_runs(logs, progress="plot: reading", quiet=quiet)
    first = run.files[0].path if run.files else logs[0]
    if len(logs) == 1 and not logs[0].is_file():  # a split recording's name or a directory names the run
        first = logs[0]
    out_dir = Path(args.out) if args.out else first.with_name(f"{first.stem}-plots")
    for i, seam in enumerate(run.seams, 1):
        print(f"seam {i}: {seam.describe()}", file=sys.stderr)
    for path in plot_run(run, out_dir, quiet=quiet):
        print(path)
    return 0
