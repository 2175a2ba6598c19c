"""A study's table and figures, from its results file: lines with the spread over the other
axes (the seeds), heat maps over two axes, and the theory curves the README states.

matplotlib is imported inside the functions that draw (the `zenform` parser is built by
every robot process). Every number a figure states (a fitted exponent, a measured
boundary) is also returned, so the docs can quote it.
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from .spec import FigureSpec, Study

__all__ = ["draw_figures", "format_table", "power_fit"]

DPI = 100
SIZE = (6.0, 4.0)


def _label(study: Study, name: str) -> str:
    return {"robots.count": "robots N", "control.k_w": "k_w", "control.k_theta": "k_θ",
            "formation.radius_m": "goal radius R (m)"}.get(name, name)


def _value(name: str, value: Any) -> str:
    """An axis value as a table or legend shows it: the law axis's "" (None once read back
    from results.csv) is the paper's law."""
    if name == "control.law" and value in ("", None):
        return "paper (agents.law)"
    return str(value)


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _order(key: tuple) -> list[tuple[int, Any]]:
    """A sort key for tuples of axis values: numbers by value, before strings."""
    return [(0, x) if isinstance(x, (int, float)) and not isinstance(x, bool) else (1, str(x)) for x in key]


def _groups(rows: list[dict[str, Any]], keys: list[str]) -> dict[tuple, list[dict[str, Any]]]:
    out: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        out[tuple(r[k] for k in keys)].append(r)
    return out


def _values(rows: list[dict[str, Any]], metric: str) -> np.ndarray:
    v = [r[metric] for r in rows if isinstance(r.get(metric), (int, float)) and r[metric] is not None]
    return np.array(v, dtype=float)


def power_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float] | None:
    """(a, b) of y = a x^b by least squares in log-log; None with fewer than two usable points."""
    ok = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        return None
    b, log_a = np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)
    return float(math.exp(log_a)), float(b)


