"""Figures of a report, drawn with matplotlib's object API on the Agg canvas (no pyplot,
so the caller's backend is never touched) and returned as PNG bytes."""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxik.stats import wilson
from jaxik.table import column_label

from ._analysis import RATE_NAMES, RATE_TITLES, fmt_param, matched_fixed, reference_settings

MAX_FACETS = 6
DPI = 110
COLORS = {"fixed": "#c0392b", "relay": "#2471a3"}


@dataclass
class FigureOut:
    name: str  # file stem, e.g. "heatmap_seed_like"
    title: str
    caption: str
    png: bytes


def _png(fig: Figure) -> bytes:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    return buf.getvalue()


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in str(s)).strip("_") or "all"


# ---------------------------------------------------------------- J_th × q7_dot heatmaps
def heatmaps(summ: pd.DataFrame) -> tuple[list[FigureOut], list[str]]:
    """Clean-completion rate over the J_th × q̇7 grid, per family (relay settings)."""
    figs, notes = [], []
    for fam in dict.fromkeys(summ["family"]):
        rows = summ[(summ["family"] == fam) & (summ["method"] == "relay")]
        if len(rows) == 0:
            continue
        js, vs = np.unique(rows["J_th"].to_numpy(float)), np.unique(rows["q7_dot"].to_numpy(float))
        if len(js) < 2 or len(vs) < 2:
            notes.append(f"{fam}: no J_th × q7_dot grid in the relay settings ({len(js)} value(s) of J_th, "
                         f"{len(vs)} of q7_dot), so no heatmap.")
            continue
        others = [c for c in summ.attrs.get("varied", {}).get((fam, "relay"), []) if c not in ("J_th", "q7_dot")]
        combos = list(rows.groupby(others, sort=True).groups) if others else [()]
        pooled = len(combos) > MAX_FACETS
        if pooled:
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
        for ax, (title, sub) in zip(axes, facets):
            grid = np.full((len(js), len(vs)), np.nan)
            text = {}
            for i, j in enumerate(js):
                for k, v in enumerate(vs):
                    cell = sub[np.isclose(sub["J_th"].to_numpy(float), j) & np.isclose(sub["q7_dot"].to_numpy(float), v)]
                    if len(cell) == 0:
                        continue
                    n = int(cell["n"].sum())
                    c = int(np.round(cell["clean_rate"] * cell["n"]).sum())
                    lo, hi = (float(x) for x in wilson(c, n))
                    grid[i, k] = c / n
                    text[i, k] = f"{100 * c / n:.0f}%\n[{100 * lo:.0f}–{100 * hi:.0f}]"
            im = ax.imshow(grid, origin="lower", cmap="viridis", vmin=0, vmax=1, aspect="auto")
            for (i, k), s in text.items():
                ax.text(k, i, s, ha="center", va="center", fontsize=7,
                        color="white" if grid[i, k] < 0.6 else "black")
            ax.set_xticks(range(len(vs)), [fmt_param(v) for v in vs])
            ax.set_yticks(range(len(js)), [fmt_param(j) for j in js])
            ax.set_xlabel(column_label("q7_dot"))
            ax.set_ylabel(column_label("J_th"))
            ax.set_title(title, fontsize=9)
        for ax in axes[len(facets):]:
            ax.set_visible(False)
        fig.colorbar(im, ax=axes[: len(facets)].tolist(), label="clean-completion rate", shrink=0.9)
        fig.suptitle(f"Relay clean-completion rate over J_th × q̇7* — {fam}", fontsize=10)
        figs.append(FigureOut(f"heatmap_{_slug(fam)}", f"Clean completion over J_th × q̇7* ({fam})",
                              "Each cell: clean-completion rate with its 95 % Wilson interval (percent).", _png(fig)))
    if not figs and not notes:
        notes.append("The sweep has no relay settings, so no J_th × q7_dot heatmap.")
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
    x = np.arange(len(RATE_NAMES))
    for ax, (fam, series) in zip(axes, panels):
        w = 0.8 / len(series)
        for i, (name, r, color) in enumerate(series):
            p = np.array([r[f"{k}_rate"] for k in RATE_NAMES], float)
            lo = np.array([r[f"{k}_lo"] for k in RATE_NAMES], float)
            hi = np.array([r[f"{k}_hi"] for k in RATE_NAMES], float)
            ax.bar(x + (i - (len(series) - 1) / 2) * w, p, w, yerr=np.clip(np.vstack([p - lo, hi - p]), 0, None), capsize=3,
                   color=color, label=f"{name}: {r['label']} (n={int(r['n'])})")
        ax.set_xticks(x, [RATE_TITLES[k] for k in RATE_NAMES])
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("rate")
        ax.set_title(fam, fontsize=9)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Fixed base vs relay: rates with 95 % Wilson intervals", fontsize=10)
    return [FigureOut("fixed_vs_relay", "Fixed base vs relay",
                      "Bars: rate over the setting's trajectories; error bars: 95 % Wilson interval.", _png(fig))], notes


# ---------------------------------------------------------------- distributions
def distributions(runs: pd.DataFrame) -> list[FigureOut]:
    fig = Figure(figsize=(9, 3.2), layout="constrained")
    ax_b, ax_c = fig.subplots(1, 2)
    groups = list(runs.groupby(["family", "method"], sort=True))
    many = runs["family"].nunique() > 1
    moving = runs[runs["method"] != "fixed"]
    if len(moving):
        bins = np.linspace(0, max(float(moving["base_travel"].max()), 1e-6), 31)
        for (fam, method), g in groups:
            if method != "fixed":
                ax_b.hist(g["base_travel"], bins=bins, histtype="step", linewidth=1.4,
                          label=f"{fam} {method}" if many else method)
        ax_b.legend(fontsize=7)
    else:
        ax_b.text(0.5, 0.5, "no runs with a moving base", ha="center", va="center", transform=ax_b.transAxes)
    ax_b.set_xlabel("base travel Σ|Δq7| (m)")
    ax_b.set_ylabel("runs")
    ax_b.set_title("Base travel (the fixed base never moves)", fontsize=9)
    top = max(float(runs["contour_max"].max()), 1e-6)
    bins = np.linspace(0, top, 31)
    for (fam, method), g in groups:
        ax_c.hist(g["contour_max"], bins=bins, histtype="step", linewidth=1.4,
                  color=COLORS.get(method) if not many else None,
                  label=f"{fam} {method}" if many else method)
    ax_c.set_yscale("log")
    ax_c.set_ylim(bottom=0.7)
    ax_c.set_xlabel("max contour error |FK(q_act) − r*| (m)")
    ax_c.set_title("Contour error under rate-limited drives", fontsize=9)
    ax_c.legend(fontsize=7)
    return [FigureOut("distributions", "Distributions of base travel and contour error",
                      "Histograms over all runs of each method (all settings pooled).", _png(fig))]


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
