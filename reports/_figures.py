"""Figures of a report, drawn with matplotlib's object API on the Agg canvas (no pyplot,
so the caller's backend is never touched) and returned as PNG bytes."""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib import image as mpl_image
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxik.stats import RELAY_AXES, wilson
from jaxik.table import column_label

from jaxik.stats import DRIVE_SLACK, assessed_levels, derived_columns

from ._analysis import (RATE_NAMES, RATE_TITLES, best_setting, fmt_ci_short, fmt_param, levels,
                        matched_fixed, reference_settings)

MAX_FACETS = 6
DPI = 110
COLORS = {"fixed": "#c0392b", "relay": "#2471a3", "oracle": "#27ae60", "gradient": "#8e44ad"}


@dataclass
class FigureOut:
    name: str  # file stem, e.g. "heatmap_seed_like"
    title: str
    caption: str
    png: bytes


def _png(fig: Figure) -> bytes:
    """The figure as PNG, byte for byte what ``fig.savefig(format="png", dpi=DPI)`` writes
    (tests/test_reports.py), drawn once: savefig lays a figure out in a first draw that
    renders nothing, then draws it again, layout included, to render it (the main job's
    report: 3.08 against 3.76 s of CPU, benchmarks/README.md)."""
    fig.set_dpi(DPI)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    buf = io.BytesIO()
    # Every figure has a constrained layout, which fits it already: bbox_inches="tight"
    # drew each figure once more (~15 % of the report's figure time).
    mpl_image.imsave(buf, canvas.buffer_rgba(), format="png", origin="upper", dpi=fig.dpi)
    return buf.getvalue()


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in str(s)).strip("_") or "all"


# ---------------------------------------------------------------- heatmaps over the relay axes (J_th × base speed)
def heatmaps(summ: pd.DataFrame, level: str = "clean") -> tuple[list[FigureOut], list[str]]:
    """A level's rate (default: clean completion) over the J_th × q̇7 grid, per family (relay settings)."""
    figs, notes = [], []
    title = RATE_TITLES.get(level, level)
    for fam in dict.fromkeys(summ["family"]):
        rows = summ[(summ["family"] == fam) & (summ["method"] == "relay")]
        if len(rows) == 0:
            continue
        js, vs = (np.unique(rows[c].to_numpy(float)) for c in RELAY_AXES)
        if len(js) < 2 or len(vs) < 2:
            if level != "clean":
                continue
            notes.append(f"{fam}: no {' × '.join(RELAY_AXES)} grid in the relay settings ({len(js)} value(s) of "
                         f"{RELAY_AXES[0]}, {len(vs)} of {RELAY_AXES[1]}), so no heatmap.")
            continue
        others = [c for c in summ.attrs.get("varied", {}).get((fam, "relay"), []) if c not in RELAY_AXES]
        combos = list(rows.groupby(others, sort=True).groups) if others else [()]
        pooled = len(combos) > MAX_FACETS
        if pooled:
            if level == "clean":
                notes.append(f"{fam}: the heatmap pools {len(combos)} combinations of {', '.join(others)} per cell.")
            facets = [("pooled over " + ", ".join(others), rows)]
        elif others:
            facets = []
            for combo in combos:
                combo = combo if isinstance(combo, tuple) else (combo,)
                sel = np.ones(len(rows), bool)
                for c, v in zip(others, combo):
                    sel &= (rows[c] == v).to_numpy()
                facets.append((" ".join(f"{c}={fmt_param(v)}" for c, v in zip(others, combo)), rows[sel]))
        else:
            facets = [("", rows)]
        ncol = min(len(facets), 3)
        nrow = int(np.ceil(len(facets) / ncol))
        fig = Figure(figsize=(0.9 * len(vs) * ncol + 2.6, 0.75 * len(js) * nrow + 1.6), layout="constrained")
        axes = np.atleast_1d(fig.subplots(nrow, ncol, squeeze=False)).ravel()
        im = None
        for ax, (facet, sub) in zip(axes, facets):
            grid = np.full((len(js), len(vs)), np.nan)
            text = {}
            for i, j in enumerate(js):
                for k, v in enumerate(vs):
                    cell = sub[np.isclose(sub[RELAY_AXES[0]].to_numpy(float), j) & np.isclose(sub[RELAY_AXES[1]].to_numpy(float), v)]
                    if len(cell) == 0:
                        continue
                    n = int(cell["n"].sum())
                    c = int(np.round(cell[f"{level}_rate"] * cell["n"]).sum())
                    lo, hi = (float(x) for x in wilson(c, n))
                    grid[i, k] = c / n
                    text[i, k] = f"{100 * c / n:.1f}%\n{fmt_ci_short(lo, hi)}\nn={n}"
            im = ax.imshow(grid, origin="lower", cmap="viridis", vmin=0, vmax=1, aspect="auto")
            for (i, k), s in text.items():
                ax.text(k, i, s, ha="center", va="center", fontsize=7,
                        color="white" if grid[i, k] < 0.6 else "black")
            ax.set_xticks(range(len(vs)), [fmt_param(v) for v in vs])
            ax.set_yticks(range(len(js)), [fmt_param(j) for j in js])
            ax.set_xlabel(column_label(RELAY_AXES[1]))
            ax.set_ylabel(column_label("J_th"))
            ax.set_title(facet, fontsize=9)
        for ax in axes[len(facets):]:
            ax.set_visible(False)
        fig.colorbar(im, ax=axes[: len(facets)].tolist(), label=f"{title} rate", shrink=0.9)
        fig.suptitle(f"Relay {title} rate over J_th × q̇7* — {fam}", fontsize=10)
        stem = f"heatmap_{_slug(fam)}" if level == "clean" else f"heatmap_{level}_{_slug(fam)}"
        figs.append(FigureOut(stem, f"{title.capitalize()} over J_th × q̇7* ({fam})",
                              f"Each cell: {title} rate, its 95 % Wilson interval (percent) and its denominator n.",
                              _png(fig)))
    if not figs and not notes and level == "clean":
        notes.append(f"The sweep has no relay settings, so no {' × '.join(RELAY_AXES)} heatmap.")
    return figs, notes