def format_table(study: Study, rows: list[dict[str, Any]]) -> str:
    """The results as text: one line per combination of the axes other than the seed, each
    metric a figure shows given as the median over seeds [min, max] (n runs)."""
    metrics = []
    for f in study.figures:
        m = f.y if f.kind == "line" else f.value
        if m and m not in metrics:
            metrics.append(m)
    for m in ("convergence_time_s", "order_violations", "radial_error_max_m"):
        if len(metrics) < 3 and m not in metrics:
            metrics.append(m)
    keys = [a for a in study.axis_names if a != "seed"]
    head = [*keys, *metrics, "runs"]
    lines = []
    for combo, members in sorted(_groups(rows, keys).items(), key=lambda kv: _order(kv[0])):
        cells = [_value(k, c) for k, c in zip(keys, combo, strict=True)]
        for m in metrics:
            v = _values(members, m)
            if v.size == 0:
                cells.append("-")
            elif v.size == 1 or v.min() == v.max():
                cells.append(f"{v[0]:.4g}")
            else:
                cells.append(f"{np.median(v):.4g} [{v.min():.3g}, {v.max():.3g}]")
        cells.append(str(len(members)))
        lines.append(cells)
    widths = [max(len(h), *(len(line[i]) for line in lines)) if lines else len(h) for i, h in enumerate(head)]
    out = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    out += ["  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)) for line in lines]
    return "\n".join(out)


def draw_figures(study: Study, rows: list[dict[str, Any]], out_dir: Path) -> list[tuple[Path, dict[str, Any]]]:
    """Every figure of the study into out_dir; (path, what it measured) for each."""
    import matplotlib

    matplotlib.use("Agg")
    out = []
    for spec in study.figures:
        path = out_dir / spec.file
        facts = _line(study, spec, rows, path) if spec.kind == "line" else _heatmap(study, spec, rows, path)
        out.append((path, facts))
    return out


def _line(study: Study, spec: FigureSpec, rows: list[dict[str, Any]], path: Path) -> dict[str, Any]:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=SIZE)
    facts: dict[str, Any] = {}
    series = _groups(rows, [spec.series]) if spec.series else {(): rows}
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    by_index = {p.index: p for p in study.points}
    all_x: set[Any] = set()
    for s_i, (skey, members) in enumerate(sorted(series.items(), key=lambda kv: _order(kv[0]))):
        colour = colours[s_i % len(colours)]
        xs, med, lo, hi, counts = [], [], [], [], []
        for (x,), group in sorted(_groups(members, [spec.x]).items(), key=lambda kv: _order(kv[0])):
            v = _values(group, spec.y)
            if v.size == 0:
                continue
            xs.append(x)
            med.append(np.median(v))
            lo.append(v.min())
            hi.append(v.max())
            counts.append(f"{v.size}/{len(group)}")
        label = f"{_label(study, spec.series)} = {_value(spec.series, skey[0])}" if spec.series else "median"
        if not xs:
            continue
        xa = np.array(xs, dtype=float)
        ax.plot(xa, med, "o-", color=colour, label=label, ms=4)
        if any(a != b for a, b in zip(lo, hi, strict=True)):
            ax.fill_between(xa, lo, hi, color=colour, alpha=0.2, lw=0,
                            label="min–max over seeds" if s_i == 0 else None)
        if spec.fit == "power":
            fit = power_fit(xa, np.array(med))
            if fit is not None:
                a, b = fit
                grid = np.geomspace(xa.min(), xa.max(), 50)
                ax.plot(grid, a * grid**b, "--", color="0.3", lw=1, label=f"fit ∝ {_label(study, spec.x)}^{b:.2f}")
                facts.setdefault("fits", []).append({"series": skey[0] if skey else None, "exponent": b,
                                                     "prefactor": a})
        facts.setdefault("lines", []).append({"series": skey[0] if skey else None, "x": xs, "median": med,
                                              "min": lo, "max": hi, "runs": counts})
        if spec.overlay == "radial_closed_form":
            pred = []
            for x in xs:
                grp = _groups(members, [spec.x])[(x,)]
                pred.append(np.median([_radial_closed_form(by_index[int(r["index"])].scenario) for r in grp]))
            ax.plot(xa, pred, ":", color="k", lw=1.5,
                    label="closed form max|ρ0−R|(1+kt)e^{−kt}" if s_i == 0 else None)
            facts.setdefault("closed_form", []).append(pred)
        if spec.overlay == "n_squared" and s_i == 0:
            ref = np.array(med[-1]) * (xa / xa[-1]) ** 2
            ax.plot(xa, ref, ":", color="k", lw=1.5, label=f"∝ {_label(study, spec.x)}² (theory), through the last median")
        all_x.update(xs)
        if spec.overlay == "order_boundary" and spec.series == "control.k_theta":
            ax.axvline(float(skey[0]) / 2.0, color=colour, ls=":", lw=1.2,
                       label="k_w = k_θ/2" if s_i == 0 else None)
    _axes(ax, study, spec)
    if spec.logx and all_x and _numeric(list(all_x)) and len(all_x) <= 12:
        from matplotlib.ticker import NullFormatter, ScalarFormatter

        ax.set_xticks(sorted(all_x))  # the axis's own values, in plain numbers
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return facts


def _radial_closed_form(scenario: Any) -> float:
    """Max over robots of |ρ(t) − R| at the end, from the continuous closed form (ρ0' = 0)."""
    from world.scenario.placement import initial_positions, target_start_m

    pos = initial_positions(scenario, scenario.rng("initial"))
    rho0 = np.hypot(*(pos - target_start_m(scenario.target)).T)
    k, t = scenario.control.k_r, scenario.duration_s
    return float(np.max(np.abs((rho0 - scenario.radii_m) * (1.0 + k * t) * math.exp(-k * t))))


def _axes(ax: Any, study: Study, spec: FigureSpec) -> None:
    ax.set_xlabel(spec.xlabel or _label(study, spec.x))
    ax.set_ylabel(spec.ylabel or (spec.y if spec.kind == "line" else _label(study, spec.y)))
    if spec.logx:
        ax.set_xscale("log")
    if spec.logy:
        ax.set_yscale("log")
    ax.set_title(spec.title or study.name, fontsize=10)
    ax.grid(True, alpha=0.3, which="both")


