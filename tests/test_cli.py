"""End-to-end runs of run_sweep.py: outputs, numbers, refusals."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.e2e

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
def cache():
    # The session's compile cache (tests/conftest.py): the CLI compiles the kernels the
    # in-process tests compiled already.
    return os.environ["JAXIK_CACHE"]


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
    # A small float32 sweep: the CLI chose XLA CPU's legacy fusion (jaxik.runs._cli.LEGACY_FUSION).
    if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
        assert "--xla_cpu_use_fusion_emitters=false" in meta["xla_flags"].split()
    # compile_s sums the compile time of the threads: the paths' draw program and the two
    # methods' kernels (fixed, relay) compile side by side, each within compute_s.
    assert 0 < meta["compile_s"] <= 3 * meta["compute_s"] and meta["total_compile_s"] >= meta["compile_s"]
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


# In-process (no interpreter start, no compile): each refusal happens before the folder or a kernel exists.
# main: run_sweep.py's main in this process (tests/conftest.py).


def test_existing_folder_is_refused(finished, main, capsys):
    sweep, out, _ = finished
    before = (out / "runs.parquet").stat().st_mtime_ns
    assert main([str(sweep), "--out", str(out), "--quiet"]) == 2
    assert "exists and is not empty; pass --force" in capsys.readouterr().err
    assert (out / "runs.parquet").stat().st_mtime_ns == before


def test_bad_sweep_exits_2_and_writes_nothing(tmp_path, main, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(SWEEP.replace("J_th = [0.85, 0.9]", "J_th = [0.85, 1.9]"))
    out = tmp_path / "never"
    assert main([str(bad), "--out", str(out)]) == 2
    assert f"{bad}: group[1].grid.J_th[1] = 1.9: out of range" in capsys.readouterr().err
    assert not out.exists()
    assert main([str(tmp_path / "missing.toml")]) == 2
    assert "no such sweep file" in capsys.readouterr().err


def test_help_explains_every_option(main, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--out", "--trajectories", "--seed", "--dtype", "--force", "--resume", "--coordinator",
                "--num-processes", "--process-id", "--device"):
        assert opt in out


@pytest.mark.parametrize("args, why", [
    (["--connect-timeout", "0"], "--connect-timeout 0: must lie in (0, 86400] seconds"),
    (["--connect-timeout", "-5"], "--connect-timeout -5: must lie in (0, 86400] seconds"),
    (["--connect-timeout", "86401"], "--connect-timeout 86401: must lie in (0, 86400] seconds"),
    (["--seed", "4294967296"], "--seed = 4294967296: out of range, must lie in [0, 4294967296)"),
    (["--seed", "-1"], "--seed = -1: out of range, must lie in [0, 4294967296)"),
    (["--max-rows", "0"], "--max-rows 0: must be >= 1"),
    (["--max-rows", "17"], "the run is too large for --max-rows 17: 18 rows (3 settings) × 300 steps"),
    (["--trajectories", "0"], "--trajectories = 0: out of range, must lie in [1, 2147483647]"),
    (["--out", "/proc/jaxik"], "--out /proc/jaxik: inside /proc"),
    (["--out", "{sweep}"], "--out {sweep}: exists and is not a folder"),
    (["--out", "{sweep}/x"], "--out {sweep}/x: {sweep} is a file, so nothing can be created under it"),
    (["--resume", "{tmp}"], "--resume {tmp}: no .jaxik-run marker"),
    (["--resume", "{tmp}/nothing"], "--resume {tmp}/nothing: no such folder"),
    (["--force", "--resume", "{tmp}"], "--force and --resume exclude each other"),
])
def test_bad_options_exit_2_in_one_line_naming_the_flag(main, tmp_path, capsys, monkeypatch, args, why):
    monkeypatch.setenv("JAXIK_CACHE", "off")
    sweep = tmp_path / "tiny.toml"
    sweep.write_text(SWEEP)
    fill = lambda s: s.format(sweep=sweep, tmp=tmp_path)  # noqa: E731
    (tmp_path / "user-file").write_text("x")  # tmp_path is not a jaxik folder
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main([str(sweep), "--quiet", *map(fill, args)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"run_sweep.py: error: {fill(why)}"), err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_a_run_compiles_each_program_once(tmp_path, cache):
    """The programs a run compiles, from JAX's own log ("Compiling jit(NAME)" is logged for
    every compile, persistent-cache hits included): the paths' draw program and one kernel
    per method while computing (this float32 sweep's fixed base and relay share one: the
    fixed base's ``Method.batch_as``), then one simulate for the seed's scenario and every
    replay (the fixed base's replays run on the relay's, by the same mapping), and nothing
    per row (191 compiles once, 102 of them eager slices and conversions;
    benchmarks/README.md, "The main job end to end")."""
    import collections
    import re

    sweep = tmp_path / "tiny.toml"
    sweep.write_text(SWEEP)
    env = dict(os.environ, JAXIK_CACHE=str(cache), JAX_LOG_COMPILES="1")
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), str(sweep), "--out", str(tmp_path / "out")],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    lines = p.stderr.splitlines()
    cut = next(i for i, line in enumerate(lines) if line.startswith("writing runs.parquet"))
    phases = [collections.Counter(), collections.Counter()]
    for i, line in enumerate(lines):
        m = re.search(r"Compiling jit\(([^)]*)\)", line)
        if m:
            phases[i > cut][m.group(1)] += 1
    compute, outputs = phases
    assert compute["draw"] == 1 and compute["local"] == 1 and sum(compute.values()) <= 3, compute
    # The seed's scenario shares the replays' program when its length falls in the same
    # bucket as the sweep's steps (jaxik.engine._simulate.simulate_length; the default
    # sweep's 3001); this sweep's 300 steps of 0.02 s are much shorter than the scenario,
    # which then runs in its own bucket: one more. The report's paths
    # (float32, like this sweep) reuse the draw program.
    from jaxik.engine._simulate import simulate_length
    from jaxik.paths._paper import paper_steps

    fits = simulate_length(paper_steps(0.02, 0.3)) == simulate_length(300)
    assert outputs["_simulate"] == (1 if fits else 2), outputs
    assert outputs["draw"] == 0 and outputs["local"] == 0, outputs
    assert outputs["dynamic_slice"] <= 1 and outputs["stage"] <= 2 and sum(outputs.values()) <= 24, outputs
