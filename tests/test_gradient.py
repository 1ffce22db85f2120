"""The gradient resolver: its forward-mode slope, the seed's scenario, stops and parameters."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jaxik
from jaxik.core._kinematics import ik_joints, joint_slopes
from jaxik.core._params import ArmParams, GeneratorParams, Settings
from jaxik.methods import _gradient as G


def _poses(rng, n):
    r = np.stack([rng.uniform(-0.5, 0.5, n), rng.uniform(0.8, 1.2, n), rng.uniform(0.2, 0.8, n)], -1)
    # Orientations turned from a* = [0 1 0], b* = [0 0 1] about random axes by up to 0.6 rad.
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    th = rng.uniform(0, 0.6, n)[:, None]

    def rot(v):
        return v * np.cos(th) + np.cross(axis, v) * np.sin(th) + axis * (axis @ v)[:, None] * (1 - np.cos(th))

    return r, rot(np.array([0.0, 1.0, 0.0])), rot(np.array([0.0, 0.0, 1.0]))


def _slope_and_fd_impl(r, a, b, q7, eps):
    arm, gen, tau = ArmParams(), GeneratorParams(), jnp.asarray(0.05, r.dtype)

    def one(r, a, b, x):
        pose = jaxik.Pose(r, a, b)
        phi = lambda y: G.potential(pose, y, arm, gen, tau)[0]  # noqa: E731
        _, d, _ = G.potential_and_slope(pose, x, arm, gen, tau)
        fd1 = (phi(x + eps) - phi(x - eps)) / (2 * eps)
        fd2 = (phi(x + 2 * eps) - phi(x - 2 * eps)) / (4 * eps)
        return d, fd1, fd2

    return jax.vmap(one)(r, a, b, q7)


_slope_and_fd = jax.jit(_slope_and_fd_impl)
_slope_and_fd_legacy = jax.jit(_slope_and_fd_impl, compiler_options={"xla_cpu_use_fusion_emitters": False})


@jax.jit
def _hand_and_jvp(r, a, b, q7):
    """The hand slope and joints' derivatives beside ``jax.jvp``'s of the same functions."""
    arm, gen, tau = ArmParams(), GeneratorParams(), jnp.asarray(0.05, r.dtype)

    def one(r, a, b, x):
        pose = jaxik.Pose(r, a, b)
        one_ = jnp.ones_like(x)
        _, d_jvp = jax.jvp(lambda y: G.potential(pose, y, arm, gen, tau)[0], (x,), (one_,))
        _, d_hand, _ = G.potential_and_slope(pose, x, arm, gen, tau)
        q, dq_jvp = jax.jvp(lambda y: jnp.stack(ik_joints(r, a, b, y, arm)[0]), (x,), (one_,))
        n, den = joint_slopes(tuple(q[i] for i in range(6)), arm)
        return d_hand, d_jvp, jnp.stack(n) / den, dq_jvp, q

    return jax.vmap(one)(r, a, b, q7)


# jax.jvp of the IK compiles slowly (~12 s of the README's layer, cold): the heavier layer.
# The README's layer checks the same slope against central differences (below).
@pytest.mark.e2e
@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), x64=st.booleans())
def test_hand_slope_equals_jvp(seed, x64):
    """The hand-written derivatives (joints, then Φ) against ``jax.jvp`` of the IK and of Φ
    on random poses and base positions, away from the IK's singular positions (sin q3,
    sin q5 and ρ near 0, where both are ill-conditioned); float32 and float64."""
    with jax.enable_x64(x64):
        dtype = np.float64 if x64 else np.float32
        rng = np.random.default_rng(seed)
        r, a, b = (x.astype(dtype) for x in _poses(rng, 64))
        q7 = rng.uniform(-0.5, 0.5, 64).astype(dtype)
        d_hand, d_jvp, dq_hand, dq_jvp, q = (np.asarray(x, np.float64) for x in _hand_and_jvp(r, a, b, q7))
    tol = 1e-12 if x64 else 3e-5  # measured: 1.4e-15 and 4.5e-6 (relative, joints; 2000 poses)
    well = np.isfinite(d_jvp) & (np.abs(np.sin(q[:, 2])) > 0.05) & (np.abs(np.sin(q[:, 4])) > 0.05)
    assert well.sum() >= 32
    scale = np.maximum(1, np.abs(dq_jvp[well]))
    assert np.max(np.abs(dq_hand[well] - dq_jvp[well]) / scale) < tol
    assert np.max(np.abs(d_hand[well] - d_jvp[well]) / np.maximum(1, np.abs(d_jvp[well]))) < tol


@pytest.mark.parametrize("legacy", [False, True], ids=["default emitters", "legacy emitters"])
def test_slope_matches_central_differences_float64(legacy):
    # Under XLA CPU's legacy fusion emitters too: they compiled the jax.jvp tangent of the
    # IK wrong in float64 (23 of 400 poses off by up to 6e-2); the hand slope is right there.
    fn = _slope_and_fd_legacy if legacy else _slope_and_fd
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        n = 400
        r, a, b = _poses(rng, n)
        q7 = rng.uniform(-0.3, 0.3, n)
        d, fd1, fd2 = (np.asarray(x) for x in fn(r, a, b, q7, 1e-5))
        ok = np.isfinite(d)
        # Away from kinks (|q_i| and the max inside J1 switch): the two step sizes agree.
        smooth = ok & (np.abs(fd1 - fd2) < 1e-7)
        assert smooth.sum() >= 0.8 * n
        err = np.abs(d - fd1)[smooth]
        assert err.max() < 1e-6
        assert np.median(np.abs(d[smooth])) > 0.05  # the slopes are not trivially zero


@pytest.fixture(scope="module")
def paper_run():
    traj = jaxik.paper_path()
    return traj, G.simulate_gradient(traj, Settings(), G.GradientParams())


def test_completes_the_seed_scenario(paper_run):
    traj, (m, out) = paper_run
    assert bool(m.completed) and bool(m.clean) and float(m.progress) == 1.0
    assert int(m.n_emitted) == traj.t.shape[0]
    peak = float(jnp.max(m.max_J))
    assert 0.96 < peak < 0.99  # measured 0.977 (the relay: 0.964, the oracle's optimum: 0.730)
    assert float(m.max_abs_q7) == pytest.approx(1.176, abs=0.02)
    # The base speed respects q̇7* and the slope is logged in J_minus.
    dq7 = np.abs(np.diff(np.asarray(out.q7)))
    assert dq7.max() <= 0.3 * 0.01 * (1 + 1e-5)
    assert np.all(np.isfinite(np.asarray(out.J_minus)))
    # At or below J_th the activation is 0 and the base holds still: it moves on 27 % of steps.
    assert 0.15 < float(m.base_moving_fraction) < 0.4


def test_unreachable_stops_and_no_dead_end(paper_run):
    traj, _ = paper_run
    r = np.asarray(traj.r).copy()
    r[5] = [0.2, 0.0, 2.5]  # z beyond L1 + L2 + L3 + L4 = 1.9: out of every base position's reach
    spiked = jaxik.Trajectory(t=traj.t, r=r, a=traj.a, b=traj.b, s=traj.s)
    m, out = G.simulate_gradient(spiked, Settings(), G.GradientParams())  # same shapes: no recompile
    assert int(m.stop_reason) == 2 and int(m.stop_step) == 5 and int(m.n_emitted) == 5
    assert not np.any(np.asarray(out.stop_reason_at) == 1)  # never a dead end


@pytest.mark.parametrize("key,value", [("k", -1.0), ("tau", 0.0), ("width", 1.5)])
def test_params_validated(key, value):
    with pytest.raises(ValueError, match=f"GradientParams.{key}"):
        G.GradientParams(**{key: value})
