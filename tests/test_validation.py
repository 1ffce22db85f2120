"""Bad input (issue 2, "Bad input"): where user data enters -- building a Trajectory or
a parameter object from concrete values, and simulate -- a ValueError names the argument
and the value. Pytrees must still rebuild from tracers (jit, vmap) and from JAX's
placeholder leaves; the per-sample fk/ik stay pure (no checks, NaN for no solution).
"""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik.core._params import replace

T = 6
DT = 0.01


def arrays(T=T):
    t = np.arange(T) * DT
    r = np.tile([0.1, 1.0, 0.5], (T, 1)) + np.arange(T)[:, None] * [0.003, 0, 0]
    return t, r, np.tile([0, 1.0, 0], (T, 1)), np.tile([0, 0, 1.0], (T, 1))


def raises(name, value):
    """pytest.raises(ValueError) whose message holds the argument's name and the value."""
    return pytest.raises(ValueError, match=rf"{re.escape(name)}.*{re.escape(value)}")


# ---------------------------------------------------------------- Trajectory
def test_valid_trajectory_builds():
    t, r, a, b = arrays()
    tr = jaxik.Trajectory(t=t, r=r, a=a, b=b)
    assert float(tr.dt) == pytest.approx(DT)
    np.testing.assert_allclose(tr.arc_length, np.arange(T) * 0.003, atol=1e-8)


@pytest.mark.parametrize("field,scale,shown", [("a", 1.1, "1.1"), ("b", 0.5, "0.5")])
def test_trajectory_not_unit(field, scale, shown):
    t, r, a, b = arrays()
    kw = dict(t=t, r=r, a=a, b=b)
    kw[field] = kw[field].copy()
    kw[field][3] *= scale
    with raises(f"Trajectory.{field}", shown):
        jaxik.Trajectory(**kw)


def test_trajectory_not_orthogonal():
    t, r, a, b = arrays()
    b = b.copy()
    b[2] = [0, 0.6, 0.8]  # unit, but a·b = 0.6
    with raises("Trajectory.a and .b", "0.6"):
        jaxik.Trajectory(t=t, r=r, a=a, b=b)


