"""The sweep's overview and the report's findings in a Rerun recording (:func:`log_overview`,
:func:`log_findings`): setting labels, level rates, the axis note, the settings table and
the histograms.

Static bar charts over the summary rows (on any timeline): ``overview/levels/<L>`` for
each success level of :data:`jaxik.engine._metrics.LEVELS` (:func:`level_rates`) and
``overview/by_setting/<R>`` for each rate of :data:`jaxik.stats._stats.RATES`;
``overview/settings_table`` (markdown: each setting's level rates with 95 % intervals
and n); on the ``setting`` timeline (sequence = the summary's ``setting`` column)
``overview/rates/<R>`` with ``/lo`` and ``/hi``,
``overview/<M>/{mean,mean_lo,mean_hi,median,p95,max}`` for each real metric of
:data:`jaxik.stats._stats.REALS`, ``overview/n`` and ``overview/settings`` (text log, see
:func:`setting_labels`); the static histograms ``overview/hist/<H>/<method>`` (each
method's share of its own runs per bin; ``<method>`` is ``all`` when the runs table has
no ``method`` column) with their bins and counts in ``overview/hist/<H>/bins``, for
``H`` in ``base_travel``, ``contour_max``, ``jumps``. Findings: ``findings``, the first tab.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import rerun as rr

from jaxik.core._text import md_cell
from jaxik.batch._table import setting_columns
from jaxik.engine._metrics import LEVELS
from jaxik.outputs._rerun_shared import _JOINT_COLORS, SETTING_TIMELINE, _path
from jaxik.stats._stats import RATES, REALS, assessed_levels, wilson
from jaxik.stats._select import RELAY_AXES

HISTOGRAMS = ("base_travel", "contour_max", "jumps")
HIST_BINS = 30

# Summary statistics of a real metric, in the order they are logged.
REAL_STATS = ("mean", "mean_lo", "mean_hi", "median", "p95", "max")

_METHOD_COLORS = {"fixed": (214, 39, 40), "relay": (44, 160, 44), "gradient": (148, 103, 189),
                  "oracle": (140, 86, 75), "all": (31, 119, 180)}
_LEVEL_COLORS = {"completed": (127, 127, 127), "clean": (31, 119, 180), "smooth": (44, 160, 44),
                 "drivable": (214, 39, 40)}


def _setting_index(summary) -> np.ndarray:
    if "setting" in summary:
        s = summary["setting"].to_numpy()
        if np.issubdtype(s.dtype, np.integer):
            return s.astype(np.int64)
    return np.arange(len(summary), dtype=np.int64)


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.4g}"
    return str(v)


def setting_labels(summary) -> list[str]:
    """One line per summary row, e.g. ``"setting 3: relay J_th=0.9 <base speed>=0.3 dq7=0.01 family=planar"``.

    It names the method and family, the relay's axes (:data:`jaxik.stats.RELAY_AXES`) and ``dq7``, and every other
    setting column that varies across the summary's rows.
    """
    idx = _setting_index(summary)
    shown = [c for c in (*RELAY_AXES, "dq7") if c in summary]
    shown += [c for c in setting_columns() if c in summary and c not in shown and c != "method"
              and summary[c].nunique(dropna=False) > 1]
    names = summary["setting"].astype(str).tolist() if "setting" in summary else [str(k) for k in idx]
    out = []
    for name, (_, row) in zip(names, summary.iterrows()):
        head = [f"setting {name}:"]
        if "method" in summary:
            head.append(str(row["method"]))
        params = [f"{c}={_fmt(row[c])}" for c in shown]
        if "family" in summary:
            params.append(f"family={row['family']}")
        out.append(" ".join(head + params))
    return out


def level_rates(summary, runs=None):
    """Per summary row, each success level of :data:`jaxik.engine._metrics.LEVELS`:
    ``{level}_rate``, ``{level}_lo``, ``{level}_hi`` (95 % Wilson) and ``n``.

    The summary's own ``{level}_rate/_lo/_hi`` columns, which :func:`jaxik.stats.summarize`
    computed, are taken as they are. Only a level the summary lacks (a summary written
    before the levels existed) is counted from the runs table's level column per (family,
    setting), with :func:`jaxik.stats._stats.wilson`'s interval; a level in neither is
    left out. A level the row's method does not assess is NaN (the summary's, and the
    count's: :func:`jaxik.stats.assessed_levels`); the settings table prints it "–".
    """
    out = pd.DataFrame(index=summary.index)
    keys = [c for c in ("family", "setting") if c in summary]
    n = summary["n"].to_numpy(np.float64) if "n" in summary else None
    grouped = None
    if runs is not None and len(runs) and keys and all(k in runs for k in keys):
        grouped = runs.groupby(keys, sort=False)
    for lv in LEVELS:
        if all(f"{lv}_{x}" in summary for x in ("rate", "lo", "hi")):
            for x in ("rate", "lo", "hi"):
                out[f"{lv}_{x}"] = summary[f"{lv}_{x}"].to_numpy(np.float64)
        elif grouped is not None and lv in runs:
            agg = grouped[lv].agg(["sum", "count"])
            idx = pd.MultiIndex.from_frame(summary[keys]) if len(keys) > 1 else summary[keys[0]]
            agg = agg.reindex(idx)
            k, cnt = agg["sum"].to_numpy(np.float64), agg["count"].to_numpy(np.float64)
            lo, hi = wilson(k, cnt)
            judged = (summary["method"].map({m: lv in assessed_levels(m) for m in summary["method"].unique()})
                      .to_numpy(bool) if "method" in summary else np.ones(len(summary), bool))
            out[f"{lv}_rate"], out[f"{lv}_lo"], out[f"{lv}_hi"] = (
                np.where(judged, v, np.nan) for v in (k / np.maximum(cnt, 1), lo, hi))
            n = cnt if n is None else n
    out["n"] = n if n is not None else np.nan
    return out.reset_index(drop=True)


def axis_note(summary) -> str:
    """What the bars' x positions are: ``"x = setting: 0 fixed base · 1 seed's relay · 2–5 relay grid"``
    (runs of rows with one label are merged)."""
    idx = _setting_index(summary)
    lab = summary["label"].astype(str).tolist() if "label" in summary else [""] * len(summary)
    fam = summary["family"].astype(str).tolist() if "family" in summary else [""] * len(summary)
    several = len(set(fam)) > 1
    parts: list[tuple[int, int, str]] = []
    for pos, (k, l, f) in enumerate(zip(idx, lab, fam)):
        name = (l or "") + (f" /{f}" if several else "")
        if parts and parts[-1][2] == name and idx[parts[-1][1]] + 1 == k:
            parts[-1] = (parts[-1][0], pos, name)
        else:
            parts.append((pos, pos, name))
    text = " · ".join(f"{idx[a]}{'' if a == b else f'–{idx[b]}'} {n}".strip() for a, b, n in parts)
    pos = "" if np.array_equal(idx, np.arange(len(idx))) else " (bars at row positions 0..n−1)"
    return f"x = setting{pos}: {text}"


def _settings_table(summary, labels: list[str], levels) -> str:
    lv = [x for x in LEVELS if f"{x}_rate" in levels]
    head = "| row | setting | n | " + " | ".join(f"{x} rate (95 % CI)" for x in lv) + " | description |"
    lines = ["# Settings and success levels", "",
             "Rates over the n runs of each setting (family), with 95 % Wilson intervals; "
             "the levels nest: drivable ⊂ smooth ⊂ clean ⊂ completed (docs/method.md).", "",
             head, "|" + "---|" * (4 + len(lv))]
    for pos, (k, (_, row), lab) in enumerate(zip(_setting_index(summary), levels.iterrows(), labels)):
        n = int(row["n"]) if np.isfinite(row["n"]) else ""
        cells = [f"{row[f'{x}_rate']:.3f} [{row[f'{x}_lo']:.3f}, {row[f'{x}_hi']:.3f}]"
                 if np.isfinite(row[f"{x}_rate"]) else "–" for x in lv]
        lines.append(f"| {pos} | {k} | {n} | {' | '.join(cells)} | {md_cell(lab.split(':', 1)[-1].strip())} |")
    return "\n".join(lines) + "\n"


def _histogram(x: np.ndarray, integer: bool) -> np.ndarray:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return np.array([0.0, 1.0])
    if integer and x.max() - x.min() < HIST_BINS:
        return np.arange(np.floor(x.min()), np.ceil(x.max()) + 2) - 0.5
    return np.histogram_bin_edges(x, bins=HIST_BINS)


def log_overview(rec: rr.RecordingStream, summary=None, runs=None) -> None:
    """Log the sweep overview: static bar charts by setting (visible on any timeline),
    the same aggregates over the ``setting`` timeline, and histograms.

    Args:
        rec: the recording stream.
        summary: the per-setting table of :func:`jaxik.stats._stats.summarize` (or None).
        runs: the runs table (one row per trajectory × setting; or None), for the
            success levels missing from the summary and the histograms of
            ``base_travel``, ``contour_max`` and ``jumps`` (each method's share of its runs).
    """
    if summary is not None and len(summary):
        idx = rr.TimeColumn(SETTING_TIMELINE, sequence=_setting_index(summary))
        pos = np.arange(len(summary), dtype=np.float64)

        def series(entity, values, name, color=None, width=None):
            values = np.asarray(values, np.float64)
            values = np.where(np.isfinite(values), values, np.nan)
            rec.log(entity, rr.SeriesLines(names=name, colors=color, widths=width), static=True)
            rec.log(entity, rr.SeriesPoints(names=name, colors=color, marker_sizes=3.0), static=True)
            rec.send_columns(entity, indexes=[idx], columns=rr.Scalars.columns(scalars=values))

        levels = level_rates(summary, runs)
        for lv in LEVELS:
            if f"{lv}_rate" not in levels:
                continue
            rec.log(_path("overview/levels", lv),
                    rr.BarChart(levels[f"{lv}_rate"].to_numpy(np.float64), abscissa=pos,
                                color=_LEVEL_COLORS[lv]), static=True)
        for i, name in enumerate(RATES.values()):
            if f"{name}_rate" not in summary:
                continue
            color = _JOINT_COLORS[i % len(_JOINT_COLORS)]
            series(_path("overview/rates", name), summary[f"{name}_rate"], f"{name} rate", color, 2.0)
            for bound in ("lo", "hi"):
                if f"{name}_{bound}" in summary:
                    series(_path("overview/rates", name, bound), summary[f"{name}_{bound}"], f"{name} {bound}",
                           color, 0.5)
            # Static copy per setting: visible whatever timeline the time panel shows.
            rec.log(_path("overview/by_setting", name),
                    rr.BarChart(summary[f"{name}_rate"].to_numpy(np.float64), abscissa=pos, color=color), static=True)
        for m in REALS:
            for st in REAL_STATS:
                if f"{m}_{st}" in summary:
                    series(_path("overview", m, st), summary[f"{m}_{st}"], f"{m} {st}")
        if "n" in summary:
            series("overview/n", summary["n"], "trajectories")
        labels = setting_labels(summary)
        rec.send_columns("overview/settings", indexes=[idx],
                         columns=rr.TextLog.columns(text=labels, level=["INFO"] * len(labels)))
        rec.log("overview/settings_table", rr.TextDocument(_settings_table(summary, labels, levels),
                                                           media_type=rr.MediaType.MARKDOWN), static=True)

    if runs is not None and len(runs):
        groups = (list(runs.groupby("method", sort=True)) if "method" in runs else [("all", runs)])
        for h in HISTOGRAMS:
            if h not in runs:
                continue
            x_all = runs[h].to_numpy(np.float64)
            edges = _histogram(x_all, integer=h == "jumps")
            centres, widths = (edges[1:] + edges[:-1]) / 2, np.diff(edges)
            doc = [f"# {h}", "", "Each method's share of its own runs per bin (methods differ in run counts).", "",
                   f"bin edges: {', '.join(f'{e:.4g}' for e in edges)}", "",
                   "| method | n | counts |", "|---|---|---|"]
            for method, g in groups:
                x = g[h].to_numpy(np.float64)
                counts, _ = np.histogram(x[np.isfinite(x)], bins=edges)
                share = counts / max(len(x), 1)
                rec.log(_path("overview/hist", h, str(method)),
                        rr.BarChart(share, abscissa=centres, widths=widths,
                                    color=_METHOD_COLORS.get(str(method), (127, 127, 127))), static=True)
                doc.append(f"| {method} | {len(x)} | {' '.join(str(int(c)) for c in counts)} |")
            rec.log(_path("overview/hist", h, "bins"),
                    rr.TextDocument("\n".join(doc) + "\n", media_type=rr.MediaType.MARKDOWN), static=True)


def log_findings(rec: rr.RecordingStream, markdown: str) -> None:
    """Log the report's findings as a markdown document at ``findings``."""
    rec.log("findings", rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)

