"""The independent NumPy pass (jaxik.testing) against simulate and the batch engine.

Float64 everywhere; counts must be equal, reals within 1e-9. The rows mix planar and
spline paths (some leaving the fixed base's reach, some with orientation excursions)
with settings that vary every parameter per row, including the generator off.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik.testing import fk as ref_fk
from jaxik.testing import ik as ref_ik
from jaxik.testing import reference_batch

T = 400
DT = 0.01
N_PLANAR = 20
N_SPLINE = 10
INT_FIELDS = {f for f in jaxik.Metrics._fields if f in (
    "completed", "clean", "smooth", "drivable", "stop_reason", "stop_step", "n_emitted", "jumps",
    "reversals", "limit_steps", "limit_entries", "base_direction_changes", "base_switches")}


def _excursion(rng, n, total):
    axis = rng.normal(size=(n, 3))
    on = rng.random(n) < 0.4
    start = rng.uniform(0.1, 0.5, n) * total
    span = rng.uniform(0.1, 0.4, n) * total
    return jaxik.Excursion(
        a0=np.tile([0.0, 1.0, 0.0], (n, 1)), b0=np.tile([0.0, 0.0, 1.0], (n, 1)),
        axis=axis / np.linalg.norm(axis, axis=1, keepdims=True),
        angle=np.where(on, rng.uniform(0.2, 0.9, n), 0.0), s_start=start, s_end=start + span,
    )


def _planar_paths(rng, n):
    K = 5
    lengths = rng.uniform(0.3, 1.2, (n, K))
    turns = rng.uniform(-2.5, 2.5, (n, K))
    curv = np.where(np.arange(K) % 2 == 1, turns / lengths, 0.0)
    # x reaches past 2 m for some rows: beyond the fixed base's reach (~1.5 m).
    start = np.stack([rng.uniform(-1.0, 0.8, n), rng.uniform(0.0, 1.0, n)], 1)
    geo = jax.jit(jax.vmap(jaxik.planar_path))(
        rng.uniform(0.4, 1.2, n), start, rng.uniform(-0.8, 0.8, n), lengths, curv
    )
    total = np.asarray(geo.s0)[:, -1] + np.asarray(geo.length)[:, -1]
    return jaxik.Path(geometry=geo, orientation=_excursion(rng, n, total))


def _spline_paths(rng, n):
    lo, hi = np.array([-1.0, 0.4, 0.0]), np.array([2.2, 1.4, 1.2])
    geo = jax.jit(jax.vmap(jaxik.spline_path))(lo + (hi - lo) * rng.random((n, 5, 3)))
    return jaxik.Path(geometry=geo, orientation=_excursion(rng, n, np.asarray(geo.s_table)[:, -1]))


def _settings(rng, n):
    mask = rng.random((n, 6)) < 0.7
    mask[0] = True  # the seed's settings on row 0 (all indicators)
    mask[1] = False  # nothing enabled: J = −inf, the relay never moves
    mask[2] = [True, False, False, False, False, False]
    levels = np.random.default_rng(n)  # its own stream: the other draws stay as they were
    return jaxik.Settings(
        arm=jaxik.ArmParams(
            L1=rng.uniform(0.3, 0.5, n), L2=rng.uniform(0.6, 0.8, n), L3=rng.uniform(0.6, 0.8, n),
            L4=rng.uniform(0.05, 0.15, n), q_max=rng.uniform(1.2, 2.2, (n, 6)),
            # a third with a tight travel limit, so that the base overruns it
            q7_max=np.where(rng.random(n) < 0.35, rng.uniform(0.02, 0.15, n), rng.uniform(0.3, 3.0, n)),
        ),
        gen=jaxik.GeneratorParams(
            J_th=rng.choice([0.6, 0.8, 0.9, 0.95, 1.0], n), q7_dot=rng.uniform(0.05, 0.6, n),
            dq7=rng.uniform(0.002, 0.05, n), enabled=rng.random(n) < 0.75, indicators=mask,
        ),
        drive=jaxik.DriveParams(omega_max=rng.uniform(0.5, 3.0, (n, 6)), v7_max=rng.uniform(0.1, 1.0, n)),
        metric=jaxik.MetricParams(jump_speed=rng.uniform(4.0, 20.0, n), reversal_band=rng.uniform(0.0, 0.05, n),
                                  max_reversal_rate=levels.uniform(0.5, 20.0, n),
                                  contour_tol=levels.uniform(0.001, 0.05, n)),
        # a few rows fast enough to reach the end of their path: the path time is then shorter
        # than the run, and rates per second use it
        tool_speed=np.where(np.arange(n) % 5 == 4, levels.uniform(1.5, 2.5, n), rng.uniform(0.2, 0.6, n)),
    )


def _row(tree, i):
    return jax.tree.map(lambda x: np.asarray(x)[i], tree)


def _assert_metrics_equal(got: dict, want: dict, rows=slice(None)):
    for f in jaxik.Metrics._fields:
        g, w = np.asarray(got[f])[rows], np.asarray(want[f])[rows]
        assert g.shape == w.shape, (f, g.shape, w.shape)
        if f in INT_FIELDS:
            bad = np.argwhere(g.astype(np.int64) != w.astype(np.int64))
            assert bad.size == 0, f"{f}: first mismatch at {bad[0]}: {g[tuple(bad[0])]} vs {w[tuple(bad[0])]}"
        else:
            np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-9, err_msg=f)


@pytest.fixture(scope="module")
def cases():
    """(paths, settings, reference metrics) for a planar batch and a spline batch."""
    rng = np.random.default_rng(20240611)
    out = []
    with jax.enable_x64(True):
        for paths, n in ((_planar_paths(rng, N_PLANAR), N_PLANAR), (_spline_paths(rng, N_SPLINE), N_SPLINE)):
            settings = _settings(rng, n)
            out.append((paths, settings, reference_batch(paths, settings, T, DT)))
    return out


def test_reference_equals_simulate(cases):
    got_rows = []
    with jax.enable_x64(True):
        for paths, settings, ref in cases:
            traj = jaxik.sample(paths, T, DT, np.asarray(settings.tool_speed))
            n = len(ref["n_emitted"])
            sims = []
            for i in range(n):
                st = _row(settings, i)
                run = jaxik.simulate(traj[i], st.arm, st.gen, st.drive, st.metric)
                sims.append({f: np.asarray(v) for f, v in run.metrics._asdict().items()})
            sim = {f: np.stack([s[f] for s in sims]) for f in jaxik.Metrics._fields}
            _assert_metrics_equal(sim, ref)
            got_rows.append(ref)
    allref = {f: np.concatenate([r[f] for r in got_rows]) for f in jaxik.Metrics._fields}
    # The rows must exercise every outcome, or the comparison proves little.
    reasons = set(allref["stop_reason"].tolist())
    assert reasons == {0, 1, 2}, reasons
    assert allref["jumps"].sum() > 0 and allref["reversals"].sum() > 0
    assert (allref["limit_steps"][:, :6].sum(1) > 0).any() and (allref["limit_steps"][:, 6] > 0).any()
    assert (allref["base_travel"] > 0).sum() >= 5 and (allref["base_direction_changes"] > 0).any()
    assert (allref["n_emitted"] == 0).any() or (allref["n_emitted"] < T).sum() >= 5
    assert allref["clean"].any() and (allref["contour_max"] > 1e-3).any()
    assert allref["smooth"].any()  # levels at their thresholds: tests/test_levels.py
    assert (allref["base_switches"] > 0).any() and (allref["path_time"] < (T - 1) * DT).sum() >= 2


def test_reference_equals_batch_metrics(cases):
    batch = jaxik.batch._batch
    paths, settings, ref = cases[0]
    rows = slice(0, 8)
    with jax.enable_x64(True):
        p, s = _row(paths, rows), _row(settings, rows)
        m = batch.batch_metrics(p, s, T, DT, unroll=1)
        got = {f: np.asarray(v) for f, v in m._asdict().items()}
    _assert_metrics_equal(got, ref, rows)


def test_reference_ik_round_trip():
    # The reference's own IK and FK are mutually consistent on the branch domain (docs/method.md, "Inverse kinematics").
    rng = np.random.default_rng(3)
    n = 2000
    L1, L2, L3, L4 = 0.4, 0.7, 0.7, 0.1
    q2 = rng.uniform(-1.4, 1.4, n)
    q3 = rng.uniform(-3.0, -0.1, n)
    keep = L2 * np.cos(q2) + L3 * np.cos(q2 + q3) > 0.05
    q = np.stack([rng.uniform(-3, 3, n), q2, q3, *rng.uniform(-3, 3, (3, n))], 1)[keep]
    q7 = rng.uniform(-1, 1, len(q))
    ones = np.ones(len(q))
    r, a = ref_fk(q, q7, L1 * ones, L2 * ones, L3 * ones, L4 * ones)
    with jax.enable_x64(True):
        rj, aj, b = jax.vmap(lambda qq, qq7: jaxik.fk(qq, qq7, jaxik.ArmParams()))(jnp.asarray(q), jnp.asarray(q7))
    b = np.asarray(b)
    assert np.abs(np.asarray(rj) - r).max() < 1e-12 and np.abs(np.asarray(aj) - a).max() < 1e-12
    qs, ok = ref_ik(tuple(r.T), tuple(a.T), tuple(b.T), q7, L1, L2, L3, L4)
    assert ok.all()
    r2, a2 = ref_fk(np.stack(qs, 1), q7, L1 * ones, L2 * ones, L3 * ones, L4 * ones)
    assert np.abs(r2 - r).max() < 1e-10 and np.abs(a2 - a).max() < 1e-10
    # Out of reach: flagged, NaN, never a clipped pose.
    far = (r[:, 0] + 3.0, r[:, 1], r[:, 2])
    qs, ok = ref_ik(far, tuple(a.T), tuple(b.T), q7, L1, L2, L3, L4)
    assert not ok.any() and np.isnan(np.stack(qs)).all()