@pytest.mark.parametrize("field", ["t", "r", "a", "b", "s"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_trajectory_not_finite(field, bad):
    t, r, a, b = arrays()
    kw = dict(t=t, r=r, a=a, b=b, s=np.arange(T) * 0.003)
    kw[field] = kw[field].astype(float).copy()
    kw[field].flat[4] = bad
    with raises(f"Trajectory.{field}", repr(float(bad))):
        jaxik.Trajectory(**kw)


@pytest.mark.parametrize("step,shown", [(0.0, "0.0"), (-0.01, "-0.01")])
def test_trajectory_dt_not_positive(step, shown):
    t, r, a, b = arrays()
    t = t.copy()
    t[3:] = t[3:] - t[3] + t[2] + step  # one step of `step`, the rest uniform
    with raises("Trajectory.t", shown):
        jaxik.Trajectory(t=t, r=r, a=a, b=b)
    # The whole path backwards (dt < 0 everywhere).
    with raises("Trajectory.t", "-0.01"):
        jaxik.Trajectory(t=-arrays()[0], r=r, a=a, b=b)


def test_trajectory_shapes_and_uniform_dt():
    t, r, a, b = arrays()
    with raises("Trajectory.r", "(6, 3)"):
        jaxik.Trajectory(t=t, r=r[:4], a=a, b=b)
    with raises("Trajectory.t", "(1,)"):
        jaxik.Trajectory(t=t[:1], r=r[:1], a=a[:1], b=b[:1])
    t2 = t.copy()
    t2[4] += 0.004
    with pytest.raises(ValueError, match="Trajectory.t must be uniformly spaced"):
        jaxik.Trajectory(t=t2, r=r, a=a, b=b)
    with raises("Trajectory.s", "(5,)"):
        jaxik.Trajectory(t=t, r=r, a=a, b=b, s=np.zeros(5))


@pytest.mark.parametrize("dt,shown", [(0.0, "0.0"), (-0.01, "-0.01")])
def test_sample_with_bad_dt(dt, shown):
    path = jaxik.Path(jaxik.planar_path(0.9, [0.0, 0.4], 0.0, [0.5], [0.0]), jaxik.constant_orientation())
    with raises("dt = ", shown):  # refused where it enters, by the run-level key's declaration
        jaxik.sample(path, 10, dt, 0.3)


# ---------------------------------------------------------------- parameters
@pytest.mark.parametrize("cls,field,value,shown", [
    (jaxik.ArmParams, "L1", -0.1, "-0.1"),
    (jaxik.ArmParams, "L2", 0.0, "0.0"),
    (jaxik.ArmParams, "L2", -0.7, "-0.7"),
    (jaxik.ArmParams, "L3", -0.2, "-0.2"),
    (jaxik.ArmParams, "L4", -0.1, "-0.1"),
    (jaxik.ArmParams, "q_max", np.array([1, 1, 1, -1.5, 1, 1.0]), "-1.5"),
    (jaxik.ArmParams, "q_max", np.zeros(6), "0.0"),
    (jaxik.ArmParams, "q7_max", -3.0, "-3.0"),
    (jaxik.ArmParams, "q7_max", 0.0, "0.0"),
    (jaxik.GeneratorParams, "J_th", 1.5, "1.5"),
    (jaxik.GeneratorParams, "J_th", -0.1, "-0.1"),
    (jaxik.GeneratorParams, "dq7", 0.0, "0.0"),
    (jaxik.GeneratorParams, "dq7", -0.01, "-0.01"),
    (jaxik.GeneratorParams, "q7_dot", -0.3, "-0.3"),
    (jaxik.DriveParams, "omega_max", np.array([1.5, 1.5, -1, 1.5, 1.5, 1.5]), "-1.0"),
    (jaxik.DriveParams, "v7_max", 0.0, "0.0"),
    (jaxik.MetricParams, "jump_speed", -10.0, "-10.0"),
    (jaxik.MetricParams, "reversal_band", -0.01, "-0.01"),
    (jaxik.Settings, "tool_speed", 0.0, "0.0"),
])
def test_parameter_out_of_range(cls, field, value, shown):
    with raises(f"{cls.__name__}.{field}", shown):
        cls(**{field: value})


@pytest.mark.parametrize("cls,field", [
    (jaxik.ArmParams, "L1"), (jaxik.ArmParams, "L3"), (jaxik.ArmParams, "q7_max"),
    (jaxik.GeneratorParams, "J_th"), (jaxik.GeneratorParams, "dq7"), (jaxik.GeneratorParams, "q7_dot"),
    (jaxik.DriveParams, "v7_max"), (jaxik.MetricParams, "jump_speed"), (jaxik.Settings, "tool_speed"),
])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_parameter_not_finite(cls, field, bad):
    with raises(f"{cls.__name__}.{field}", repr(float(bad))):
        cls(**{field: bad})


def test_parameter_limits_at_the_edges_are_valid():
    jaxik.GeneratorParams(J_th=0.0)
    jaxik.GeneratorParams(J_th=1.0)
    jaxik.GeneratorParams(q7_dot=0.0)
    jaxik.ArmParams(L1=0.0, L4=0.0)
    jaxik.MetricParams(reversal_band=0.0)


def test_parameter_shapes_and_dtypes():
    with raises("ArmParams.q_max", "(5,)"):
        jaxik.ArmParams(q_max=np.ones(5))
    with raises("GeneratorParams.indicators", "(7,)"):
        jaxik.GeneratorParams(indicators=np.ones(7, bool))
    with raises("GeneratorParams.indicators", "float64"):
        jaxik.GeneratorParams(indicators=np.ones(6))


def test_batched_parameter_names_the_bad_row_value():
    with raises("GeneratorParams.J_th", "1.2"):
        jaxik.GeneratorParams(J_th=np.array([0.5, 0.9, 1.2]))
    with raises("ArmParams.L2", "-0.5"):
        jaxik.ArmParams(L2=np.array([0.7, -0.5]))


def test_replace_revalidates():
    g = jaxik.GeneratorParams()
    assert replace(g, J_th=0.5).J_th == 0.5
    with raises("GeneratorParams.J_th", "2.0"):
        replace(g, J_th=2.0)
    with raises("GeneratorParams.dq7", "0.0"):
        dataclasses.replace(g, dq7=0.0)


# ---------------------------------------------------------------- pytrees still rebuild
def test_pytrees_rebuild_under_jit():
    for p in (jaxik.ArmParams(), jaxik.GeneratorParams(), jaxik.DriveParams(), jaxik.MetricParams(),
              jaxik.Settings()):
        out = jax.jit(lambda x: x)(p)
        assert type(out) is type(p)
        for x, y in zip(jax.tree.leaves(out), jax.tree.leaves(p)):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-7)  # float32 under jit
    t, r, a, b = arrays()
    tr = jax.jit(lambda x: x)(jaxik.Trajectory(t=t, r=r, a=a, b=b))
    assert isinstance(tr, jaxik.Trajectory)
    np.testing.assert_allclose(tr.r, r, atol=1e-6)


def test_pytrees_rebuild_from_tracers_and_placeholders():
    # Built inside jit from tracers: no check runs (values unknown), no error.
    f = jax.jit(lambda j: jaxik.GeneratorParams(J_th=j).J_th * 2)
    assert float(f(2.0)) == 4.0  # an out-of-range tracer is not checked (by design)
    # tree.map to non-numeric leaves (JAX does this internally, e.g. for shardings).
    objs = jax.tree.map(lambda _: object(), jaxik.ArmParams())
    assert isinstance(objs, jaxik.ArmParams)
    none_leaves = jax.tree.map(lambda _: None, jaxik.GeneratorParams())
    assert isinstance(none_leaves, jaxik.GeneratorParams)
    shapes = jax.eval_shape(lambda: jaxik.Settings())
    assert isinstance(shapes, jaxik.Settings) and shapes.arm.q_max.shape == (6,)
    # A batch of settings is the same class with a leading axis on every leaf.
    batched = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * 3), jaxik.Settings())
    assert batched.gen.indicators.shape == (3, 6) and batched.arm.q_max.shape == (3, 6)


