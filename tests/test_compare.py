"""The methods comparison of the report (reports/_compare.py) on constructed runs tables."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from reports import _compare


def test_mcnemar_exact_on_a_constructed_table():
    # 8 pairs where only A is clean, 2 where only B is, 5 both, 5 neither.
    a = np.array([1] * 8 + [0] * 2 + [1] * 5 + [0] * 5, bool)
    b = np.array([0] * 8 + [1] * 2 + [1] * 5 + [0] * 5, bool)
    t = _compare.mcnemar(a, b)
    assert (t["only_a"], t["only_b"], t["both"], t["neither"], t["n"]) == (8, 2, 5, 5, 20)
    # Two-sided exact binomial: 2 * P(X <= 2 | 10, 1/2) = 2 * (1 + 10 + 45) / 1024.
    assert t["p"] == pytest.approx(112 / 1024, rel=1e-12)
    # One discordant pair fewer on A's side: 2 * (1 + 9 + 36) / 512, still not significant.
    a[0] = False
    assert _compare.mcnemar(a, b)["p"] == pytest.approx(2 * 46 / 512, rel=1e-12)
    # Just inside the 5 % level: 9 vs 1 gives 2 * 11 / 1024 = 0.0215.
    a2 = np.array([1] * 9 + [0] * 1, bool)
    assert _compare.mcnemar(a2, ~a2)["p"] == pytest.approx(22 / 1024, rel=1e-12)
    assert _compare.mcnemar(a2, a2)["p"] == 1.0  # no discordant pair


@pytest.mark.parametrize("d", [1, 2, 3, 10, 11, 57, 200, 1001])
def test_binomial_two_sided_equals_scipys_binomtest(d):
    # An independent implementation (SciPy's pmf sums) on every k of d trials, both tails.
    from scipy.stats import binomtest

    for k in range(d + 1):
        assert _compare.binomial_two_sided(k, d) == pytest.approx(binomtest(k, d, 0.5).pvalue, rel=1e-10, abs=0)


def _rows(method, setting, label, clean, fam="workspace", **cols):
    n = len(clean)
    df = pd.DataFrame({
        "family": fam, "trajectory": np.arange(n), "setting": setting, "label": label, "method": method,
        "clean": np.asarray(clean, bool), "completed": True, "stop_reason": "none", "progress": 1.0,
        "has_jump": False, "max_limit_ratio_q7": 0.1,
    })
    for i in range(1, 8):
        df[f"limit_steps_q{i}"] = 0
    for j in range(1, 7):
        df[f"max_J{j}"] = 0.5
        df[f"J{j}_on"] = True
    for k, v in cols.items():
        df[k] = v
    return df


def _table():
    n = 10
    feasible = np.array([1, 1, 1, 1, 1, 1, 0, 0, 0, 0], float)
    J_star = np.where(feasible == 1, 0.8, np.inf)
    relay = [1, 1, 1, 0, 0, 0, 0, 0, 0, 0]
    grad = [1, 1, 1, 1, 1, 0, 0, 0, 0, 0]
    fixed = [1, 0, 0, 0, 0, 0, 0, 0, 0, 0]
    r = _rows("relay", 1, "relay (seed)", relay)
    r.loc[3, ["completed", "stop_reason"]] = [False, "dead end"]
    r.loc[3, "max_limit_ratio_q7"] = 1.0  # the base had run to its limit
    r.loc[4, ["completed", "stop_reason"]] = [False, "dead end"]
    r.loc[5, "limit_steps_q3"] = 7
    r.loc[6, "has_jump"] = True
    r.loc[7, ["completed", "stop_reason"]] = [False, "unreachable"]
    r.loc[8, "limit_steps_q7"] = 2
    r.loc[9, "limit_steps_q5"] = 1
    r.loc[9, "limit_steps_q2"] = 4
    r.loc[:2, "max_J1"] = [0.9, 0.85, 0.8]  # peaks of the clean runs: gaps 0.1, 0.05, 0
    o = _rows("oracle", 3, "oracle", feasible == 1, feasible=feasible, J_star=J_star,
              blocking=["none"] * 6 + ["reach", "q4 limit", "jump", "q4 limit"])
    for j in range(1, 7):
        o[f"max_J{j}"] = np.nan
    return pd.concat([_rows("fixed", 0, "fixed base", fixed), r, _rows("gradient", 2, "gradient", grad), o],
                     ignore_index=True), n


def test_regret_finding_and_taxonomy_on_a_constructed_runs_table():
    runs, n = _table()
    assert _compare.has_oracle(runs)
    c = _compare.compare(runs)["workspace"]
    assert c["n"] == n and c["feasible"]["k"] == 6
    by = {s["method"]: s for s in c["settings"]}
    assert by["relay"]["recall"]["k"] == 3 and by["relay"]["recall"]["n"] == 6 and by["relay"]["regret"] == 3
    assert by["gradient"]["recall"]["k"] == 5 and by["gradient"]["regret"] == 1
    assert by["fixed"]["clean"]["k"] == 1 and by["fixed"]["clean"]["n"] == 10
    assert by["relay"]["causes"] == {"dead end (q7 at its limit)": 1, "dead end (q7 inside its limits)": 1,
                                     "joint limit (q3)": 1, "jump": 1, "unreachable": 1, "q7 limit": 1,
                                     "joint limit (q2)": 1}
    assert c["oracle_causes"] == {"joint limit (q4)": 2, "unreachable": 1, "jump": 1}
    gap = by["relay"]["gap"]
    assert gap["n"] == 3 and gap["median"] == pytest.approx(0.05) and gap["min"] == pytest.approx(0.0)
    assert all(s["clean_infeasible"] == 0 for s in c["settings"])
    ((fam, text, values),) = _compare.findings(runs)
    assert fam == "workspace"
    # Short: the feasible paths each method's first setting misses (recall is in the summary and the table).
    assert text == ("Feasible workspace paths missed (not clean), of 6: fixed base (setting 0) 5, "
                    "relay (seed) (setting 1) 3, gradient (setting 2) 1.")
    assert values == {"n": 10, "feasible": 6, "recall_fixed": 1, "recall_relay": 3, "recall_gradient": 5}
    # The relay against the gradient: 0 only-relay, 2 only-gradient pairs: p = 2 * 1/4.
    pair = next(p for p in c["pairs"] if p["a"].startswith("relay") and p["b"].startswith("gradient"))
    assert (pair["only_a"], pair["only_b"], pair["p"]) == (0, 2, pytest.approx(0.5))


def test_clean_but_infeasible_is_reported():
    runs, _ = _table()
    runs.loc[(runs["method"] == "fixed") & (runs["trajectory"] == 9), "clean"] = True  # breaks the theorem
    ((_, text, _),) = _compare.findings(runs)
    assert "Clean but oracle-infeasible (off the oracle's grid): fixed base (setting 0) 1" in text


def test_regret_rows_for_the_recording():
    from jaxik import rerun_log

    runs, _ = _table()
    runs.loc[(runs["method"] == "oracle") & (runs["trajectory"] == 5), "J_star"] = 0.6  # most margin: first
    rows = rerun_log.regret_rows(runs, relay_setting=1, k=2)
    assert rows["trajectory"].tolist() == [5, 3] and rows["J_star"].tolist() == [0.6, 0.8]
    assert rerun_log.regret_rows(runs[runs["method"] != "oracle"], 1, 2).empty


def test_the_end_of_a_run_loads_the_methods_own_columns(tmp_path):
    # The recording picks its regret paths from the oracle's columns of the loaded table.
    from jaxik.runs import _orchestrate as _runner

    pd.DataFrame({"family": ["seed_like"], "setting": [0], "trajectory": [0], "feasible": [1.0],
                  "J_star": [0.7], "blocking": ["none"], "not_a_column_jaxik_writes": [1]}
                 ).to_parquet(tmp_path / "runs.parquet")
    got = _runner.load_runs(tmp_path)
    assert {"feasible", "J_star", "blocking"} <= set(got) and "not_a_column_jaxik_writes" not in got
