"""Inspect any row: the replay of a row (jaxik.batch._replay, what the recording and
``python -m jaxik.inspect`` show) equals the row of runs.parquet in every metric column."""

from __future__ import annotations

import os
import shutil
from collections import defaultdict
from types import SimpleNamespace

import jax
import numpy as np
import pandas as pd
import pytest
from rerun.chunk import RrdReader

import jaxik
from jaxik.outputs import _inspect
from jaxik.batch._replay import replay_rows
from jaxik.table import metrics_columns

# A whole run, then inspect's replays of its rows: the end-to-end layer (.ci/run runs it).
pytestmark = pytest.mark.e2e

# 8 paths x 2 settings, 10 s at most (each row: its path time + hold). One method only,
# to compile one batch kernel (the fixed base beside a row goes through the
# same replay_entries as the recording's worst-K pairs, which test_cli covers).
N, STEPS = 8, 251

SWEEP = f"""
name = "inspect"
seed = 5
trajectories = {N}
dt = 0.04
steps = {STEPS}
dtype = "float64"
worst = 1

[family]
name = "seed_like"

[[group]]
label = "slow relay"
method = "relay"
J_th = 0.8
q7_dot = 0.15

[[group]]
label = "relay"
method = "relay"
J_th = 0.85
q7_dot = 0.6
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("inspect")
    (root / "sweep.toml").write_text(SWEEP)
    res = jaxik.run_sweep(root / "sweep.toml", root / "run", outputs=(), paper=False)
    return res.out


def test_replays_equal_every_row(folder):
    runs = pd.read_parquet(folder / "runs.parquet")
    sweep = jaxik.load_sweep(folder / "sweep.toml")
    built = sweep.build_settings()
    assert len(runs) == 2 * N
    reps = replay_rows(sweep.families[0], sweep.seed, runs["trajectory"].tolist(),
                       [built[s] for s in runs["setting"]], steps=sweep.steps, dt=sweep.dt, dtype=sweep.dtype,
                       hold=sweep.hold)
    n_cols = len(metrics_columns(jax.tree.map(lambda x: np.asarray(x)[None], reps[0].run.metrics)))
    for (_, row), rep in zip(runs.iterrows(), reps):
        # Real columns to 1e-12 (a sampled trajectory and the kernel's in-loop path
        # evaluation round differently in the last ulp); every other column exactly.
        replayed, diff = _inspect.compare(row, rep.run.metrics, rtol=1e-12, atol=1e-12)
        assert len(replayed) == n_cols > 80  # every metric column of the runs table
        assert diff == {}, (row.trajectory, row.setting, diff)
        assert rep.run.q.dtype == np.float64 and rep.traj.r.dtype == np.float64  # the sweep's dtype
    # The comparison is worth something only if the rows differ in outcome.
    assert runs["clean"].nunique() == 2 and runs["jumps"].nunique() > 1 and runs["base_travel"].nunique() > 8
    # And it can fail: a row of another trajectory differs.
    _, diff = _inspect.compare(runs.iloc[0], reps[1].run.metrics)
    assert diff


def test_inspect_writes_the_row_and_the_oracle(folder, capsys):
    runs = pd.read_parquet(folder / "runs.parquet")
    row = runs[(runs.setting == 1) & ~runs.clean].iloc[0] if (~runs[runs.setting == 1].clean).any() \
        else runs[runs.setting == 1].iloc[0]
    i = int(row.trajectory)
    assert _inspect.main([str(folder), "--trajectory", str(i), "--setting", "1", "--no-fixed"]) == 0
    out = capsys.readouterr().out
    path = folder / "inspect" / f"seed_like-{i}-s1.rrd"
    assert "replay equals the row of runs.parquet in all" in out and str(path) in out
    store = defaultdict(list)
    for chunk in RrdReader(path).stream():
        store[chunk.entity_path].append(chunk)
    base = f"/inspect/seed_like-{i}/s1"
    for who in ("relay", "oracle"):
        assert f"{base}/{who}/q" in store and f"{base}/{who}/info" in store
    assert f"{base}/fixed/q" not in store  # --no-fixed
    assert f"{base}/relay/generator/J_plus" in store and f"{base}/oracle/generator/J_plus" not in store
    (doc,) = [c.to_record_batch().column("TextDocument:text").to_pylist()[-1][0] for c in store["/findings"]]
    assert doc.startswith(f"# Inspect: seed_like #{i}, setting 1 (relay)") and "equals the row" in doc
    assert "## The oracle on this path" in doc
    # The same function, through run_sweep.py's dispatch, for a row the folder lacks.
    import run_sweep

    assert run_sweep.main(["inspect", str(folder), "--trajectory", str(N), "--setting", "0"]) == 2
    assert f"--trajectory {N}: must be an integer in [0, {N})" in capsys.readouterr().err


def test_inspect_refuses_bad_folders(folder, tmp_path, capsys):
    assert _inspect.main([str(tmp_path), "--trajectory", "0", "--setting", "0"]) == 2
    assert "no sweep.toml, not a jaxik run folder" in capsys.readouterr().err
    with pytest.raises(_inspect.InspectError, match="--setting 2: must be an integer in \\[0, 2\\)"):
        _inspect.inspect_row(folder, 0, 2)
    with pytest.raises(_inspect.InspectError, match="--family 'spline'"):
        _inspect.inspect_row(folder, 0, 0, family="spline")


def test_simulate_steps_equals_the_cut_trajectory():
    # simulate(traj, st, steps=n) is the run of traj[:n] (one compiled program for every n).
    with jax.enable_x64(True):
        traj = jaxik.sample_paths("seed_like", 3, [1], 120, 0.04, dtype="float64")[0]
        st = jaxik.Settings(gen=jaxik.GeneratorParams(J_th=0.8))
        a = jaxik.simulate(traj, st, steps=77)
        b = jaxik.simulate(traj[:77], st)
        full = jaxik.simulate(traj, st)
    assert a.t.shape == (77,) and a.q.shape == (77, 6) and a.J.shape == (77, 6)
    for x, y in zip(jax.tree.leaves(a.metrics), jax.tree.leaves(b.metrics)):
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(a.q7), np.asarray(b.q7))
    assert float(full.metrics.stop_time) > float(a.metrics.stop_time)  # the cut is not a no-op
    with pytest.raises(ValueError, match="steps must be an integer in \\[1, 120\\]"):
        jaxik.simulate(traj, st, steps=121)


# ---------------------------------------------------------------- issue 17: one-line errors, checked first
def _copy(folder, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(folder, d)
    return d


@pytest.mark.parametrize("damage, why", [
    (lambda d: (d / "meta.json").write_text("{not json"), "meta.json: cannot be read: not valid JSON"),
    (lambda d: (d / "meta.json").write_text("[1]"), "meta.json: not a JSON object"),
    (lambda d: os.truncate(d / "runs.parquet", 100), "runs.parquet: cannot be read as a parquet table"),
])
def test_inspect_refuses_a_damaged_folder_in_one_line(folder, tmp_path, capsys, damage, why):
    d = _copy(folder, tmp_path)
    damage(d)
    assert _inspect.main([str(d), "--trajectory", "0", "--setting", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("python -m jaxik.inspect: error: ") and why in err, err


def test_inspect_checks_its_out_before_the_replay(folder, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(_inspect, "replay_entries", lambda *a, **k: pytest.fail("replayed before --out was checked"))
    for out, why in ((tmp_path, "is a folder"), ("/proc/row.rrd", "inside /proc"),
                     (tmp_path / ("x" * 300 + ".rrd"), "bytes, more than the")):
        assert _inspect.main([str(folder), "--trajectory", "0", "--setting", "0", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and why in err, err
    d = _copy(folder, tmp_path / "c")
    (tmp_path / "elsewhere").mkdir()
    shutil.rmtree(d / "inspect", ignore_errors=True)  # an earlier test's recordings
    (d / "inspect").symlink_to(tmp_path / "elsewhere", target_is_directory=True)  # the default --out's folder
    assert _inspect.main([str(d), "--trajectory", "0", "--setting", "0"]) == 2
    assert f"{d / 'inspect'}: is a symbolic link" in capsys.readouterr().err
    assert not any((tmp_path / "elsewhere").iterdir())


def test_inspect_through_run_sweep_uses_its_error_style(tmp_path, capsys):
    import run_sweep

    assert run_sweep.main(["inspect", str(tmp_path), "--trajectory", "0", "--setting", "0"]) == 2
    assert capsys.readouterr().err.startswith("run_sweep.py: error: ")
    with pytest.raises(SystemExit) as e:
        run_sweep.main(["inspect", str(tmp_path)])
    assert e.value.code == 2
    assert "run_sweep.py: error: the following arguments are required: --trajectory" in capsys.readouterr().err


def test_inspect_escapes_user_strings_in_its_markdown():
    sweep = SimpleNamespace(name="a`b", seed=0, dtype="float32", steps=3, dt=0.1)
    row = pd.Series({"completed": True, "stop_reason": "<script>"})
    md = _inspect._summary_md("<img src=x onerror=alert(1)> [x](javascript:y)", "/tmp/d", sweep, row, {}, {})
    assert "<img" not in md and "<script>" not in md and "[x\\](javascript" in md and "a\\`b" in md
