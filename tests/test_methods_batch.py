"""The gradient resolver and the oracle as registry methods through the batch engine.

One tiny batch (workspace paths, 101 steps) of relay, gradient and oracle rows; its
rows are checked against ``jaxik.oracle`` and ``jaxik.simulate`` on the same paths, and
the soundness theorem (relay clean => oracle feasible, J_star <= the relay's peak J)
is checked on the batch rows themselves.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import jaxik
from jaxik.methods._oracle import BLOCKING, ORACLE_COLUMNS


@pytest.fixture(scope="module")
def batch(methods_batch):
    """The session's shared batch (tests/conftest.py, MethodsBatch): relay, oracle and
    gradient rows on 8 workspace paths of 101 steps."""
    return methods_batch.runs, methods_batch.trajs


N, STEPS = 8, 101


def _traj(trajs, i):
    return jaxik.Trajectory(t=trajs.t[i], r=trajs.r[i], a=trajs.a[i], b=trajs.b[i], s=trajs.s[i])


def test_columns_and_values_per_method(batch):
    df, _ = batch
    assert list(df["method"].unique()) == ["relay", "oracle", "gradient"]
    orc, other = df[df["method"] == "oracle"], df[df["method"] != "oracle"]
    for c in ORACLE_COLUMNS:
        assert c in df
    assert other["J_star"].isna().all() and other["feasible"].isna().all() and other["blocking"].isna().all()
    assert set(orc["blocking"]) <= set(BLOCKING)
    # The common columns of oracle rows follow the theorem (documented in _oracle._solve_rows).
    f = orc["feasible"].to_numpy() == 1
    assert np.array_equal(orc["clean"].to_numpy(), f) and np.array_equal(orc["completed"].to_numpy(), f)
    assert np.array_equal(orc["progress"].to_numpy(), orc["oracle_progress"].to_numpy())
    assert (orc.loc[f, "blocking"] == "none").all() and (orc.loc[~f, "blocking"] != "none").all()
    assert orc["max_J1"].isna().all() and not orc["has_jump"].any()
    assert df.loc[df["method"] == "gradient", "k"].eq(10.0).all() and df.loc[df["method"] != "gradient", "k"].isna().all()
    assert orc["oracle_refine"].eq(1).all()


def test_oracle_rows_match_jaxik_oracle(batch, methods_batch):
    df, trajs = batch
    orc = df[df["method"] == "oracle"].set_index("trajectory")
    for i in range(N):
        res = jaxik.oracle(_traj(trajs, i), methods_batch.ORACLE)
        row = orc.loc[i]
        assert bool(row["feasible"]) == res.feasible
        assert row["blocking"] == res.blocking and int(row["blocking_step"]) == res.blocking_step
        assert float(row["oracle_progress"]) == pytest.approx(res.progress, abs=1e-5)
        if res.feasible:
            # The batch evaluates the path inside the kernel, the trajectory was sampled: ulps apart.
            assert float(row["J_star"]) == pytest.approx(res.J_star, abs=1e-4)
        else:
            assert row["J_star"] == np.inf
    assert 0 < orc["feasible"].sum() < N  # a mix, else the comparison says little (measured 5 of 8)


def test_gradient_rows_match_simulate(batch, methods_batch):
    df, trajs = batch
    g = df[df["method"] == "gradient"].set_index("trajectory")
    for i in (0, 1):
        run = jaxik.simulate(_traj(trajs, i), methods_batch.GRADIENT)
        row = g.loc[i]
        assert bool(row["clean"]) == bool(run.metrics.clean)
        assert int(row["n_emitted"]) == int(run.metrics.n_emitted)
        assert float(row["max_abs_q7"]) == pytest.approx(float(run.metrics.max_abs_q7), abs=1e-4)
        assert float(row["base_travel"]) == pytest.approx(float(run.metrics.base_travel), abs=1e-3)
        # The slope dPhi/dq7 the recording logs: finite wherever a program was emitted.
        assert np.all(np.isfinite(np.asarray(run.J_minus)[np.asarray(run.emitted)]))
    assert g["base_travel"].max() > 0  # the gradient moved the base somewhere


def test_soundness_on_the_batch_rows(batch):
    df, _ = batch
    relay = df[df["method"] == "relay"].set_index("trajectory").sort_index()
    orc = df[df["method"] == "oracle"].set_index("trajectory").sort_index()
    clean = relay["clean"].to_numpy(bool)
    assert clean.any()  # measured: 4 of 8
    assert np.all(orc["feasible"].to_numpy()[clean] == 1)
    peak = relay[[f"max_J{j}" for j in range(1, 7)]].to_numpy().max(-1)
    # J_star <= the relay's peak, up to the relay's float32 sum of q7 (off the grid by ~1e-5 m).
    assert np.all(orc["J_star"].to_numpy()[clean] <= peak[clean] + 2e-5)
    # The oracle's progress is 1 exactly where it is feasible, and bounds the relay's.
    f = orc["feasible"].to_numpy() == 1
    assert np.all(orc["oracle_progress"].to_numpy()[f] == 1.0) and np.all(orc["oracle_progress"].to_numpy()[~f] < 1)
    assert np.all(relay["progress"].to_numpy()[clean] <= orc["oracle_progress"].to_numpy()[clean] + 1e-6)


def test_simulate_replays_the_oracle_plan(batch, methods_batch):
    df, trajs = batch
    orc = df[df["method"] == "oracle"].set_index("trajectory")
    i = int(orc.index[orc["feasible"] == 1][0])
    run = jaxik.simulate(_traj(trajs, i), methods_batch.ORACLE)  # solve, then the plan through the shared step
    assert bool(run.metrics.clean) and int(run.metrics.n_emitted) == STEPS
    assert float(np.max(np.asarray(run.metrics.max_J))) == pytest.approx(float(orc.loc[i, "J_star"]), abs=1e-4)
    with pytest.raises(ValueError, match="q7 = 0"):
        jaxik.simulate(_traj(trajs, i), methods_batch.ORACLE, q7_0=0.5)


# A group's own trajectories (issue 18 item 3; tests/test_group_counts.py): on this batch.
def test_a_settings_first_k_rows_are_its_rows_in_a_full_run(methods_batch):
    """The session's batch (relay, oracle, gradient on 8 paths) again with 8, 3 and 5
    trajectories: each setting's rows are trajectories 0..k-1 and equal the full run's."""
    m = methods_batch
    part = jaxik.run_batch("workspace", m.N, m.SETTINGS, seed=m.SEED, steps=m.STEPS, dt=m.DT, counts=[8, 3, 5])
    assert len(part) == 16 and part["row"].tolist() == list(range(16))
    for s, k in enumerate((8, 3, 5)):
        mine = part[part["setting"] == s]
        assert mine["trajectory"].tolist() == list(range(k))
        full = m.runs[(m.runs["setting"] == s) & (m.runs["trajectory"] < k)]
        pd.testing.assert_frame_equal(mine.drop(columns="row").reset_index(drop=True),
                                      full.drop(columns="row").reset_index(drop=True))
