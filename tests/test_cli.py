"""End-to-end runs of run_sweep.py: outputs, numbers, refusals."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]

SWEEP = """
name = "tiny"
seed = 2
trajectories = 6
dt = 0.02
steps = 300
worst = 2

[family]
name = "seed_like"

[[group]]
label = "fixed base"
method = "fixed"

[[group]]
label = "relay"
method = "relay"
[group.grid]
J_th = [0.85, 0.9]
"""


def _run(args, cache, cwd=ROOT):
    env = dict(os.environ, JAXIK_CACHE=str(cache))
    return subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("xla-cache")


@pytest.fixture(scope="module")
def finished(tmp_path_factory, cache):
    d = tmp_path_factory.mktemp("cli")
    sweep = d / "tiny.toml"
    sweep.write_text(SWEEP)
    out = d / "out"
    p = _run([str(sweep), "--out", str(out), "--quiet"], cache)
    assert p.returncode == 0, p.stderr[-3000:]
    return sweep, out, p


def test_outputs_and_numbers(finished):
    sweep, out, p = finished
    for name in ("runs.parquet", "summary.csv", "summary.parquet", "recording.rrd", "report.html", "report.md",
                 "sweep.toml", "meta.json"):
        assert (out / name).is_file(), name
    runs = pd.read_parquet(out / "runs.parquet")
    assert len(runs) == 6 * 3
    assert sorted(runs.label.unique()) == ["fixed base", "relay"]
    assert runs.groupby("setting").J_th.first().tolist() == [0.9, 0.85, 0.9]
    summary = pd.read_csv(out / "summary.csv")
    for s, g in runs.groupby("setting"):
        row = summary[summary.setting == s].iloc[0]
        assert row.n == len(g)
        assert np.isclose(row.clean_rate, g.clean.mean())
        assert np.isclose(row.jump_rate, g.has_jump.mean())
        assert np.isclose(row.base_travel_median, g.base_travel.median())
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == 2 and meta["dtype"] == "float32" and meta["rows"] == 18
    assert meta["versions"]["jax"] and meta["backend"] == "cpu" and meta["wall_s"] > 0
    assert (out / "sweep.toml").read_text() == sweep.read_text()
    # The terminal tables: the levels (one line per setting, strictest first, with n),
    # then the motion statistics; the fixed base shows no generator parameters.
    lines = [l for l in p.stdout.splitlines() if l.startswith("seed_like")]
    assert len(lines) == 6
    head = next(l for l in p.stdout.splitlines() if l.startswith("family"))
    assert head.index("drivable") < head.index("smooth") < head.index("clean") < head.index("completed")
    for k in ("drivable", "smooth", "clean", "completed"):
        lo, hi = summary[f"{k}_lo"][0], summary[f"{k}_hi"][0]
        assert f"{summary[f'{k}_rate'][0]:6.1%} [{lo:.1%}, {hi:.1%}]" in lines[0]
    assert lines[0].split()[5:8] == ["-", "-", "6"]  # fixed base ("fixed base" label): J_th, q7_dot, n
    assert lines[1].split()[3:6] == ["relay", "0.85", "0.3"]
    assert "recording.rrd" in p.stdout
    assert f"{out}/figures/" in p.stdout and f"{out}/parts/" in p.stdout


def test_meta_records_how_the_run_ran(finished):
    _, out, _ = finished
    meta = json.loads((out / "meta.json").read_text())
    assert meta["started_at"] <= meta["completed_at"]
    assert meta["command"][1:3] == [str(out.parent / "tiny.toml"), "--out"]
    assert meta["git_dirty"] in (True, False, None)
    assert 0 < meta["compile_s"] <= meta["compute_s"] and meta["total_compile_s"] >= meta["compile_s"]
    assert 100 < meta["peak_rss_mb"] < 10_000
    cost = meta["outputs"]
    stages = ("runs_parquet_s", "summary_s", "report_s", "recording_s")
    assert all(cost[k] > 0 for k in stages) and sum(cost[k] for k in stages) < meta["wall_s"]
    assert sum(cost["report_parts_s"].values()) <= cost["report_s"]
    assert cost["bytes"]["runs.parquet"] == (out / "runs.parquet").stat().st_size
    assert cost["bytes"]["figures"] == sum(f.stat().st_size for f in (out / "figures").iterdir())
    peaks = list(cost["peak_rss_mb_after"].values())  # a running peak: never decreasing, ends at the run's
    assert peaks == sorted(peaks) and peaks[-1] <= meta["peak_rss_mb"]


def test_report_from_the_folder_is_the_runs_report(finished):
    """`python -m reports DIR` writes the same report.md as the run did, and clears stale figures."""
    from reports.__main__ import main

    _, out, _ = finished
    before = (out / "report.md").read_text()
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert "## The seed's scenario" in before and "figures/paper_relay.png" in before
    (out / "figures" / "stale.png").write_bytes(b"old")
    assert main([str(out), "-q"]) == 0
    assert (out / "report.md").read_text() == before
    assert sorted(p.name for p in (out / "figures").iterdir()) == figures


def test_recording_holds_the_runs(finished):
    from rerun.chunk import RrdReader

    _, out, _ = finished
    paths = {str(chunk.entity_path) for chunk in RrdReader(str(out / "recording.rrd")).stream()}
    assert any(p.startswith("/seed/fixed") for p in paths)
    assert any(p.startswith("/seed/relay") for p in paths)
    assert any(p.startswith("/worst/1-seed_like-") for p in paths)
    assert any(p.startswith("/overview") for p in paths)


def test_existing_folder_is_refused(finished, cache):
    sweep, out, _ = finished
    before = (out / "runs.parquet").stat().st_mtime_ns
    p = _run([str(sweep), "--out", str(out), "--quiet"], cache)
    assert p.returncode == 2
    assert "exists; pass --force" in p.stderr
    assert (out / "runs.parquet").stat().st_mtime_ns == before


def test_bad_sweep_exits_2_and_writes_nothing(tmp_path, cache):
    bad = tmp_path / "bad.toml"
    bad.write_text(SWEEP.replace("J_th = [0.85, 0.9]", "J_th = [0.85, 1.9]"))
    out = tmp_path / "never"
    p = _run([str(bad), "--out", str(out)], cache)
    assert p.returncode == 2
    assert f"{bad}: group[1].grid.J_th[1] = 1.9: out of range" in p.stderr
    assert not out.exists()
    p = _run([str(tmp_path / "missing.toml")], cache)
    assert p.returncode == 2 and "no such sweep file" in p.stderr


def test_help_explains_every_option(cache):
    p = _run(["--help"], cache)
    assert p.returncode == 0
    for opt in ("--out", "--trajectories", "--seed", "--dtype", "--force", "--resume", "--coordinator",
                "--num-processes", "--process-id", "--device"):
        assert opt in p.stdout