def test_vmap_over_batched_generator_params():
    gen = jaxik.GeneratorParams(
        J_th=np.array([0.1, 0.9, 0.95]), q7_dot=np.array([0.3, 0.3, 0.6]), dq7=np.array([0.01, 0.02, 0.01]),
        enabled=np.array([True, True, False]), indicators=np.array([[1, 1, 1, 1, 1, 1]] * 2 + [[1, 0, 0, 0, 0, 0]], bool),
    )
    from jaxik.methods import _relay as G

    pose = G.Pose(np.array([0.8, 0.5, 0.6]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))
    with jax.enable_x64(True):
        state = G.init(0.0, jnp.float64)
        new, out = jax.jit(jax.vmap(G.update, in_axes=(None, None, None, 0, None)))(
            state, pose, jaxik.ArmParams(), gen, DT)
    # The pose of test_generator.test_move_minus: J = J1 = 1.0913 whichever mask (J1 is
    # the largest), so rows 0 and 1 move −x at their own q̇7, row 2 is the fixed base.
    j = np.asarray(out.J_total)
    assert j[0] == j[1] == j[2] and j[0] == pytest.approx(1.0913, abs=1e-4)
    assert np.asarray(out.J_plus)[1] != np.asarray(out.J_plus)[0]  # row 1 probes at Δq7 = 0.02
    np.testing.assert_array_equal(np.asarray(out.direction), [-1, -1, 0])
    np.testing.assert_allclose(np.asarray(new.q7), [-0.003, -0.003, 0.0], atol=1e-15)


def test_fk_ik_stay_pure_on_bad_values():
    """No checks in the per-sample functions: a NaN pose gives NaN, not an exception."""
    arm = jaxik.ArmParams()
    q, ok = jax.jit(jaxik.ik)(np.full(3, np.nan, np.float32), np.array([0, 1, 0], np.float32),
                              np.array([0, 0, 1], np.float32), np.float32(0), arm)
    assert not bool(ok) and np.isnan(np.asarray(q)).all()
    r, a, b = jax.jit(jaxik.fk)(np.full(6, np.nan, np.float32), np.float32(0), arm)
    assert np.isnan(np.asarray(r)).all()


# ---------------------------------------------------------------- simulate
@pytest.fixture(scope="module")
def traj():
    t, r, a, b = arrays()
    return jaxik.Trajectory(t=t, r=r, a=a, b=b)


def test_a_batch_iterates_its_rows_and_a_single_trajectory_refuses():
    # JAX clamps an index past an array's end, so iterating by __getitem__ never stopped.
    t, r, a, b = arrays()
    tb = jaxik.Trajectory(t=np.stack([t, t + 1]), r=np.stack([r, r]), a=np.stack([a, a]), b=np.stack([b, b]))
    rows = list(tb)
    assert len(rows) == 2 and [float(x.t[0]) for x in rows] == [float(t[0]), float(t[0]) + 1]
    assert np.array_equal(rows[1].r, tb[1].r)
    with pytest.raises(TypeError, match="not iterable"):
        iter(tb[0])


def test_simulate_rejects_a_batched_trajectory():
    t, r, a, b = arrays()
    tb = jaxik.Trajectory(t=np.stack([t, t]), r=np.stack([r, r]), a=np.stack([a, a]), b=np.stack([b, b]))
    with raises("traj.t", "(2, 6)"):
        jaxik.simulate(tb)


