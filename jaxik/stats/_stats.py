"""Interval estimates and the per-setting aggregation of a runs table."""

from __future__ import annotations

import numpy as np
import pandas as pd

from jaxik.engine._metrics import DRIVE_SLACK, LEVELS  # noqa: F401 - re-exported by jaxik.stats
from jaxik.batch._table import setting_columns
from jaxik.methods import get as _method, names as _method_names

Z95 = 1.959963984540054

# Rates: a boolean column of the runs table -> its name in the summary. The success
# levels come first, weakest to strictest (jaxik.engine._metrics.LEVELS, docs/method.md
# "Success levels"), then the failure modes.
RATES = {
    "completed": "completed",
    "clean": "clean",
    "smooth": "smooth",
    "drivable": "drivable",
    "has_jump": "jump",
    "has_violation": "violation",
    "dead_end": "dead_end",
    "unreachable": "unreachable",
}
# Real-valued metrics summarised by mean (with t interval), median, p95 and max.
REALS = ("base_travel", "contour_max", "contour_rms", "orientation_max", "progress", "max_abs_q7")
# Per-row rates and speed ratios summarised by mean, p95 and max only (issue 12 item 1):
# reversals per second of each joint, base switches per second and the peak program
# speed against its drive limit (``speed_ratio``: the largest max|q̇_i|/ω_i,max over
# joints 1..6; ``speed_ratio_q7``: max|q̇7|/v7_max). Absent columns are skipped, so a
# table written before these metrics still summarises.
JOINTS6 = tuple(f"q{i}" for i in range(1, 7))
SPREADS = (*(f"reversal_rate_{j}" for j in JOINTS6), "reversal_rate_max", "base_switch_rate",
           "speed_ratio", "speed_ratio_q7")
SPREAD_STATS = ("mean", "p95", "max")


def assessed_levels(method) -> tuple[str, ...]:
    """The success levels ``method`` (a name) assesses: its registry entry's ``levels``
    (jaxik.core._registry.Method); every level for a name the registry does not hold."""
    return _method(method).levels if isinstance(method, str) and method in _method_names() else LEVELS


def derived_columns(runs: pd.DataFrame) -> pd.DataFrame:
    """The per-row columns the summary derives from the runs table: ``reversal_rate_max``
    (the worst joint's reversals per second), ``speed_ratio`` and ``speed_ratio_q7``
    (peak program speed over its drive limit; > 1 means the program asks a drive for more
    than it has). Only those whose inputs are present are added."""
    out = {}
    rev = [f"reversal_rate_{j}" for j in JOINTS6]
    if all(c in runs for c in rev):
        out["reversal_rate_max"] = runs[rev].to_numpy(float).max(axis=1)
    qd, om = [f"max_qdot_{j}" for j in JOINTS6], [f"omega{i}_max" for i in range(1, 7)]
    if all(c in runs for c in qd + om):
        out["speed_ratio"] = (runs[qd].to_numpy(float) / runs[om].to_numpy(float)).max(axis=1)
    if "max_q7dot" in runs and "v7_max" in runs:
        out["speed_ratio_q7"] = runs["max_q7dot"].to_numpy(float) / runs["v7_max"].to_numpy(float)
    return runs.assign(**{k: v for k, v in out.items() if k not in runs})


def wilson(k, n, z: float = Z95):
    """Wilson score interval for ``k`` successes in ``n`` trials: ``(lo, hi)`` arrays.

    ``n = 0`` gives the vacuous interval ``(0, 1)``.
    """
    k = np.asarray(k, float)
    n = np.asarray(n, float)
    safe = np.where(n > 0, n, 1)
    p = k / safe
    denom = 1 + z * z / safe
    centre = (p + z * z / (2 * safe)) / denom
    half = z * np.sqrt(p * (1 - p) / safe + z * z / (4 * safe * safe)) / denom
    # The exact bounds at k = 0 and k = n are 0 and 1; rounding must not move them inside.
    lo = np.where((n > 0) & (k > 0), np.clip(centre - half, 0, 1), 0.0)
    hi = np.where((n > 0) & (k < n), np.clip(centre + half, 0, 1), 1.0)
    return lo, hi