# ---------------------------------------------------------------- fixed vs relay
def fixed_vs_relay(summ: pd.DataFrame) -> tuple[list[FigureOut], list[str]]:
    panels, notes = [], []
    for fam in dict.fromkeys(summ["family"]):
        s = summ[summ["family"] == fam]
        refs = reference_settings(s)
        if not refs or not (s["method"] == "fixed").any():
            notes.append(f"{fam}: the sweep lacks a fixed or a relay setting, so no fixed-vs-relay figure.")
            continue
        base = matched_fixed(s, refs[0][1])
        if base is None:
            notes.append(f"{fam}: no fixed-base setting matches the relay's, so no fixed-vs-relay figure.")
            continue
        series = [("fixed base", base, COLORS["fixed"])]
        shades = [COLORS["relay"], "#76b7e5"]
        short = {"the seed's settings": "relay (seed's settings)", "the best relay setting": "relay (best setting)"}
        series += [(short.get(name, name), r, shades[i % 2]) for i, (name, r) in enumerate(refs)]
        panels.append((fam, series))
    if not panels:
        return [], notes
    fig = Figure(figsize=(10, 2.8 * len(panels)), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(panels), 1, squeeze=False)).ravel()
    names = [*reversed(levels(summ)), *(k for k in RATE_NAMES if k != "clean")] or list(RATE_NAMES)
    x = np.arange(len(names))
    for ax, (fam, series) in zip(axes, panels):
        w = 0.8 / len(series)
        for i, (name, r, color) in enumerate(series):
            p = np.array([r[f"{k}_rate"] for k in names], float)
            lo = np.array([r[f"{k}_lo"] for k in names], float)
            hi = np.array([r[f"{k}_hi"] for k in names], float)
            ax.bar(x + (i - (len(series) - 1) / 2) * w, p, w, yerr=np.clip(np.vstack([p - lo, hi - p]), 0, None), capsize=3,
                   color=color, label=f"{name}: {r['label']} (n={int(r['n'])})")
        ax.set_xticks(x, [RATE_TITLES[k] for k in names], fontsize=8)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("rate")
        ax.set_title(fam, fontsize=9)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Fixed base vs relay: rates with 95 % Wilson intervals", fontsize=10)
    return [FigureOut("fixed_vs_relay", "Fixed base vs relay",
                      "Bars: rate over the setting's trajectories; error bars: 95 % Wilson interval.", _png(fig))], notes


# ---------------------------------------------------------------- distributions
DIST_METRICS = (("base_travel", "base travel Σ|Δq7| (m)"), ("contour_max", "max contour error (m)"),
                ("reversal_rate_max", "worst joint's reversals per second"))


