"""Interval estimates and the per-setting aggregation of a runs table."""

from __future__ import annotations

import numpy as np
import pandas as pd

Z95 = 1.959963984540054

# Rates: a boolean column of the runs table -> its name in the summary.
RATES = {
    "clean": "clean",
    "completed": "completed",
    "has_jump": "jump",
    "has_violation": "violation",
    "dead_end": "dead_end",
    "unreachable": "unreachable",
}
# Real-valued metrics summarised by mean (with t interval), median, p95 and max.
REALS = ("base_travel", "contour_max", "contour_rms", "orientation_max", "progress", "max_abs_q7")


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
    """The Student-t quantile ``t_{p, df}`` (SciPy)."""
    from scipy.stats import t

    return float(t.ppf(p, df))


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
    ``M_mean``, ``M_mean_lo``, ``M_mean_hi``, ``M_median``, ``M_p95``, ``M_max``.
    """
    from ._table import setting_columns

    by = list(by)
    rows = []
    for key, g in runs.groupby(by, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        row = dict(zip(by, key))
        for col in ("family", "method", *setting_columns()):
            if col in g and col not in row and g[col].nunique(dropna=False) == 1:
                row[col] = g[col].iloc[0]
        n = len(g)
        row["n"] = n
        for col, name in RATES.items():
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
        rows.append(row)
    return pd.DataFrame(rows)