@pytest.mark.parametrize("kw,name,shown", [
    (dict(arm=jaxik.GeneratorParams()), "arm", "GeneratorParams"),
    (dict(gen={"J_th": 0.5}), "gen", "dict"),
    (dict(drive=jaxik.MetricParams()), "drive", "MetricParams"),
    (dict(metric=0.5), "metric", "float"),
])
def test_simulate_rejects_wrong_parameter_types(traj, kw, name, shown):
    with raises(name, shown):
        jaxik.simulate(traj, **kw)


def test_simulate_rejects_a_non_trajectory():
    t, r, a, b = arrays()
    with raises("traj", "tuple"):
        jaxik.simulate((t, r, a, b))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_simulate_rejects_bad_q7_0(traj, bad):
    with raises("q7_0", repr(float(bad))):
        jaxik.simulate(traj, q7_0=bad)


@pytest.mark.parametrize("kw,name", [
    (dict(gen=jaxik.GeneratorParams(J_th=np.array([0.5, 0.9]))), "gen"),
    (dict(arm=jaxik.ArmParams(L1=np.array([0.4, 0.5]))), "arm"),
])
def test_simulate_rejects_batched_parameters(traj, kw, name):
    """simulate runs one setting: a batched parameter pytree (the batch engine's input)
    must be refused with a ValueError naming it, not fail deep inside the scan."""
    with pytest.raises(ValueError, match=name):
        jaxik.simulate(traj, **kw)


# ---------------------------------------------------------------- issue 17: silent wrong results
@pytest.mark.parametrize("field,value,shown", [
    ("arm", jaxik.GeneratorParams(), "GeneratorParams"),
    ("gen", jaxik.ArmParams(), "ArmParams"),
    ("drive", {"v7_max": 1.0}, "dict"),
    ("metric", None, "NoneType"),
])
def test_settings_refuse_a_wrong_nested_type_at_construction(field, value, shown):
    with pytest.raises(ValueError, match=rf"Settings\.{field} must be a jaxik\.\w+Params, got {shown}"):
        jaxik.Settings(**{field: value})


def test_simulate_says_what_it_expects_for_a_method_name(traj):
    with pytest.raises(ValueError, match=r"settings must be a jaxik\.Settings .*got str 'relay'; for method 'relay' "
                                         r"pass jaxik\.Settings\(method='relay'\)"):
        jaxik.simulate(traj, "relay")


@pytest.mark.parametrize("dt,dtype,why", [
    (1e-300, "float32", "dt = 1e-300: rounds to 0.0 in float32"),
    (1e-40, "float32", "below its smallest normal number"),
    (1e300, "float32", "dt = 1e+300: beyond float32"),
    (1e38, "float32", "the run's last time (steps - 1)·dt overflows float32"),
    (True, "float32", "dt = True: must be a number"),
])
def test_a_dt_that_rounds_away_in_the_runs_dtype_is_refused_where_it_enters(dt, dtype, why):
    for call in (lambda: jaxik.run_batch("seed_like", 2, steps=5, dt=dt, dtype=dtype),
                 lambda: jaxik.sample_paths("seed_like", 0, [0], 5, dt, dtype=dtype),
                 lambda: jaxik.sample(jaxik.paper_path_spec(), 5, dt, 0.3)):
        with pytest.raises(ValueError, match=re.escape(why)):
            call()


def test_simulate_refuses_a_trajectory_whose_step_rounds_to_zero():
    t, r, a, b = arrays()
    tr = jaxik.Trajectory(t=np.arange(T) * 1e-300, r=r.astype(np.float32), a=a, b=b)  # float64 t, a float32 run
    with pytest.raises(ValueError, match=r"traj\.t's step dt \(simulate computes in float32.*rounds to 0\.0"):
        jaxik.simulate(tr)
    with pytest.raises(ValueError, match=r"Trajectory\.t: a step dt = .* below the smallest normal float32"):
        jaxik.Trajectory(t=np.arange(T, dtype=np.float32) * np.float32(1e-40), r=r, a=a, b=b)


@pytest.mark.parametrize("devices,why", [([], "devices = []: must hold at least one JAX device"),
                                         (["cpu"], "devices: 'cpu' is not a JAX device"),
                                         (3, "devices = 3: must be a sequence of JAX devices")])
def test_run_batch_refuses_bad_devices(devices, why):
    with pytest.raises(ValueError, match=re.escape(why)):
        jaxik.run_batch("seed_like", 2, steps=5, devices=devices)


def test_load_sweep_names_an_unknown_override(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("trajectories = 2\n")
    with pytest.raises(jaxik.SweepError, match=r"unknown key 'overrides\.bogus'"):
        jaxik.load_sweep(f, {"bogus": 1})
