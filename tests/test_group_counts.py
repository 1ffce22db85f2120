"""A group's own trajectories (issue 18 item 3): the plan, its checks and its rows.

A ``[[group]]`` with ``trajectories = n`` runs trajectories ``0..n-1`` of each family:
the same ids as every other group, so its rows pair by (family, trajectory) and equal
the same settings' rows in a run where they have every trajectory. A plan whose counts
are all the run-level count is the plan of old, row for row (the shipped sweeps' tables
stay bit-identical). The sweep key's parsing and refusals are in tests/test_sweep.py.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

import jaxik
from jaxik.batch._batch import make_plan
from jaxik.runs import _parts, _size
from jaxik.runs._cli import plan_shape
from jaxik.runs._folder import FolderError
from jaxik.runs._resume import RunError

DEFAULT = Path(__file__).resolve().parents[1] / "sweeps" / "default.toml"


# ---------------------------------------------------------------- the plan
@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 40), n_set=st.integers(1, 6), chunk=st.integers(1, 90))
def test_equal_counts_are_the_plan_of_old_row_for_row(n, n_set, chunk):
    old, new = make_plan(n, n_set, chunk), make_plan(n, n_set, chunk, [n] * n_set)
    assert new == old and old.counts is None
    rows = np.arange(n * n_set)
    # the mapping of old: row r is trajectory r % n under setting r // n
    assert np.array_equal(old.trajectory(rows), rows % n) and np.array_equal(old.setting(rows), rows // n)
    assert old.n_rows == n * n_set and old.n_chunks == -(-n * n_set // old.chunk_size)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 30), data=st.data(), chunk=st.integers(1, 50))
def test_unequal_counts_give_each_setting_its_first_ids_once(n, data, chunk):
    counts = data.draw(st.lists(st.integers(1, n), min_size=1, max_size=6))
    plan = make_plan(n, len(counts), chunk, counts)
    assert plan.n_rows == sum(counts) and plan.chunk_size == min(chunk, sum(counts))
    rows = np.concatenate([plan.rows(c) for c in range(plan.n_chunks)])
    assert np.array_equal(rows, np.arange(sum(counts)))  # the chunks cut the rows in order, once each
    s, t = plan.setting(rows), plan.trajectory(rows)
    for i, k in enumerate(counts):  # setting i: rows offsets[i].., trajectories 0..k-1 in order
        assert np.array_equal(t[s == i], np.arange(k))
        assert np.array_equal(rows[s == i], plan.offsets[i] + np.arange(k))


def test_a_small_unequal_plan_by_hand():
    plan = make_plan(5, 3, 4, [5, 2, 3])
    got = [(plan.setting(plan.rows(c)).tolist(), plan.trajectory(plan.rows(c)).tolist()) for c in range(plan.n_chunks)]
    assert got == [([0, 0, 0, 0], [0, 1, 2, 3]), ([0, 1, 1, 2], [4, 0, 1, 0]), ([2, 2], [1, 2])]


@pytest.mark.parametrize("counts, match", [
    ([5, 6], r"counts\[1\] = 6: more than n_paths = 5"),  # just above
    ([5, 0], r"counts\[1\] = 0: out of range"),
    ([5], r"1 trajectory counts for 2 settings"),
])
def test_make_plan_refuses_counts_outside_the_paths(counts, match):
    with pytest.raises(ValueError, match=match):
        make_plan(5, 2, 4, counts)
    assert make_plan(5, 2, 4, [5, 5]).n_rows == 10  # just inside


# ---------------------------------------------------------------- checks of a folder
def test_row_check_counts_each_settings_own_trajectories():
    counts = [4, 2, 3]
    fam, s, t = zip(*[(f, i, j) for f in ("seed_like", "spline") for i, k in enumerate(counts) for j in range(k)])
    check = _parts.RowCheck(["seed_like", "spline"], 3, 4, counts=counts)
    check.add(fam, s, t)
    assert check.finish() == 18
    with pytest.raises(FolderError, match=r"trajectory 2 outside \[0, 2\) of setting 1"):
        _parts.RowCheck(["seed_like"], 3, 4, counts=counts).add(["seed_like"], [1], [2])
    short = _parts.RowCheck(["seed_like", "spline"], 3, 4, counts=counts)
    short.add(fam[:-1], s[:-1], t[:-1])
    with pytest.raises(FolderError, match=r"1 row\(s\) missing, e.g. \(family 'spline', setting 2, trajectory 2\)"):
        short.finish()


def test_the_estimate_counts_each_settings_rows():
    est = _size.estimate(1000, 8, 3001, n_families=2, counts=[1000] * 6 + [256] * 2)
    assert est.rows == 2 * (6000 + 512)
    assert _size.estimate(1000, 8, 3001, n_families=2, counts=[1000] * 8).rows == _size.estimate(1000, 8, 3001,
                                                                                                n_families=2).rows


def test_the_default_sweeps_size_counts_the_oracles_256_paths():
    sw = jaxik.load_sweep(DEFAULT)
    est = _size.check_plan(sw, max_rows=10**6)
    assert est.rows == 6 * 1000 + 2 * 256 and est.grid_cells > 0
    assert plan_shape(sw) == "(1000 trajectories x 6 settings + 256 x 2)"
    assert plan_shape(jaxik.load_sweep(sw.path, {"trajectories": 64})) == "64 trajectories x 8 settings"


# ---------------------------------------------------------------- rows: run_batch and a run folder
# The shape of tests/test_faults.py's sweep (one method, 40 steps of 0.02 s): one kernel.
SWEEP = """
name = "counts"
seed = 3
trajectories = 4
dt = 0.02
steps = 40
chunk_size = 5
worst = 1

