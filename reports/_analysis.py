"""The numbers of a report: the per-setting summary, setting labels, relay-vs-fixed
comparisons and the findings, all computed from the runs table.

Every rate is ``k/n`` over the runs of one (family, setting) with its 95 % Wilson
interval (:func:`jaxik._stats.summarize`); a difference of two rates carries Newcombe's
hybrid score interval built from the two Wilson intervals (Newcombe 1998, method 10).
The fixed base and the relay run on the same trajectories, so treating them as
independent samples makes the difference interval conservative, never too narrow.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from jaxik._stats import summarize, wilson
from jaxik._table import INDICATORS, JOINTS6, JOINTS7, SETTING_COLUMNS

from ._load import METHODS

# Parameters that only the relay generator reads: the fixed base ignores them.
GEN_COLUMNS = ("J_th", "q7_dot", "dq7") + tuple(f"{j}_on" for j in INDICATORS)
# The seed's generator settings (docs/method.md, "Parameters used in the seed").
SEED_GEN = {"J_th": 0.9, "q7_dot": 0.3, "dq7": 0.01, **{f"{j}_on": True for j in INDICATORS}}
RATE_NAMES = ("clean", "jump", "violation", "dead_end", "unreachable")
RATE_TITLES = {"clean": "clean completion", "completed": "completion", "jump": "jump",
               "violation": "limit violation", "dead_end": "dead end", "unreachable": "unreachable"}
DEFAULT_ROBUST_LEVEL = 0.9


# ---------------------------------------------------------------- formatting
def fmt_pct(x: float) -> str:
    return f"{100 * float(x):.1f}"


def fmt_rate(p: float, lo: float, hi: float) -> str:
    """A rate with its interval as written everywhere in the report: ``87.5 % [64.0, 96.5]``."""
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
    return [c for c in SETTING_COLUMNS
            if c != "method" and c in frame.columns and frame[c].nunique(dropna=False) > 1]


def summary_table(runs: pd.DataFrame) -> pd.DataFrame:
    """The per-(family, setting) summary: :func:`jaxik._stats.summarize` plus relay use
    (median/p95 of base direction changes, median moving fraction), a ``label`` and the
    list of parameters varied within each (family, method)."""
    summ = summarize(runs, by=("family", "setting"))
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
    order = {m: i for i, m in enumerate(METHODS)}
    summ["_m"] = summ["method"].map(order)
    summ = summ.sort_values(["family", "_m", "setting"]).drop(columns="_m").reset_index(drop=True)
    summ.attrs["varied"] = varied
    return summ


def _counts(runs: pd.DataFrame, fam, setting) -> pd.DataFrame:
    return runs[(runs["family"] == fam) & (runs["setting"] == setting)]


def is_seed_setting(row) -> bool:
    for c, v in SEED_GEN.items():
        if c not in row or pd.isna(row[c]):
            return False
        if isinstance(v, bool):
            if bool(row[c]) != v:
                return False
        elif not np.isclose(float(row[c]), v, rtol=1e-6, atol=1e-9):
            return False
    return True


def best_setting(rows: pd.DataFrame):
    """The setting with the highest clean-rate lower bound (then rate, then least base travel)."""
    if len(rows) == 0:
        return None
    key = rows.assign(_t=-rows["base_travel_median"]).sort_values(
        ["clean_lo", "clean_rate", "_t", "setting"], ascending=[False, False, False, True])
    return key.iloc[0]


def matched_fixed(summ: pd.DataFrame, relay_row):
    """The fixed-base setting of the same family that agrees with ``relay_row`` on every
    setting column the fixed base reads (all but the generator's); ``None`` if there is
    none. With several (a fixed base crossed with a generator grid) the first is used:
    they are the same runs."""
    fixed = summ[(summ["family"] == relay_row["family"]) & (summ["method"] == "fixed")]
    if len(fixed) == 0:
        return None
    cols = [c for c in SETTING_COLUMNS if c not in GEN_COLUMNS and c != "method"
            and c in fixed.columns and c in relay_row.index]
    ok = np.ones(len(fixed), bool)
    for c in cols:
        a, b = fixed[c].to_numpy(), relay_row[c]
        ok &= (a == b) if not isinstance(b, (float, np.floating)) else np.isclose(a.astype(float), float(b))
    if ok.any():
        return fixed[ok].iloc[0]
    return fixed.iloc[0] if len(fixed) == 1 else None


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


def _list(items, limit=5):
    items = list(items)
    shown = items[:limit]
    more = len(items) - len(shown)
    text = "; ".join(shown)
    return text + (f"; and {more} more" if more > 0 else "")


def overview(runs: pd.DataFrame, summ: pd.DataFrame) -> Finding:
    fams = list(dict.fromkeys(summ["family"]))
    parts = []
    for fam in fams:
        r = runs[runs["family"] == fam]
        s = summ[summ["family"] == fam]
        ntraj = r["trajectory"].nunique() if "trajectory" in r.columns else int(s["n"].max())
        methods = ", ".join(f"{(s['method'] == m).sum()} {m}" for m in METHODS if (s["method"] == m).any())
        parts.append(f"{fam}: {ntraj} trajectories × {len(s)} settings ({methods})")
    text = (f"The sweep holds {len(runs)} runs (one per trajectory and setting) in "
            f"{len(fams)} path famil{'y' if len(fams) == 1 else 'ies'}: " + "; ".join(parts) + ".")
    return Finding("overview", None, text, {"runs": int(len(runs)), "families": fams, "settings": int(len(summ))})


def robust_findings(summ_f: pd.DataFrame, fam: str, level: float) -> list[Finding]:
    out = []
    for method in METHODS:
        rows = summ_f[summ_f["method"] == method]
        if len(rows) == 0:
            continue
        robust = rows[rows["clean_lo"] >= level].sort_values("clean_lo", ascending=False)
        best = best_setting(rows)
        verb = "is" if (len(robust) == 1 or len(rows) == 1) else "are"
        head = (f"{len(robust)} of {len(rows)} {method} setting{'s' if len(rows) != 1 else ''} {verb} robust (lower 95 % bound of the clean-completion rate "
                f"≥ {fmt_pct(level)} %)")
        if len(robust):
            head += ": " + _list(f"{r['label']} ({_rate_text(r, 'clean')})" for _, r in robust.iterrows())
        head += "."
        if len(rows) > 1:
            head += (f" The best {method} setting is {best['label']}: clean completion "
                     f"{_rate_text(best, 'clean')} over {int(best['n'])} trajectories.")
        else:
            head += f" Its clean-completion rate is {_rate_text(best, 'clean')} over {int(best['n'])} trajectories."
        out.append(Finding("robust", fam, head, {
            "method": method, "level": level, "robust_settings": [int(s) for s in robust["setting"]],
            "best_setting": int(best["setting"]), "best_label": best["label"], "best_clean": _rate_values(best, "clean"),
        }))
    return out


def reference_settings(summ_f: pd.DataFrame):
    """The relay settings the report looks at closely: the seed's (if swept) and the best."""
    relay = summ_f[summ_f["method"] == "relay"]
    refs = []
    seed = relay[[is_seed_setting(r) for _, r in relay.iterrows()]] if len(relay) else relay
    if len(seed):
        refs.append(("the seed's settings", seed.iloc[0]))
    best = best_setting(relay)
    if best is not None and not any(r["setting"] == best["setting"] for _, r in refs):
        refs.append(("the best relay setting", best))
    return refs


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
            parts.append(f"{RATE_TITLES[rate]} {_rate_text(r, rate)} against {_rate_text(f, rate)} "
                         f"({fmt_diff(d, lo, hi)})")
        text = (f"With {name} ({r['label']}) against the fixed base ({f['label']}): " + "; ".join(parts) + ".")
        sig = [k for k, v in vals.items() if isinstance(v, dict) and (v["lo"] > 0 or v["hi"] < 0)]
        if sig:
            text += " The interval of the difference excludes 0 for " + ", ".join(RATE_TITLES[k] for k in sig) + "."
        else:
            text += " No difference is significant at 95 %."
        out.append(Finding("comparison", fam, text, vals))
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
                           f"Of {total} relay settings, {len(better)} complete cleanly significantly more often "
                           f"than the fixed base and {len(worse)} significantly less often (95 % interval of the "
                           f"difference above or below 0).",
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
                        f"The relay does not chatter: the median number of base direction changes is 0 in every "
                        f"relay setting (largest p95: {fmt_real(p95)}).", {"max_median": 0.0, "max_p95": p95})]
    items = [f"{r['label']} (median {fmt_real(r['base_direction_changes_median'])} direction changes per "
             f"trajectory, p95 {fmt_real(r['base_direction_changes_p95'])}, base moving "
             f"{fmt_pct(r['base_moving_fraction_median'])} % of the time)" for _, r in ranked.head(top).iterrows()]
    low = ranked.iloc[-1]
    text = ("The relay chatters most (base direction changes, i.e. reversals of the vehicle) at " + _list(items, top)
            + "." + (f" It chatters least at {low['label']} (median {fmt_real(low['base_direction_changes_median'])})."
                     if len(ranked) > top else ""))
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