def _heatmap(study: Study, spec: FigureSpec, rows: list[dict[str, Any]], path: Path) -> dict[str, Any]:
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize

    assert spec.value is not None
    facets = _groups(rows, [spec.facet]) if spec.facet else {(): rows}
    xs = sorted({r[spec.x] for r in rows})
    ys = sorted({r[spec.y] for r in rows})
    grids = {}
    for fkey, members in facets.items():
        grid = np.full((len(ys), len(xs)), np.nan)
        for (x, y), group in _groups(members, [spec.x, spec.y]).items():
            v = _values(group, spec.value)
            if v.size:
                grid[ys.index(y), xs.index(x)] = np.median(v)
        grids[fkey] = grid
    finite = np.concatenate([g[np.isfinite(g)] for g in grids.values()]) if grids else np.empty(0)
    norm: Normalize | None
    if spec.logc:
        pos = finite[finite > 0]
        norm = LogNorm(vmin=pos.min(), vmax=pos.max()) if pos.size and pos.min() < pos.max() else None
    else:
        norm = Normalize(vmin=finite.min(), vmax=finite.max()) if finite.size else None
    cols = len(grids)
    fig, axes = plt.subplots(1, cols, figsize=(SIZE[0] * (0.55 + 0.45 * cols) if cols > 1 else SIZE[0], SIZE[1]),
                             squeeze=False, sharey=True)
    facts: dict[str, Any] = {"x": xs, "y": ys}
    image = None
    for ax, (fkey, grid) in zip(axes[0], sorted(grids.items(), key=lambda kv: _order(kv[0])),
                                strict=True):
        xe, ye = _edges(xs, spec.logx), _edges(ys, spec.logy)
        if spec.logx:
            ax.set_xscale("log")
        if spec.logy:
            ax.set_yscale("log")
        image = ax.pcolormesh(xe, ye, grid, norm=norm, cmap="viridis", shading="flat")
        facts.setdefault("grids", {})[str(fkey[0]) if fkey else ""] = grid.tolist()
        if spec.overlay == "delay_margin":
            kk = np.linspace(min(ys), max(ys), 200)
            ax.plot(360.0 / kk, kk, "w--", lw=1.5, label="k·delay = 0.36")
            ax.set_xlim(xe[0], xe[-1])
            ax.set_ylim(ye[0], ye[-1])
            boundary = _boundary(rows, spec, xs, ys)
            if boundary:
                bx, by = zip(*[(d, k) for d, k, _ in boundary], strict=True)
                ax.plot(bx, by, "rs", ms=4, label="first diverged delay (measured)")
            facts["boundary"] = [{"k": k, "delay_ms": d, "k_delay": k * d * 1e-3,
                                  "last_stable_k_delay": None if ok is None else k * ok * 1e-3}
                                 for d, k, ok in boundary]
            ax.legend(fontsize=7, loc="upper right")
        ax.set_xlabel(spec.xlabel or _label(study, spec.x))
        if spec.facet:
            ax.set_title(f"{_label(study, spec.facet)} = {fkey[0]}", fontsize=9)
    axes[0][0].set_ylabel(spec.ylabel or _label(study, spec.y))
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), label=spec.value, shrink=0.9)
    fig.suptitle(spec.title or study.name, fontsize=10)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return facts


def _boundary(rows: list[dict[str, Any]], spec: FigureSpec, xs: list[Any],
              ys: list[Any]) -> list[tuple[float, float, float | None]]:
    """For each y (k): the smallest x (delay) at which the median run diverged, and the
    largest x below it (None if there is none)."""
    out: list[tuple[float, float, float | None]] = []
    groups = _groups(rows, [spec.x, spec.y])
    for y in ys:
        below = None
        for x in xs:
            v = _values(groups.get((x, y), []), "diverged")
            if v.size and np.median(v) >= 0.5:
                out.append((float(x), float(y), below))
                break
            below = float(x)
    return out


def _edges(values: list[Any], log: bool = False) -> np.ndarray:
    v = np.array(values, dtype=float)
    if log and (v > 0).all():
        return np.exp(_edges(np.log(v).tolist()))
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2.0
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
