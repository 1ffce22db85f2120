"""The levels in the summary and the report's failure modes, on hand-built runs tables."""

import numpy as np
import pandas as pd
import pytest

import jaxik
from jaxik.stats import DRIVE_SLACK, summarize, wilson
from reports._analysis import failure_mode, fmt_ci_short, levels


def _runs(n=8, **cols):
    base = {
        "family": "x", "setting": 0, "method": "relay", "stop_reason": "none",
        "completed": True, "clean": True, "smooth": True, "drivable": True,
        "has_jump": False, "has_violation": False, "dead_end": False, "unreachable": False,
        "base_travel": 0.0, "contour_max": 0.0, "contour_rms": 0.0, "orientation_max": 0.0, "progress": 1.0,
        "max_abs_q7": 0.0, "max_q7dot": 0.1, "v7_max": 0.5, "base_switch_rate": 0.0,
        **{f"reversal_rate_q{i}": 0.0 for i in range(1, 7)},
        **{f"max_qdot_q{i}": 0.5 for i in range(1, 7)}, **{f"omega{i}_max": 1.5 for i in range(1, 7)},
    }
    base.update(cols)
    return pd.DataFrame({k: (v if np.ndim(v) else [v] * n) for k, v in base.items()})


def test_summary_has_every_level_with_its_interval_and_the_spreads():
    rng = np.random.default_rng(3)
    n = 40
    smooth = rng.random(n) < 0.3
    drivable = smooth & (rng.random(n) < 0.5)
    rev = rng.exponential(2.0, (n, 6))
    runs = _runs(n, smooth=smooth, drivable=drivable, base_switch_rate=rng.random(n),
                 **{f"reversal_rate_q{i + 1}": rev[:, i] for i in range(6)},
                 max_qdot_q3=np.linspace(0.3, 3.0, n), max_q7dot=np.linspace(0.0, 0.6, n))
    s = summarize(runs, by=("family", "setting")).iloc[0]
    assert s["n"] == n
    for name, col in (("smooth", smooth), ("drivable", drivable), ("completed", np.ones(n, bool))):
        k = int(col.sum())
        lo, hi = wilson(k, n)
        assert (s[f"{name}_rate"], s[f"{name}_lo"], s[f"{name}_hi"]) == (k / n, float(lo), float(hi))
    for i in range(6):
        x = rev[:, i]
        assert s[f"reversal_rate_q{i + 1}_mean"] == pytest.approx(x.mean())
        assert s[f"reversal_rate_q{i + 1}_p95"] == pytest.approx(np.percentile(x, 95))
        assert s[f"reversal_rate_q{i + 1}_max"] == pytest.approx(x.max())
    assert s["reversal_rate_max_max"] == pytest.approx(rev.max())
    assert s["speed_ratio_max"] == pytest.approx(3.0 / 1.5)  # q3 at 3 rad/s against 1.5
    assert s["speed_ratio_q7_max"] == pytest.approx(0.6 / 0.5)


def test_a_table_without_the_levels_still_summarises():
    runs = _runs(4).drop(columns=["smooth", "drivable", "max_qdot_q1", "max_q7dot"])
    s = summarize(runs)
    assert "smooth_rate" not in s and "speed_ratio_max" not in s and "speed_ratio_q7_max" not in s
    assert s["clean_rate"].tolist() == [1.0]
    assert levels(s) == ("clean", "completed")


def test_failure_mode_is_the_first_level_a_run_misses():
    inside, outside = 1.5 * (1 + DRIVE_SLACK / 2), 1.5 * (1 + 2 * DRIVE_SLACK)
    rows = _runs(
        8,
        stop_reason=["dead end", "unreachable", "none", "none", "none", "none", "none", "none"],
        completed=[False, False, True, True, True, True, True, True],
        has_jump=[True, False, True, False, False, False, False, False],
        has_violation=[False, True, True, True, False, False, False, False],
        clean=[False, False, False, False, True, True, True, True],
        smooth=[False, False, False, False, False, True, True, True],
        drivable=[False, False, False, False, False, False, False, True],
        # row 6: just outside the drive limit; row 5: just inside, so its miss is the contour.
        max_qdot_q2=[0.5, 0.5, 0.5, 0.5, 0.5, inside, outside, 0.5],
    )
    assert failure_mode(rows).tolist() == [
        "dead end", "unreachable", "jump", "limit violation", "joint reversals",
        "contour error over contour_tol", "program speed over its drive", ""]


def test_interval_bounds_keep_a_decimal_at_zero():
    lo, hi = wilson(0, 1000)
    assert fmt_ci_short(lo, hi) == "[0–0.4]"
    lo, hi = wilson(1000, 1000)
    assert fmt_ci_short(lo, hi) == "[99.6–100]"
    assert fmt_ci_short(*wilson(522, 1000)) == "[49.1–55.3]"
    assert jaxik.stats.LEVELS == ("completed", "clean", "smooth", "drivable")
