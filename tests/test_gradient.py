"""The gradient resolver: its forward-mode slope, the seed's scenario, stops and parameters."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik.methods import _gradient as G
from jaxik.core._params import ArmParams, GeneratorParams, Settings


def _poses(rng, n):
    r = np.stack([rng.uniform(-0.5, 0.5, n), rng.uniform(0.8, 1.2, n), rng.uniform(0.2, 0.8, n)], -1)
    # Orientations turned from a* = [0 1 0], b* = [0 0 1] about random axes by up to 0.6 rad.
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    th = rng.uniform(0, 0.6, n)[:, None]

    def rot(v):
        return v * np.cos(th) + np.cross(axis, v) * np.sin(th) + axis * (axis @ v)[:, None] * (1 - np.cos(th))

    return r, rot(np.array([0.0, 1.0, 0.0])), rot(np.array([0.0, 0.0, 1.0]))


@jax.jit
def _slope_and_fd(r, a, b, q7, eps):
    arm, gen, tau = ArmParams(), GeneratorParams(), jnp.asarray(0.05, r.dtype)

    def one(r, a, b, x):
        pose = jaxik.Pose(r, a, b)
        phi = lambda y: G.potential(pose, y, arm, gen, tau)[0]  # noqa: E731
        _, d, _ = G.potential_and_slope(pose, x, arm, gen, tau)
        fd1 = (phi(x + eps) - phi(x - eps)) / (2 * eps)
        fd2 = (phi(x + 2 * eps) - phi(x - 2 * eps)) / (4 * eps)
        return d, fd1, fd2

    return jax.vmap(one)(r, a, b, q7)


def test_slope_matches_central_differences_float64():
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        n = 400
        r, a, b = _poses(rng, n)
        q7 = rng.uniform(-0.3, 0.3, n)
        d, fd1, fd2 = (np.asarray(x) for x in _slope_and_fd(r, a, b, q7, 1e-5))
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