def distributions(runs: pd.DataFrame) -> list[FigureOut]:
    """Histograms of base travel, contour error and reversal rate, one row of panels per
    (family, method), each normalised to its own runs (densities), so methods with
    different numbers of settings compare like for like. Each panel names its runs'
    median stop time: a method that stops earlier is measured over a shorter prefix."""
    runs = derived_columns(runs)
    metrics = [(c, t) for c, t in DIST_METRICS if c in runs.columns]
    groups = list(runs.groupby(["family", "method"], sort=True))
    many = runs["family"].nunique() > 1
    fig = Figure(figsize=(3.2 * len(metrics), 1.9 * len(groups) + 0.8), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(groups), len(metrics), squeeze=False))
    bins = {}
    for c, _ in metrics:
        x = runs[c].to_numpy(float)
        top = float(np.nanpercentile(x, 99.5)) if x.size else 1.0
        bins[c] = np.linspace(0, max(top, 1e-6), 31)
    for row, ((fam, method), g) in zip(axes, groups):
        stop = float(np.median(g["stop_time"])) if "stop_time" in g else float("nan")
        for ax, (c, title) in zip(row, metrics):
            x = np.clip(g[c].to_numpy(float), 0, bins[c][-1])
            w = np.full(x.size, 1.0 / max(x.size, 1))
            ax.hist(x, bins=bins[c], weights=w, color=COLORS.get(method, "#555555"), alpha=0.85)
            ax.set_ylim(0, 1)
            ax.grid(axis="y", alpha=0.3)
            ax.tick_params(labelsize=7)
            if ax is row[0]:
                ax.set_ylabel(f"{fam + ' ' if many else ''}{method}\nshare of runs", fontsize=8)
            ax.set_title(f"{title}\n{method}: n={x.size}, median stop {stop:.2f} s", fontsize=7)
    fig.suptitle("Distributions per method (each panel sums to 1; the last bin holds the top 0.5 %)", fontsize=9)
    return [FigureOut("distributions", "Distributions of base travel, contour error and reversal rate",
                      "One row per method, all its settings pooled; bars are shares of that method's runs. "
                      "The contour error and the rates cover each run until its stop or its path's end: compare "
                      "the median stop times before comparing the methods.", _png(fig))]


# ---------------------------------------------------------------- a level against its threshold
def _curve_rows(summ_f: pd.DataFrame) -> list[pd.Series]:
    """The settings drawn in the level curves: the representative relay settings, the
    matched fixed base, and the best setting of every other method."""
    rows = [r for _, r in reference_settings(summ_f)]
    if rows:
        f = matched_fixed(summ_f, rows[0])
        if f is not None:
            rows.insert(0, f)
    for method in dict.fromkeys(summ_f["method"]):
        if method != "relay" and not any(r["method"] == method for r in rows):
            rows.append(best_setting(summ_f[summ_f["method"] == method]))
    return rows