def t_quantile(df: int, p: float = 0.975) -> float:
    """The Student-t quantile ``t_{p, df}`` (SciPy's ``stdtrit``, which ``scipy.stats.t.ppf``
    calls: the same numbers for a third of the import time)."""
    from scipy.special import stdtrit

    return float(stdtrit(df, p))


def mean_interval(x, confidence: float = 0.95):
    """Mean of ``x`` and its Student-t ``confidence`` interval ``(mean, lo, hi)``."""
    x = np.asarray(x, float)
    n = x.size
    if n == 0:
        return np.nan, np.nan, np.nan
    m = float(x.mean())
    if n < 2:
        return m, m, m
    half = t_quantile(n - 1, 0.5 + confidence / 2) * float(x.std(ddof=1)) / np.sqrt(n)
    return m, m - half, m + half


def summarize(runs: pd.DataFrame, by=("setting",)) -> pd.DataFrame:
    """Aggregate a runs table per setting: rates with 95 % Wilson intervals, means with
    t intervals, and median / p95 / max of the real-valued metrics.

    Columns of the result: the grouping keys and every setting column that is constant
    within a group, ``n``; for each rate ``R`` in clean, completed, jump, violation,
    dead_end, unreachable: ``R_rate``, ``R_lo``, ``R_hi``; for each real metric ``M``:
    ``M_mean``, ``M_mean_lo``, ``M_mean_hi``, ``M_median``, ``M_p95``, ``M_max``; for each
    spread ``S`` of :data:`SPREADS` present: ``S_mean``, ``S_p95``, ``S_max``. The rates
    are fractions of ``n`` (the denominator), the levels included (completed, clean,
    smooth, drivable, when the table has them). A level the group's method does not assess
    (:func:`assessed_levels`: the oracle's smooth and drivable) has NaN rate, lo and hi,
    never a zero; ``n`` still counts the rows.
    """
    by = list(by)
    runs = derived_columns(runs)
    rates = {c: n for c, n in RATES.items() if c in runs}
    spreads = [c for c in SPREADS if c in runs]
    rows = []
    for key, g in runs.groupby(by, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        row = dict(zip(by, key))
        for col in ("family", "method", *setting_columns()):
            if col in g and col not in row and g[col].nunique(dropna=False) == 1:
                row[col] = g[col].iloc[0]
        n = len(g)
        row["n"] = n
        methods = g["method"].unique() if "method" in g else ()
        unassessed = {lv for lv in LEVELS if any(lv not in assessed_levels(m) for m in methods)}
        for col, name in rates.items():
            if col in unassessed:
                row[f"{name}_rate"] = row[f"{name}_lo"] = row[f"{name}_hi"] = np.nan
                continue
            k = int(g[col].sum())
            lo, hi = wilson(k, n)
            row[f"{name}_rate"] = k / n
            row[f"{name}_lo"] = float(lo)
            row[f"{name}_hi"] = float(hi)
        for col in REALS:
            x = g[col].to_numpy(float)
            m, lo, hi = mean_interval(x)
            row[f"{col}_mean"], row[f"{col}_mean_lo"], row[f"{col}_mean_hi"] = m, lo, hi
            row[f"{col}_median"] = float(np.median(x))
            row[f"{col}_p95"] = float(np.percentile(x, 95))
            row[f"{col}_max"] = float(np.max(x))
        for col in spreads:
            x = g[col].to_numpy(float)
            row[f"{col}_mean"], row[f"{col}_p95"], row[f"{col}_max"] = (
                float(x.mean()), float(np.percentile(x, 95)), float(x.max()))
        rows.append(row)
    return pd.DataFrame(rows)