[[group]]
method = "fixed"
[group.grid]
tool_speed = [0.2, 0.3]

[[group]]
method = "fixed"
tool_speed = 0.4
trajectories = 2
"""
QUICK = dict(outputs=(), paper=False)


def test_a_folder_with_unequal_counts_merges_and_resumes(tmp_path):
    (tmp_path / "counts.toml").write_text(SWEEP)
    (tmp_path / "full.toml").write_text(SWEEP.replace("trajectories = 2\n", ""))
    res = jaxik.run_sweep(tmp_path / "counts.toml", tmp_path / "run", **QUICK)
    runs = pd.read_parquet(tmp_path / "run" / "runs.parquet")
    assert res.stats["computed_chunks"] == 2 and len(runs) == 10  # 4 + 4 + 2 rows in chunks of 5
    assert runs.groupby("setting")["trajectory"].apply(list).tolist() == [[0, 1, 2, 3]] * 2 + [[0, 1]]
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["setting_trajectories"] == [4, 4, 2] and meta["rows"] == 10
    full = pd.read_parquet(jaxik.run_sweep(tmp_path / "full.toml", tmp_path / "full", **QUICK).out / "runs.parquet")
    keep = full[(full["setting"] < 2) | (full["trajectory"] < 2)]
    pd.testing.assert_frame_equal(runs.drop(columns="row"), keep.drop(columns="row").reset_index(drop=True))
    # Resume: the second part lost, exactly it is computed again, the same table.
    ref = (tmp_path / "run" / "runs.parquet").read_bytes()
    copy = tmp_path / "copy"
    shutil.copytree(tmp_path / "run", copy)
    (copy / "parts" / "seed_like-00001.parquet").unlink()
    (copy / "runs.parquet").unlink()
    again = jaxik.run_sweep(copy / "sweep.toml", copy, resume=True, **QUICK)
    assert again.stats["computed_chunks"] == 1 and (copy / "runs.parquet").read_bytes() == ref
    # A folder of other counts is refused, naming them.
    (tmp_path / "other.toml").write_text(SWEEP.replace("trajectories = 2", "trajectories = 3"))
    with pytest.raises(RunError, match=r"the settings' trajectories differs: \(4, 4, 2\) in the folder, \(4, 4, 3\) here"):
        jaxik.run_sweep(tmp_path / "other.toml", copy, resume=True, **QUICK)
