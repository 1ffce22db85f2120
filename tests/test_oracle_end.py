"""The batch oracle ends each path's DP at the path's end (docs/method.md, "The oracle after
the path's end"): ``jaxik.paths.at_end`` holds from the first step of the end pose on and
never before, and every output equals the DP's run to the last step."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik.core._params import ArmParams, DriveParams, GeneratorParams, MetricParams, Settings
from jaxik.methods import _oracle_dp
from jaxik.paths import File, at_end, family_table, pose_at, write_path

STEPS, DT = 1501, 0.01


@jax.jit
def _along(path, speed, table, ks):
    """s, the pose and at_end of one path at steps ``ks``, as the kernel computes them."""
    dtype = path.orientation.a0.dtype

    def one(k):
        t = k.astype(dtype) * DT
        s, pose = pose_at(path, k, t, speed, table)
        return s, pose, at_end(path, k, t, speed, table)

    return jax.vmap(one)(ks)


def _check_end(path, speed, table, steps):
    """at_end is false before one step and true from it on; the pose is the same at every
    step from there, and moved into it at the step before (just outside)."""
    s, pose, end = jax.tree.map(np.asarray, _along(path, speed, table, jnp.arange(steps, dtype=jnp.int32)))
    k = int(np.argmax(end))
    assert 0 < k < steps - 1 and not end[:k].any() and end[k:].all()
    for x in (s, pose.r, pose.a, pose.b):
        assert (x[k:] == x[k]).all()  # bit for bit
    assert not np.array_equal(pose.r[k - 1], pose.r[k])
    return k


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_at_end_is_where_a_generated_pose_stops(dtype):
    with jax.enable_x64(dtype == "float64"):
        paths = jaxik.sample_family("seed_like", 0, np.arange(3), dtype)
        for i in range(3):
            path = jax.tree.map(lambda x: x[i], paths)
            v = Settings().tool_speed
            k = _check_end(path, np.asarray(v, dtype), None, STEPS)
            assert k == pytest.approx(float(path.total_length) / v / DT, abs=1)  # at L/v


def test_at_end_is_where_a_file_row_stops(tmp_path):
    T = 60
    u = np.linspace(0, 1, T)
    r = np.stack([0.3 + 0.4 * u, np.full(T, 1.1), 0.6 + 0.1 * u], 1)
    a = np.tile([0.0, 1.0, 0.0], (T, 1))
    b = np.tile([0.0, 0.0, 1.0], (T, 1))
    write_path(jaxik.Trajectory(t=np.arange(T) * DT, r=r, a=a, b=b), tmp_path / "p.csv")
    fam = File(path=str(tmp_path / "p.csv"), time_scale=(1.3, 1.7))  # a row's u falls between samples
    table = family_table(fam, 200, DT, "float32")
    paths = jaxik.sample_family(fam, 0, np.arange(2), "float32")
    for i in range(2):
        path = jax.tree.map(lambda x: x[i], paths)
        k = _check_end(path, np.float32(1.0), table, 200)
        assert k == int(np.ceil((T - 1) * float(path.geometry.scale) - 1e-4))


# A mix of outcomes on seed_like paths run past their ends (they end at steps ~700-1300):
# feasible, not within tight drives, blocked by jumps, blocked by a near q7 limit.
SETTINGS = [Settings(), Settings(drive=DriveParams(omega_max=(0.25,) * 6)), Settings(metric=MetricParams(jump_speed=1.0)),
            Settings(arm=ArmParams(q7_max=0.8), gen=GeneratorParams(q7_dot=0.2))]


# Two compiles of the oracle's kernel per dtype (~4 s of CPU each): the end-to-end layer.
@pytest.mark.e2e
@pytest.mark.parametrize("dtype,refine", [("float32", 1), ("float64", 1), ("float32", 2)])
def test_ending_at_the_path_end_changes_no_output(dtype, refine):
    n = 4
    with jax.enable_x64(dtype == "float64"):
        paths = jaxik.sample_family("seed_like", 0, np.arange(n), dtype)
        paths = jax.tree.map(lambda x: np.concatenate([x] * len(SETTINGS)), paths)
        table = jaxik.stack_settings([s for s in SETTINGS for _ in range(n)])
        half = _oracle_dp.half_width(np.asarray(table.gen.q7_dot), np.asarray(table.arm.q7_max), DT, refine)
        run = jax.jit(lambda p, s, early: _oracle_dp.oracle_batch(p, s, STEPS, DT, half=half, refine=refine,
                                                                  to_path_end=early), static_argnums=2)
        early, full = (jax.tree.map(np.asarray, run(paths, table, e)) for e in (True, False))
    for name in early._fields:
        if name != "cells_evaluated":
            assert np.array_equal(getattr(early, name), getattr(full, name)), name
    ends = jaxik.row_steps("seed_like", 0, np.arange(n), STEPS, DT, hold=0.0)
    assert (ends < STEPS - 100).all()  # every path ends well inside the run
    alive = early.last_step == STEPS - 1
    assert (early.cells_evaluated[alive] < full.cells_evaluated[alive]).all()
    assert (early.cells_evaluated[~alive] == full.cells_evaluated[~alive]).all()  # a dead path's rounds: the same
    f, d = early.feasible, early.drive_feasible
    assert f.any() and (~f).any() and (f & ~d).any() and d.any()
