"""The yardstick (jaxik/stats/_yardstick.py) on a constructed runs table: the feasible share,
recall at both levels, the setting looked at, the report's summary (at most 150 words), short
findings and the CLI's leading line. No kernel runs: the numbers are counted by hand."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from jaxik.stats import _yardstick as Y
from jaxik.stats import seed_generator, wilson
from reports import _summary

from test_compare import _rows, _table


def _with_drives():
    runs, n = _table()
    # Within the drives: 3 of the 6 feasible paths (0, 1, 4); drivable: relay on path 0 only,
    # the gradient on 0, 1 and on 3 (feasible, not within the drives: not counted).
    runs["drivable"] = False
    runs["drive_feasible"] = np.nan
    orc = runs["method"] == "oracle"
    runs.loc[orc, "drive_feasible"] = np.isin(runs.loc[orc, "trajectory"], [0, 1, 4]).astype(float)
    runs.loc[(runs["method"] == "relay") & (runs["trajectory"] == 0), "drivable"] = True
    runs.loc[(runs["method"] == "gradient") & runs["trajectory"].isin([0, 1, 3]), "drivable"] = True
    return runs, n


def test_recall_at_both_levels_counted_by_hand():
    runs, n = _with_drives()
    (fam, y), = Y.yardstick(runs).items()
    assert fam == "workspace" and y["n"] == n
    assert (y["feasible"].k, y["feasible"].n) == (6, 10) and (y["drive_feasible"].k, y["drive_feasible"].n) == (3, 10)
    by = {m["method"]: m for m in y["methods"]}
    assert list(by) == ["fixed", "relay", "gradient"]  # sweep order; the oracle is the yardstick, not a method
    assert (by["relay"]["clean"].k, by["relay"]["clean"].n) == (3, 6)
    assert (by["relay"]["drivable"].k, by["relay"]["drivable"].n) == (1, 3)
    assert (by["gradient"]["drivable"].k, by["gradient"]["drivable"].n) == (2, 3)  # path 3 is not within the drives
    lo, hi = wilson(2, 3)
    assert by["gradient"]["drivable"].lo == pytest.approx(lo) and by["gradient"]["drivable"].hi == pytest.approx(hi)
    text = Y.sentence("workspace paths", y)
    assert text.startswith("Of 10 workspace paths, 6 are feasible (60.0 % [")
    assert "3 within the drives (30.0 % [" in text
    assert "relay (seed) follows 3/6 (50.0 % [" in text and "1/3 (33.3 % [" in text
    # Pooled over two families: the same table twice is twice the counts.
    two = pd.concat([runs, runs.assign(family="other")], ignore_index=True)
    allp = Y.yardstick(two, pooled=True)["all"]
    assert (allp["feasible"].k, allp["n"]) == (12, 20)
    assert {m["method"]: m["drivable"].k for m in allp["methods"]} == {"fixed": 0, "relay": 2, "gradient": 4}


def test_a_table_without_the_drive_column_has_no_drive_level():
    runs, _ = _table()
    y = Y.yardstick(runs)["workspace"]
    assert y["drive_feasible"] is None and all(m["drivable"] is None for m in y["methods"])
    assert "within the drives" not in Y.sentence("workspace paths", y)
    assert Y.yardstick(runs[runs["method"] != "oracle"]) == {}


def test_the_seeds_relay_setting_is_the_one_looked_at():
    runs, _ = _table()
    gen = seed_generator()  # the seed's generator columns
    # A first relay setting that is not the seed's (J_th 0.8), then the seed's: the seed's is read.
    other = _rows("relay", 1, "relay grid", [0] * 10).assign(**{**gen, "J_th": 0.8})
    seed = runs[runs["method"] == "relay"].assign(setting=4, **gen)
    mixed = pd.concat([runs[runs["method"] != "relay"].assign(**gen), other, seed], ignore_index=True)
    assert Y.looked_at(mixed)["relay"] == 4
    assert Y.looked_at(pd.concat([mixed, other.assign(setting=5)]))["relay"] == 4
    # Without the seed's setting: the first relay setting in sweep order.
    assert Y.looked_at(mixed[mixed["setting"] != 4])["relay"] == 1


def _summ(runs):
    """The resolvers' per-setting summary, by hand: what the summary paragraph reads."""
    rows = []
    for (fam, st), g in runs[runs["method"] != "oracle"].groupby(["family", "setting"], sort=False):
        r = {"family": fam, "setting": st, "method": g["method"].iloc[0], "label": g["label"].iloc[0], "n": len(g),
             "base_travel_median": 0.0}
        for lv in ("clean", "drivable"):
            k = int(g[lv].sum())
            lo, hi = wilson(k, len(g))
            r.update({f"{lv}_rate": k / len(g), f"{lv}_lo": float(lo), f"{lv}_hi": float(hi)})
        rows.append(r)
    return pd.DataFrame(rows)


def test_summary_is_short_and_names_the_yardstick():
    runs, _ = _with_drives()
    text = _summary.summary_text(runs, _summ(runs))
    # The CLI's leading line: each q7 resolver's recall at both levels (the fixed base is the
    # reference, not one).
    assert text.startswith(Y.sentence("workspace paths", Y.yardstick(runs)["workspace"]))
    assert text.startswith("Of 10 workspace paths, 6 are feasible (60.0 % [")
    assert "and 3 within the drives (30.0 % [" in text
    assert "relay (seed) follows 3/6 (50.0 % [" in text and "cleanly and 1/3 (33.3 % [" in text
    assert "gradient follows" in text and "2/3 (66.7 % [" in text and "fixed base" not in text
    # The best setting by the strictest level: the gradient (3 drivable of 10) over the relay (1).
    assert text.endswith("Best setting by the drivable rate: gradient, 30.0 % [10.8, 60.3].")
    # The levels table names a setting by its method and parameters, the sentence by its
    # group's label: where they differ, the best setting gives both.
    described = _summ(runs).assign(label=lambda s: s["method"] + " k=1")
    assert _summary.summary_text(runs, described).endswith(
        "Best setting by the drivable rate: gradient (gradient k=1), 30.0 % [10.8, 60.3].")
    assert len(text.split()) <= _summary.MAX_WORDS
    # Several families: pooled, still at most 150 words.
    many = pd.concat([runs.assign(family=f) for f in ("a", "b", "c")], ignore_index=True)
    text = _summary.summary_text(many, _summ(many))
    assert text.startswith("Of 30 paths of 3 families, 18 are feasible") and len(text.split()) <= _summary.MAX_WORDS
    # No oracle: no yardstick, and the summary says so.
    text = _summary.summary_text(runs[runs["method"] != "oracle"], _summ(runs))
    assert text.startswith("No oracle in this sweep, so no yardstick")