def _n(k: int, noun: str) -> str:
    return f"{k} {noun}{'' if k == 1 else 's'}"


def _ranked(d: dict, runs: dict, unit: str, limit=3):
    items = sorted(((k, v) for k, v in d.items() if v > 0), key=lambda kv: (-kv[1], kv[0]))[:limit]
    return [f"{k} ({v} {unit} in {_n(runs[k], 'run')})" for k, v in items]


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
        causes = []
        if row["method"] == "relay" or dead:
            causes.append(f"{dead} stop at a dead end (every base move would raise J)")
        causes += [f"{unr} stop because the pose is out of reach",
                   f"{b['completed_with_jump']} complete with a jump",
                   f"{b['completed_with_violation_only']} complete with a limit violation but no jump"]
        text = (f"At {name} ({row['label']}), {b['not_clean']} of {_n(b['n'], 'run')} "
                f"{'is' if b['not_clean'] == 1 else 'are'} not clean: " + ", ".join(causes[:-1])
                + " and " + causes[-1] + ".")
        jumps = _ranked(b["jumps"], b["jump_runs"], "jump(s)")
        if jumps:
            text += " Joints that jump most: " + ", ".join(jumps) + "."
        viol = _ranked(b["violation_steps"], b["violation_runs"], "steps beyond the limit")
        if viol:
            text += " Joints that violate their limits most: " + ", ".join(viol) + "."
        above = sorted(((k, v) for k, v in b["time_above_mean"].items() if v > 0), key=lambda kv: (-kv[1], kv[0]))[:3]
        if above:
            text += (" Indicators above J_th the longest: "
                     + ", ".join(f"{k} ({v:.3g} s per run on average, above in {_n(b['time_above_runs'][k], 'run')})"
                                 for k, v in above) + ".")
        out.append(Finding("failures", fam, text, {"setting": int(row["setting"]), **b}))
    return out


def findings(runs: pd.DataFrame, summ: pd.DataFrame, robust_level: float = DEFAULT_ROBUST_LEVEL) -> list[Finding]:
    """All findings of a sweep, family by family."""
    out = [overview(runs, summ)]
    for fam in dict.fromkeys(summ["family"]):
        s = summ[summ["family"] == fam]
        out += robust_findings(s, fam, robust_level)
        out += comparison_findings(runs, s, fam)
        out += chatter_findings(s, fam)
        out += failure_findings(runs, s, fam)
    return out