def level_curves(runs: pd.DataFrame, summ: pd.DataFrame) -> list[FigureOut]:
    """Smooth rate against max_reversal_rate; drivable rate against the speed slack and
    against contour_tol; recomputed from each run's columns (reversal_rate_q*,
    max_qdot_q*, max_q7dot, contour_max), the other thresholds at the run's own values."""
    need = {"smooth", "drivable", "reversal_rate_q1", "max_qdot_q1", "max_q7dot", "contour_max",
            "max_reversal_rate", "contour_tol"}
    if not need <= set(runs.columns):
        return []
    runs = derived_columns(runs)
    figs = []
    for fam in dict.fromkeys(summ["family"]):
        rows = _curve_rows(summ[summ["family"] == fam])
        if not rows:
            continue
        fig = Figure(figsize=(10, 3.0), layout="constrained")
        axes = fig.subplots(1, 3)
        rev = np.geomspace(0.1, 200, 81)
        slack = np.linspace(0, 3, 61)
        tol = np.geomspace(1e-4, 0.2, 61)
        shades = ["#2471a3", "#76b7e5", "#1b4f72"]
        for i, r in enumerate(rows):
            g = runs[(runs["family"] == fam) & (runs["setting"] == r["setting"])]
            n = len(g)
            clean = g["clean"].to_numpy(bool)
            rr = g["reversal_rate_max"].to_numpy(float)
            th = g["max_reversal_rate"].to_numpy(float)
            smooth = clean & (rr <= th)
            sp = np.maximum(g["speed_ratio"].to_numpy(float), g["speed_ratio_q7"].to_numpy(float))
            cmax, ctol = g["contour_max"].to_numpy(float), g["contour_tol"].to_numpy(float)
            color = COLORS["fixed"] if r["method"] == "fixed" else (
                shades[i % 3] if r["method"] == "relay" else COLORS.get(r["method"], "#555555"))
            label = f"{r['label']} (n={n})"
            # A level the method does not assess (the oracle's smooth, drivable) is no curve at all.
            assessed = assessed_levels(r["method"])
            if "smooth" in assessed:
                axes[0].plot(rev, [(clean & (rr <= x)).mean() for x in rev], color=color, label=label)
            if "drivable" in assessed:
                axes[1].plot(slack, [(smooth & (sp <= 1 + x) & (cmax <= ctol)).mean() for x in slack], color=color)
                axes[2].plot(tol, [(smooth & (sp <= 1 + DRIVE_SLACK) & (cmax <= x)).mean() for x in tol], color=color)
        d_rev = float(runs["max_reversal_rate"].iloc[0])
        d_tol = float(runs["contour_tol"].iloc[0])
        for ax, x0, xl, title in ((axes[0], d_rev, "max_reversal_rate (1/s)", "smooth"),
                                  (axes[1], DRIVE_SLACK, "speed slack: program ≤ (1 + slack) × drive limit", "drivable"),
                                  (axes[2], d_tol, "contour_tol (m)", "drivable")):
            ax.axvline(x0, color="k", linestyle="--", linewidth=0.8)
            ax.set_xlabel(xl, fontsize=8)
            ax.set_ylabel(f"{title} rate", fontsize=8)
            ax.set_ylim(0, 1.02)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
        axes[0].set_xscale("log")
        axes[2].set_xscale("log")
        if axes[0].get_legend_handles_labels()[0]:  # none when only the oracle (no smooth level) is drawn
            axes[0].legend(fontsize=6, loc="lower right")
        fig.suptitle(f"Levels against their thresholds — {fam} (dashed: the sweep's value)", fontsize=9)
        figs.append(FigureOut(f"level_curves_{_slug(fam)}", f"Levels against their thresholds ({fam})",
                              "The rate of runs that reach the level if its threshold were x, the other thresholds "
                              "kept at the run's own; each curve over its setting's n trajectories (the levels table).",
                              _png(fig)))
    return figs


# ---------------------------------------------------------------- the seed's scenario
def paper_figure(name: str, title: str, run, q_max=np.pi / 2) -> FigureOut:
    from ._paper import series

    t, q, q7, jumps = series(run)
    fig = Figure(figsize=(8, 5), layout="constrained")
    ax, ax7 = fig.subplots(2, 1, sharex=True, height_ratios=[3, 1.2])
    for i in range(6):
        line, = ax.plot(t, q[:, i], linewidth=1.2, label=f"q{i + 1}")
        k = np.flatnonzero(jumps[:, i])
        if k.size:
            ax.plot(t[k], q[k, i], "x", color=line.get_color(), markersize=7)
    for s in (1, -1):
        ax.axhline(s * q_max, color="k", linestyle="--", linewidth=0.9)
    ax.text(t[0], q_max, " +π/2", va="bottom", fontsize=8)
    ax.text(t[0], -q_max, " −π/2", va="top", fontsize=8)
    ax.set_ylabel("program q1..q6 (rad)")
    ax.set_ylim(-np.pi, np.pi)
    ax.legend(ncol=6, fontsize=7, loc="upper center")
    ax.grid(alpha=0.3)
    ax7.plot(t, q7, color="k", linewidth=1.3, label="q7")
    ax7.set_ylabel("q7 (m)")
    ax7.set_xlabel("t (s)")
    ax7.grid(alpha=0.3)
    emitted = np.flatnonzero(np.isfinite(q7))
    if emitted.size and emitted[-1] < len(t) - 1:
        for a in (ax, ax7):
            a.axvline(t[emitted[-1]], color="r", linewidth=1)
        ax.text(t[emitted[-1]], -np.pi, " stop", color="r", fontsize=8, va="bottom")
    fig.suptitle(title, fontsize=10)
    return FigureOut(name, title, "Program signals q1..q6 and q7; dashed: the joint limits ±π/2; "
                     "×: a jump; red line: the stop.", _png(fig))
