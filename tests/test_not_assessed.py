"""A level a method does not assess is never a zero (issue 18 item 4).

The oracle assesses the completed and clean levels only (``ORACLE.levels``); its smooth
and drivable columns hold False because a bool column has no NaN. Their rates are NaN in
the summary (n still the rows) and "–" in the CLI table, the report and the recording;
the relay's are numbers.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import reports
from jaxik.core._registry import LEVELS, Method
from jaxik.methods import ORACLE, RELAY
from jaxik.outputs._rerun_overview import _settings_table, level_rates
from jaxik.runs._cli import summary_text
from jaxik.stats import assessed_levels, summarize
from reports import _analysis

N, STEPS = 8, 101
NOT = ("smooth", "drivable")


@pytest.fixture(scope="module")
def runs(methods_batch):
    """The relay and oracle rows (settings 0 and 1) of the session's shared batch
    (tests/conftest.py, MethodsBatch: 8 workspace paths of 101 steps)."""
    df = methods_batch.runs
    return df[df["method"] != "gradient"].reset_index(drop=True)


@pytest.fixture(scope="module")
def settings(methods_batch):
    return [methods_batch.RELAY, methods_batch.ORACLE]


def _row(summary, method):
    return summary[summary["method"] == method].iloc[0]


def test_the_registry_declares_the_levels():
    assert ORACLE.levels == ("completed", "clean") and RELAY.levels == LEVELS
    assert assessed_levels("oracle") == ("completed", "clean") and assessed_levels("not a method") == LEVELS
    with pytest.raises(ValueError, match="levels"):
        Method("x", "x", init=lambda d, q: q, update=lambda *a: a, levels=("clean", "spotless"))


def test_summary_holds_nan_for_levels_not_assessed(runs):
    s = summarize(runs)
    o, r = _row(s, "oracle"), _row(s, "relay")
    assert o["n"] == N and r["n"] == N
    for lv in NOT:
        assert all(np.isnan(o[f"{lv}_{x}"]) for x in ("rate", "lo", "hi"))
    for lv in LEVELS:
        assert all(np.isfinite(r[f"{lv}_{x}"]) for x in ("rate", "lo", "hi"))
    for lv in ("completed", "clean"):
        assert np.isfinite(o[f"{lv}_rate"])
    assert o["clean_rate"] == pytest.approx((runs.loc[runs["method"] == "oracle", "feasible"] == 1).mean())


def test_cli_table_prints_a_dash(runs, settings, tmp_path):
    s = summarize(runs)
    sweep = SimpleNamespace(families=["workspace"], trajectories=N, settings=settings, steps=STEPS,
                            setting_counts=lambda: (N,) * len(settings))
    result = SimpleNamespace(sweep=sweep,
                             summary=s, stats={}, out=tmp_path, files=[], runs=runs, wall_s=0.0)
    lines = summary_text(result).splitlines()
    head = next(l for l in lines if l.startswith("family"))
    names = ("drivable [95% CI]", "smooth [95% CI]", "clean [95% CI]", "completed [95% CI]")
    cols = {name: head.index(name) for name in names}

    def cell(line, name):  # the text between this column's start and the next one's
        i = names.index(name)
        return line[cols[name]:cols[names[i + 1]]].strip()

    cols_shown = names[:3]

    # The yardstick leads the table: the oracle's feasible share, the relay's recall at both levels.
    f = int((runs.loc[runs["method"] == "oracle", "feasible"] == 1).sum())
    lead = " ".join(lines[1:lines.index("", 1)])
    assert lead.startswith(f"Of {N} workspace paths, {f} are feasible (") and "within the drives" in lead
    assert "follows" in lead and "cleanly" in lead and "drivably" in lead
    rows = lines[lines.index(head):]
    orc = next(l for l in rows if " oracle " in l)
    rel = next(l for l in rows if " relay " in l)
    assert cell(orc, "drivable [95% CI]") == "–" and cell(orc, "smooth [95% CI]") == "–"
    assert "%" in cell(orc, "clean [95% CI]")
    assert all("%" in cell(rel, k) for k in cols_shown)


def _level_rows(md):
    block = md.split("## Success levels", 1)[1].split("\n## ", 1)[0]
    table = [l for l in block.splitlines() if l.startswith("|")]
    head = [c.strip() for c in table[0].strip("|").split("|")]
    return head, [dict(zip(head, (c.strip() for c in l.strip("|").split("|")))) for l in table[2:]]


def test_report_prints_a_dash(runs, tmp_path):
    # An oracle-only sweep shows the oracle in the levels table ("–" where not assessed) ...
    (tmp_path / "o").mkdir()
    out = reports.build_report(tmp_path / "o", runs=runs[runs["method"] == "oracle"].reset_index(drop=True),
                               simulate_paper=False)
    md = out["md"].read_text()
    head, rows = _level_rows(md)
    assert len(rows) == 1
    drv, smo, cln = (next(h for h in head if h.startswith(k)) for k in ("drivable", "smooth", "clean"))
    assert rows[0][drv] == "–" and rows[0][smo] == "–" and rows[0][cln][0].isdigit()
    assert "a level the method does not assess" in md
    assert "joint reversals" not in rows[0]["dominant failure (share)"]  # not assessed is no failure
    findings = md.split("## Findings", 1)[1].split("\n## ", 1)[0]
    assert "Drivable: – (not assessed by oracle); clean " in findings
    assert "Drivable: 0" not in findings and "drivable 0" not in findings
    # ... and the relay's are numbers.
    (tmp_path / "r").mkdir()
    out = reports.build_report(tmp_path / "r", runs=runs, simulate_paper=False)
    md = out["md"].read_text()
    head, rows = _level_rows(md)
    assert [r["method and parameters"] for r in rows] == ["relay"]
    assert all(rows[0][h][0].isdigit() for h in (drv, smo, cln))
    # The report opens with the yardstick (real rows): at most 150 words, before the first table;
    # every finding is a short bullet (two lines at most).
    first = md.split("\n\n")[1]
    f = int((runs.loc[runs["method"] == "oracle", "feasible"] == 1).sum())
    assert first.startswith(f"Of {N} workspace paths, {f} are feasible (") and "drivably" in first
    assert len(first.split()) <= 150 and md.index(first) < md.index("| family |" if "| family |" in md else "| setting |")
    assert all(len(x["text"]) <= 200 for x in out["findings"]), [x["text"] for x in out["findings"]]


def test_failure_mode_ignores_levels_not_assessed(runs):
    orc = runs[runs["method"] == "oracle"]
    modes = _analysis.failure_mode(orc)
    feasible = (orc["feasible"] == 1).to_numpy()
    assert feasible.any() and (modes[feasible] == "").all()


def test_recording_prints_a_dash(runs):
    s = summarize(runs)
    lv = level_rates(s, runs)
    o = lv[s["method"].to_numpy() == "oracle"].iloc[0]
    r = lv[s["method"].to_numpy() == "relay"].iloc[0]
    assert np.isnan(o["smooth_rate"]) and np.isnan(o["drivable_hi"]) and np.isfinite(o["clean_rate"])
    assert np.isfinite(r[["smooth_rate", "drivable_rate"]].to_numpy(float)).all()
    # A summary written before the levels: counted from the runs table, still NaN where not assessed.
    old = level_rates(s.drop(columns=[c for c in s if c.startswith(("smooth_", "drivable_"))]), runs)
    assert np.isnan(old.loc[s["method"].to_numpy() == "oracle", "smooth_rate"]).all()
    assert np.isfinite(old.loc[s["method"].to_numpy() == "relay", "smooth_rate"]).all()
    labels = [f"{i}: {m}" for i, m in enumerate(s["method"])]
    table = _settings_table(s, labels, lv).splitlines()
    orc_line = next(l for l in table if l.endswith("| oracle |"))
    rel_line = next(l for l in table if l.endswith("| relay |"))
    assert [c.strip() for c in orc_line.split("|")].count("–") == 2 and "nan" not in orc_line
    assert "–" not in rel_line
