"""The numbers of a report: the per-setting summary, setting labels, relay-vs-fixed
comparisons and the findings, all computed from the runs table.

Every rate is ``k/n`` over the runs of one (family, setting) with its 95 % Wilson
interval (:func:`jaxik.stats.summarize`); a difference of two rates carries Newcombe's
hybrid score interval built from the two Wilson intervals (Newcombe 1998, method 10).
The fixed base and the relay run on the same trajectories, so treating them as
independent samples makes the difference interval conservative, never too narrow.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from jaxik.stats import DRIVE_SLACK, LEVELS, assessed_levels, best_setting, derived_columns, matched_fixed, summarize, wilson
from jaxik.stats import representatives as reference_settings
from jaxik.table import INDICATORS, JOINTS6, JOINTS7, setting_columns

from ._load import methods
RATE_NAMES = ("clean", "jump", "violation", "dead_end", "unreachable")
RATE_TITLES = {"clean": "clean completion", "completed": "completion", "jump": "jump",
               "violation": "limit violation", "dead_end": "dead end", "unreachable": "unreachable",
               "smooth": "smooth", "drivable": "drivable"}
# The success levels, strictest first: the report leads with the strictest one
# (docs/method.md, "Success levels"); only those the runs table has are shown.
STRICT_FIRST = tuple(reversed(LEVELS))
# Why a run misses the strictest level: the first level it fails and the reason, in the
# order the levels are built (jaxik.engine._metrics.finalize). One mode per run, so the shares
# of the modes add up to the share of runs that are not drivable.
FAILURE_MODES = ("dead end", "unreachable", "jump", "limit violation", "joint reversals",
                 "program speed over its drive", "contour error over contour_tol")


def levels(frame: pd.DataFrame) -> tuple[str, ...]:
    """The success levels present in ``frame`` (``{level}_rate`` or a ``level`` column), strictest first."""
    return tuple(lv for lv in STRICT_FIRST if f"{lv}_rate" in frame.columns or lv in frame.columns)


def failure_mode(runs: pd.DataFrame) -> pd.Series:
    """Per run: the first reason it misses the strictest level (one of :data:`FAILURE_MODES`),
    or ``""`` for a drivable run."""
    r = derived_columns(runs)
    mode = np.full(len(r), "", dtype=object)
    unset = np.ones(len(r), bool)

    def mark(cond, name):
        nonlocal unset
        c = np.asarray(cond, bool) & unset
        mode[c] = name
        unset &= ~c

    mark(r["stop_reason"].astype(str) == "dead end", "dead end")
    mark(~r["completed"].astype(bool), "unreachable")
    mark(r["has_jump"].astype(bool), "jump")
    mark(r["has_violation"].astype(bool), "limit violation")
    # A level a row's method does not assess (the oracle's smooth, drivable) is no failure.
    methods = r["method"] if "method" in r else pd.Series("", index=r.index)
    judged = {lv: methods.map({m: lv in assessed_levels(m) for m in methods.unique()}).to_numpy(bool)
              for lv in ("smooth", "drivable")}
    if "smooth" in r:
        mark(~r["smooth"].astype(bool) & judged["smooth"], "joint reversals")
    if "drivable" in r:
        slack = 1 + DRIVE_SLACK
        over = np.zeros(len(r), bool)
        for c in ("speed_ratio", "speed_ratio_q7"):
            if c in r:
                over |= r[c].to_numpy(float) > slack
        mark(~r["drivable"].astype(bool) & judged["drivable"] & over, "program speed over its drive")
        mark(~r["drivable"].astype(bool) & judged["drivable"], "contour error over contour_tol")
    return pd.Series(mode, index=runs.index)


def fmt_ci_short(lo: float, hi: float) -> str:
    """A rate's interval in percent: ``[0–0.4]``, ``[49.1–55.3]``. The exact bounds 0 and
    100 print bare; every other bound keeps one decimal, so the upper bound at k = 0
    (0.38 % for n = 1000) never prints as 0."""
    def one(x):
        v = 100 * float(x)
        return f"{v:.0f}" if v in (0.0, 100.0) else f"{v:.1f}"
    return f"[{one(lo)}–{one(hi)}]"
DEFAULT_ROBUST_LEVEL = 0.9


# ---------------------------------------------------------------- formatting
def fmt_pct(x: float) -> str:
    return f"{100 * float(x):.1f}"


NOT_ASSESSED = "–"


def fmt_rate(p: float, lo: float, hi: float) -> str:
    """A rate with its interval as written everywhere in the report: ``87.5 % [64.0, 96.5]``;
    a level the method does not assess (a NaN rate, jaxik.stats.summarize) is "–", never a number."""
    if not np.isfinite(float(p)):
        return NOT_ASSESSED
    return f"{fmt_pct(p)} % [{fmt_pct(lo)}, {fmt_pct(hi)}]"


def fmt_real(x: float) -> str:
    """Real metrics: four significant digits."""
    return f"{float(x):.4g}"


def fmt_diff(d: float, lo: float, hi: float) -> str:
    s = lambda v: f"{100 * v:+.1f}"  # noqa: E731
    return f"{s(d)} points [{s(lo)}, {s(hi)}]"


def fmt_param(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "on" if v else "off"
    if isinstance(v, (int, float, np.integer, np.floating)):
        return f"{float(v):.4g}"
    return str(v)


# ---------------------------------------------------------------- statistics
def newcombe(k1, n1, k2, n2):
    """Difference ``p1 − p2`` of two rates and its 95 % hybrid score interval."""
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = (float(v) for v in wilson(k1, n1))
    l2, u2 = (float(v) for v in wilson(k2, n2))
    d = p1 - p2
    lo = d - np.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2)
    hi = d + np.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)
    return float(d), float(max(lo, -1.0)), float(min(hi, 1.0))


def varying_columns(frame: pd.DataFrame) -> list[str]:
    """Setting columns (other than ``method``) that take more than one value in ``frame``."""
    return [c for c in setting_columns()
            if c != "method" and c in frame.columns and frame[c].nunique(dropna=False) > 1]


def summary_table(runs: pd.DataFrame, summary: pd.DataFrame | None = None) -> pd.DataFrame:
    """The per-(family, setting) summary: :func:`jaxik.stats.summarize` (``summary`` when
    the caller computed it already) plus relay use (median/p95 of base direction changes,
    median moving fraction), a ``label`` and the parameters varied within each (family, method)."""
    summ = summarize(runs, by=("family", "setting")) if summary is None else summary.drop(columns="label", errors="ignore")
    g = runs.groupby(["family", "setting"], sort=True)
    extra = pd.DataFrame({
        "base_direction_changes_median": g["base_direction_changes"].median(),
        "base_direction_changes_p95": g["base_direction_changes"].quantile(0.95),
        "base_moving_fraction_median": g["base_moving_fraction"].median(),
    }).reset_index()
    summ = summ.merge(extra, on=["family", "setting"], how="left")
    # summarize keeps only constant-within-group setting columns; a setting is constant by
    # construction, so every setting column present in runs is there.
    labels, varied = {}, {}
    for (fam, method), rows in runs.groupby(["family", "method"], sort=True):
        cols = varying_columns(rows)
        varied[(fam, method)] = cols
        for s, first in rows.groupby("setting").head(1).set_index("setting").iterrows():
            parts = [f"{c}={fmt_param(first[c])}" for c in cols]
            labels[(fam, s)] = method + (" " + " ".join(parts) if parts else "")
    summ["label"] = [labels[(f, s)] for f, s in zip(summ["family"], summ["setting"])]
    order = {m: i for i, m in enumerate(methods(runs))}
    summ["_m"] = summ["method"].map(order)
    summ = summ.sort_values(["family", "_m", "setting"]).drop(columns="_m").reset_index(drop=True)
    summ.attrs["varied"] = varied
    return summ


def _counts(runs: pd.DataFrame, fam, setting) -> pd.DataFrame:
    return runs[(runs["family"] == fam) & (runs["setting"] == setting)]


# ---------------------------------------------------------------- findings
@dataclass
class Finding:
    """One plain sentence (or a few) computed from the data, with the numbers it quotes."""

    topic: str  # overview | robust | comparison | chatter | failures | paper | note
    family: str | None
    text: str
    values: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"topic": self.topic, "family": self.family, "text": self.text, "values": self.values}


def _rate_values(row, name):
    return {"rate": float(row[f"{name}_rate"]), "lo": float(row[f"{name}_lo"]), "hi": float(row[f"{name}_hi"])}


def _rate_text(row, name):
    return fmt_rate(row[f"{name}_rate"], row[f"{name}_lo"], row[f"{name}_hi"])


def overview(runs: pd.DataFrame, summ: pd.DataFrame) -> Finding:
    fams = list(dict.fromkeys(summ["family"]))
    shapes = {}
    for fam in fams:
        r = runs[runs["family"] == fam]
        s = summ[summ["family"] == fam]
        ntraj = r["trajectory"].nunique() if "trajectory" in r.columns else int(s["n"].max())
        if s["n"].nunique() <= 1:
            counts = ", ".join(f"{(s['method'] == m).sum()} {m}" for m in methods(s))
            shapes[fam] = f"{ntraj} trajectories × {len(s)} settings ({counts})"
        else:  # groups with their own trajectories (ids 0..n-1): one term per n, most paths first
            terms = []
            for n, g in sorted(s.groupby("n"), key=lambda x: -x[0]):
                counts = ", ".join(f"{(g['method'] == m).sum()} {m}" for m in methods(g))
                terms.append(f"{int(n)} trajectories × {len(g)} setting{'s' if len(g) > 1 else ''} ({counts})")
            shapes[fam] = " + ".join(terms)
    if len(set(shapes.values())) == 1 and len(fams) > 1:
        what = f"{len(fams)} families ({', '.join(fams)}) of {shapes[fams[0]]}"
    else:
        what = "; ".join(f"{fam}: {v}" for fam, v in shapes.items())
    text = f"{len(runs)} runs, one per trajectory and setting: {what}."
    return Finding("overview", None, text, {"runs": int(len(runs)), "families": fams, "settings": int(len(summ))})


def robust_findings(summ_f: pd.DataFrame, fam: str, level: float) -> list[Finding]:
    out = []
    strict = levels(summ_f)[0] if levels(summ_f) else "clean"
    for method in methods(summ_f):
        rows = summ_f[summ_f["method"] == method]
        if len(rows) == 0:
            continue
        robust = rows[rows["clean_lo"] >= level].sort_values("clean_lo", ascending=False)
        best = best_setting(rows)
        plural = "s" if len(rows) != 1 else ""
        text = f"{len(robust)} of {len(rows)} {method} setting{plural} robust (clean lower bound ≥ {fmt_pct(level)} %)"
        if len(rows) > 1:
            text += f"; best by the {strict} level: {best['label']}, {_rate_text(best, strict)}."
        else:
            text += f"; clean {_rate_text(best, 'clean')}."
        out.append(Finding("robust", fam, text, {
            "method": method, "level": level, "robust_settings": [int(s) for s in robust["setting"]],
            "best_setting": int(best["setting"]), "best_label": best["label"], "best_by": strict,
            "best_clean": _rate_values(best, "clean"), "best_strictest": _rate_values(best, strict),
        }))
    return out


def comparison_findings(runs, summ_f: pd.DataFrame, fam: str) -> list[Finding]:
    relay = summ_f[summ_f["method"] == "relay"]
    fixed = summ_f[summ_f["method"] == "fixed"]
    if len(relay) == 0 or len(fixed) == 0:
        missing = "relay" if len(relay) == 0 else "fixed-base"
        return [Finding("comparison", fam, f"No relay-vs-fixed comparison: the sweep has no {missing} setting here.")]
    out = []
    for name, r in reference_settings(summ_f):
        f = matched_fixed(summ_f, r)
        if f is None:
            continue
        vals = {"relay_setting": int(r["setting"]), "fixed_setting": int(f["setting"])}
        parts = []
        for rate in ("clean", "jump", "violation"):
            k1, n1 = r[f"{rate}_rate"] * r["n"], r["n"]
            k2, n2 = f[f"{rate}_rate"] * f["n"], f["n"]
            d, lo, hi = newcombe(round(k1), n1, round(k2), n2)
            vals[rate] = {"relay": _rate_values(r, rate), "fixed": _rate_values(f, rate), "diff": d, "lo": lo, "hi": hi}
            parts.append(f"{RATE_TITLES[rate]} {fmt_diff(d, lo, hi)}")
        out.append(Finding("comparison", fam, f"{name.capitalize()} ({r['label']}) minus the fixed base: "
                           + ", ".join(parts) + ".", vals))
        if "stop_time" in runs.columns:  # like for like: say when the two are measured over different times
            t_r = float(_counts(runs, fam, r["setting"])["stop_time"].median())
            t_f = float(_counts(runs, fam, f["setting"])["stop_time"].median())
            vals["stop_time_median"] = {"relay": t_r, "fixed": t_f}
            if not np.isclose(t_r, t_f, rtol=0.05):
                out.append(Finding("comparison", fam,
                                   f"The runs stop at different times (median {t_r:.2f} s relay, {t_f:.2f} s fixed): "
                                   "contour errors and per-second rates cover each run until its stop.",
                                   {"stop_time_median": vals["stop_time_median"]}))
    # Every relay setting against its own fixed baseline: how many are clearly better?
    better, worse, total = [], [], 0
    for _, r in relay.iterrows():
        f = matched_fixed(summ_f, r)
        if f is None:
            continue
        total += 1
        d, lo, hi = newcombe(round(r["clean_rate"] * r["n"]), r["n"], round(f["clean_rate"] * f["n"]), f["n"])
        if lo > 0:
            better.append(int(r["setting"]))
        elif hi < 0:
            worse.append(int(r["setting"]))
    if total > 1:
        out.append(Finding("comparison", fam,
                           f"Of {total} relay settings, {len(better)} are clean significantly more often than the "
                           f"fixed base and {len(worse)} less often (95 % interval of the difference).",
                           {"better": better, "worse": worse, "compared": total}))
    return out


def chatter_findings(summ_f: pd.DataFrame, fam: str, top: int = 3) -> list[Finding]:
    relay = summ_f[summ_f["method"] == "relay"]
    if len(relay) == 0:
        return []
    ranked = relay.sort_values(["base_direction_changes_median", "base_direction_changes_p95", "setting"],
                               ascending=[False, False, True])
    if float(ranked["base_direction_changes_median"].max()) == 0:
        p95 = float(ranked["base_direction_changes_p95"].max())
        return [Finding("chatter", fam,
                        f"The relay does not chatter: median 0 base direction changes in every relay setting "
                        f"(largest p95: {fmt_real(p95)}).", {"max_median": 0.0, "max_p95": p95})]
    r = ranked.iloc[0]
    switches = (f", {fmt_real(r['base_switch_rate_mean'])} on/off switches/s" if "base_switch_rate_mean" in r else "")
    text = (f"Most chatter: {r['label']}, median {fmt_real(r['base_direction_changes_median'])} base direction "
            f"changes per trajectory{switches} (per setting: the motion table).")
    return [Finding("chatter", fam, text, {
        "top_settings": [int(s) for s in ranked.head(top)["setting"]],
        "top_medians": [float(v) for v in ranked.head(top)["base_direction_changes_median"]]})]


def failure_breakdown(rows: pd.DataFrame) -> dict:
    """Why runs of one setting are not clean, and which joints and indicators are involved."""
    n = len(rows)
    completed = rows["completed"].astype(bool)
    jump = rows["has_jump"].astype(bool)
    viol = rows["has_violation"].astype(bool)
    out = {
        "n": n,
        "not_clean": int((~rows["clean"].astype(bool)).sum()),
        "stop_reasons": {str(k): int(v) for k, v in rows["stop_reason"].value_counts().sort_index().items()},
        "completed_with_jump": int((completed & jump).sum()),
        "completed_with_violation_only": int((completed & viol & ~jump).sum()),
        "jumps": {j: int(rows[f"jumps_{j}"].sum()) for j in JOINTS6},
        "jump_runs": {j: int((rows[f"jumps_{j}"] > 0).sum()) for j in JOINTS6},
        "violation_steps": {j: int(rows[f"limit_steps_{j}"].sum()) for j in JOINTS7},
        "violation_runs": {j: int((rows[f"limit_steps_{j}"] > 0).sum()) for j in JOINTS7},
        "time_above_mean": {j: float(rows[f"time_above_{j}"].mean()) for j in INDICATORS},
        "time_above_runs": {j: int((rows[f"time_above_{j}"] > 0).sum()) for j in INDICATORS},
    }
    return out


def _top(d: dict) -> str | None:
    items = sorted(((k, v) for k, v in d.items() if v > 0), key=lambda kv: (-kv[1], kv[0]))
    return items[0][0] if items else None


def failure_findings(runs, summ_f: pd.DataFrame, fam: str) -> list[Finding]:
    focus = []
    for name, r in reference_settings(summ_f):
        f = matched_fixed(summ_f, r)
        if f is not None and all(f["setting"] != x["setting"] for _, x in focus):
            focus.append(("the fixed base", f))
        focus.append((name, r))
    if not focus:  # no relay at all: the fixed settings themselves
        focus = [("the fixed base", r) for _, r in summ_f[summ_f["method"] == "fixed"].head(3).iterrows()]
    out = []
    for name, row in focus:
        rows = _counts(runs, fam, row["setting"])
        b = failure_breakdown(rows)
        dead = b["stop_reasons"].get("dead end", 0)
        unr = b["stop_reasons"].get("unreachable", 0)
        causes = ([f"{dead} dead end"] if row["method"] == "relay" or dead else []) + [
            f"{unr} unreachable", f"{b['completed_with_jump']} jump", f"{b['completed_with_violation_only']} limit only"]
        text = f"{name.capitalize()}: {b['not_clean']}/{b['n']} not clean ({', '.join(causes)})"
        jq, vq = _top(b["jumps"]), _top(b["violation_steps"])
        most = ([f"most jumps {jq}"] if jq else []) + ([f"most limit steps {vq}"] if vq else [])
        out.append(Finding("failures", fam, text + ("; " + ", ".join(most) if most else "") + ".",
                           {"setting": int(row["setting"]), **b}))
    return out


def level_findings(runs: pd.DataFrame, summ_f: pd.DataFrame, fam: str) -> list[Finding]:
    """The strictest level's range over the settings and the dominant failure mode; the
    per-setting rates and modes are in the levels table (and in the values)."""
    lv = levels(summ_f)
    if not lv:
        return []
    strict = lv[0]
    r_f = runs[runs["family"] == fam]
    modes = failure_mode(r_f)
    per = []
    for _, row in summ_f.iterrows():
        sel = (r_f["setting"] == row["setting"]).to_numpy()
        m = modes[sel]
        counts = m[m != ""].value_counts()
        v = {"setting": int(row["setting"]), "n": int(sel.sum()), **{lvl: _rate_values(row, lvl) for lvl in lv}}
        if len(counts):
            order = sorted(counts.items(), key=lambda kv: (-kv[1], FAILURE_MODES.index(kv[0])))
            v["dominant"] = {"mode": order[0][0], "runs": int(order[0][1]), "share": order[0][1] / v["n"]}
            v["modes"] = {name: int(c) for name, c in order}
        per.append(v)
    finite = np.isfinite(summ_f[f"{strict}_rate"].astype(float)).to_numpy()
    rated, unrated = summ_f[finite], summ_f[~finite]
    title = RATE_TITLES.get(strict, strict).capitalize()
    if len(rated):
        hi = rated.sort_values([f"{strict}_lo", "setting"], ascending=[False, True]).iloc[0]
        lo = rated.sort_values([f"{strict}_lo", "setting"], ascending=[True, True]).iloc[0]
        text = f"{title}: from {_rate_text(lo, strict)} ({lo['label']})"
        text += f" to {_rate_text(hi, strict)} ({hi['label']})" if hi["setting"] != lo["setting"] else ""
        if len(unrated):
            text += f"; {NOT_ASSESSED} (not assessed) for {', '.join(unrated['label'])}"
    else:  # e.g. an oracle-only sweep: the level is not assessed, never a zero
        r = unrated.iloc[0]
        text = f"{title}: {NOT_ASSESSED} (not assessed by {', '.join(unrated['label'])}); clean {_rate_text(r, 'clean')}"
    allm = modes[modes != ""].value_counts()
    if len(allm):
        text += f"; the commonest failure is {allm.index[0]} ({fmt_pct(allm.iloc[0] / len(modes))} % of runs)"
    return [Finding("levels", fam, text + ".", {"level": strict, "settings": per})]


def motion_findings(summ_f: pd.DataFrame, fam: str) -> list[Finding]:
    """The most reversing setting against the smooth level's bound; per setting: the motion table."""
    if "reversal_rate_max_mean" not in summ_f.columns:
        return []
    r = summ_f.sort_values(["reversal_rate_max_mean", "setting"], ascending=[False, True]).iloc[0]
    thr = ""
    if "max_reversal_rate" in summ_f.columns and summ_f["max_reversal_rate"].nunique() == 1:
        thr = f" (the smooth level allows {fmt_real(summ_f['max_reversal_rate'].iloc[0])}/s)"
    text = (f"Most joint reversals: {r['label']}, the worst joint {fmt_real(r['reversal_rate_max_mean'])}/s on "
            f"average, p95 {fmt_real(r['reversal_rate_max_p95'])}{thr}.")
    return [Finding("motion", fam, text, {"settings": [int(s) for s in summ_f["setting"]],
                                          "most": int(r["setting"])})]


def findings(runs: pd.DataFrame, summ: pd.DataFrame, robust_level: float = DEFAULT_ROBUST_LEVEL) -> list[Finding]:
    """All findings of a sweep, family by family: the levels lead."""
    out = [overview(runs, summ)]
    for fam in dict.fromkeys(summ["family"]):
        s = summ[summ["family"] == fam]
        out += level_findings(runs, s, fam)
        out += motion_findings(s, fam)
        out += robust_findings(s, fam, robust_level)
        out += comparison_findings(runs, s, fam)
        out += chatter_findings(s, fam)
        out += failure_findings(runs, s, fam)
    return out
