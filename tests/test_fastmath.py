"""Accuracy of the float32 fast inverse trigonometric functions (jaxik.core._fastmath).

Errors are measured against NumPy float64 of the same float32 inputs, so they are the
errors of the functions alone (not of rounding the inputs).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik.core import _fastmath as fm
from jaxik.core._kinematics import fk, ik

PI32 = np.float32(np.pi)
atan2_j = jax.jit(fm.atan2)
acos_j = jax.jit(fm.arccos)
asin_j = jax.jit(fm.arcsin)


def _ulps(got32, exact64):
    """Error in units of the float32 spacing at the exact result."""
    err = np.abs(got32.astype(np.float64) - exact64)
    return err / np.spacing(np.abs(exact64).astype(np.float32)).astype(np.float64)


def _magnitudes():
    # ±(tiny … huge) on a log grid, plus exact small integers, 1 + 1 ulp and the smallest
    # normal float. (Subnormal inputs are flushed to zero by XLA on CPU, as for jnp.arctan2.)
    m = np.float32(10.0) ** np.linspace(-30, 30, 241, dtype=np.float32)
    extra = np.array([1, 2, 3, 0.5, np.nextafter(np.float32(1), np.float32(2)), np.finfo(np.float32).tiny], np.float32)
    m = np.concatenate([m, extra])
    return np.concatenate([m, -m, np.float32([0.0, -0.0])])


def test_atan2_dense_grid_all_quadrants():
    v = _magnitudes()
    Y, X = np.meshgrid(v, v)
    y, x = Y.ravel(), X.ravel()
    got = np.asarray(atan2_j(y, x))
    exact = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    assert got.dtype == np.float32
    # XLA on CPU flushes subnormal results to zero (jnp.arctan2 too): ulps are counted
    # where the exact result is a normal float, the absolute error everywhere.
    tiny = np.finfo(np.float32).tiny
    sel = (exact == 0) | (np.abs(exact) >= tiny)
    u = _ulps(got[sel], exact[sel])
    assert u.max() <= 2.0, (u.max(), y[sel][u.argmax()], x[sel][u.argmax()])
    assert np.abs(got - exact).max() < 2.7e-7
    # signs follow IEEE in every quadrant, including the signed zeros
    assert np.array_equal(np.signbit(got), np.signbit(np.arctan2(y, x)))


def test_atan2_random_uniform_angles():
    rng = np.random.default_rng(0)
    th = rng.uniform(-np.pi, np.pi, 200_000)
    rad = 10.0 ** rng.uniform(-5, 5, th.size)
    y = (rad * np.sin(th)).astype(np.float32)
    x = (rad * np.cos(th)).astype(np.float32)
    got = np.asarray(atan2_j(y, x))
    exact = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    assert _ulps(got, exact).max() <= 2.0
    assert np.abs(got - exact).max() < 2.7e-7


@pytest.mark.parametrize(
    "y, x, want",
    [
        (0.0, 1.0, 0.0), (-0.0, 1.0, -0.0), (0.0, -1.0, PI32), (-0.0, -1.0, -PI32),
        (0.0, 0.0, 0.0), (-0.0, 0.0, -0.0), (0.0, -0.0, PI32), (-0.0, -0.0, -PI32),
        (1.0, 0.0, np.float32(np.pi / 2)), (-1.0, -0.0, -np.float32(np.pi / 2)),
        (1.0, 1.0, np.float32(np.pi / 4)), (-1.0, -1.0, -np.float32(3 * np.pi / 4)),
        (np.inf, 1.0, np.float32(np.pi / 2)), (1.0, np.inf, 0.0), (1.0, -np.inf, PI32),
        (np.inf, np.inf, np.float32(np.pi / 4)), (-np.inf, -np.inf, -np.float32(3 * np.pi / 4)),
    ],
)
def test_atan2_special_values(y, x, want):
    got = np.asarray(atan2_j(np.float32(y), np.float32(x)))
    assert got == want and np.signbit(got) == np.signbit(want), (y, x, got, want)


def test_atan2_nan_propagates():
    nan = np.float32(np.nan)
    got = np.asarray(atan2_j(np.float32([nan, 1, nan, 0]), np.float32([1, nan, nan, nan])))
    assert np.isnan(got).all()


@pytest.mark.parametrize("fast, exact", [(acos_j, np.arccos), (asin_j, np.arcsin)])
def test_acos_asin_dense_grid(fast, exact):
    x = np.linspace(-1, 1, 2_000_001, dtype=np.float32)
    one = np.float32(1)
    near = [np.nextafter(one, np.float32(0)), -np.nextafter(one, np.float32(0)), 1 - 2**-20, 2**-20 - 1]
    tiny = [1e-37, -1e-37, 1e-30, -1e-30, 1e-7, -1e-7]
    x = np.concatenate([x, np.float32(near + tiny + [1, -1, 0.0, -0.0, 0.5, -0.5])])
    got = np.asarray(fast(x))
    want = exact(x.astype(np.float64))
    assert got.dtype == np.float32
    assert np.abs(got - want).max() < 3.0e-7
    assert _ulps(got, want)[want != 0].max() <= 3.0


def test_acos_asin_edges_exact():
    x = np.float32([1, -1, 0.0, -0.0])
    acos = np.asarray(acos_j(x))
    asin = np.asarray(asin_j(x))
    np.testing.assert_array_equal(acos, np.float32([0, np.pi, np.pi / 2, np.pi / 2]))
    np.testing.assert_array_equal(asin, np.float32([np.pi / 2, -np.pi / 2, 0.0, -0.0]))
    assert np.signbit(asin[3]) and not np.signbit(asin[2])
    assert np.isnan(np.asarray(acos_j(np.float32([1.0001, -1.5, np.nan])))).all()
    assert np.isnan(np.asarray(asin_j(np.float32([1.0001, -1.5, np.nan])))).all()


def test_float64_uses_the_exact_functions():
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        y, x = rng.normal(size=(2, 1000))
        u = rng.uniform(-1, 1, 1000)
        assert np.array_equal(np.asarray(fm.atan2(y, x)), np.asarray(jnp.arctan2(y, x)))
        assert np.array_equal(np.asarray(fm.arccos(u)), np.asarray(jnp.arccos(u)))
        assert np.array_equal(np.asarray(fm.arcsin(u)), np.asarray(jnp.arcsin(u)))
        assert fm.atan2(jnp.float64(1), jnp.float64(2)).dtype == jnp.float64


# ---------------------------------------------------------------- the IK in float32
def _wrap64(x):
    return np.pi - np.mod(np.pi - x, 2 * np.pi)


@pytest.fixture(scope="module")
def poses():
    """Random configurations of the branch domain (docs/method.md, "Inverse kinematics"), their poses and the float64 IK."""
    rng = np.random.default_rng(7)
    n = 30_000
    q2 = rng.uniform(-np.pi / 2, np.pi / 2, n)
    q3 = rng.uniform(-np.pi, 0, n)
    keep = 0.7 * np.cos(q2) + 0.7 * np.cos(q2 + q3) > 0
    q = np.stack([rng.uniform(-np.pi, np.pi, n), q2, q3, *rng.uniform(-np.pi, np.pi, (3, n))], 1)[keep]
    q7 = rng.uniform(-1, 1, len(q))
    arm = jaxik.ArmParams()
    with jax.enable_x64(True):
        r, a, b = jax.jit(jax.vmap(lambda x, y: fk(x, y, arm)))(q, q7)
        q64, ok = jax.jit(jax.vmap(lambda *p: ik(*p, arm)))(r, a, b, q7)
        r, a, b, q64 = (np.asarray(x) for x in (r, a, b, q64))
    assert np.asarray(ok).all()
    f32 = lambda x: x.astype(np.float32)  # noqa: E731
    q32, ok32 = jax.jit(jax.vmap(lambda *p: ik(*p, arm)))(f32(r), f32(a), f32(b), f32(q7))
    assert np.asarray(ok32).all()
    return dict(r=r, a=a, b=b, q7=q7, q64=q64, q32=np.asarray(q32, np.float64))


def test_ik_float32_within_1e5_of_float64(poses):
    """Away from the points where formula (2) itself is ill-conditioned, by 0.3 rad.

    Near q5 ∈ {0, π} (q4 is 0/0), q4, q6 ∈ {0, π} (arccos of ±1), q3 ∈ {0, −π} (arcsin
    of ±1), the sign boundaries α ∈ {0, π}, and W on the vertical through the base, any
    float32 evaluation of formula (2) loses digits (up to ~1 rad at the sign flips), with
    or without fast math; ``test_fast_ik_matches_exact_float32_ik`` covers the rest.
    """
    q64, q32, a, r, q7 = poses["q64"], poses["q32"], poses["a"], poses["r"], poses["q7"]
    q1, _, q3, q4, q5, q6 = q64.T
    alpha = _wrap64(np.arctan2(-a[:, 0], a[:, 1]) - q1)
    w_horizontal = np.hypot(r[:, 0] - q7 - 0.1 * a[:, 0], r[:, 1] - 0.1 * a[:, 1])
    m = 0.3
    away = lambda x: (np.abs(x) > m) & (np.abs(x) < np.pi - m)  # noqa: E731
    good = away(q4) & away(q5) & away(q6) & away(alpha) & (q3 < -m) & (q3 > -np.pi + m) & (w_horizontal > m)
    assert good.sum() > 3000
    err = np.abs(_wrap64(q32 - q64))[good]
    assert err.max() < 1e-5, err.max()
    assert np.median(err.max(1)) < 1e-6


def test_fast_ik_matches_exact_float32_ik(poses, monkeypatch):
    """Over the whole domain, fast math changes the float32 IK by at most a few ulp."""
    arm = jaxik.ArmParams()
    f32 = lambda x: poses[x].astype(np.float32)  # noqa: E731
    args = (f32("r"), f32("a"), f32("b"), f32("q7"))
    monkeypatch.setattr(fm, "atan2", jnp.arctan2)
    monkeypatch.setattr(fm, "arccos", jnp.arccos)
    monkeypatch.setattr(fm, "arcsin", jnp.arcsin)
    q_exact, _ = jax.jit(jax.vmap(lambda *p: ik(*p, arm)))(*args)
    diff = np.abs(_wrap64(poses["q32"] - np.asarray(q_exact, np.float64)))
    assert diff.max() < 1e-6, diff.max()


# ---------------------------------------------------------------- sin, cos, wrap, hypot
def test_sincos_dense_grid():
    x = np.concatenate([
        np.linspace(-20, 20, 1_000_001), np.linspace(-1e4, 1e4, 400_001),
        10.0 ** np.linspace(-30, 4, 20_001), -(10.0 ** np.linspace(-30, 4, 20_001)),
        np.pi / 2 * np.arange(-64, 65),
    ]).astype(np.float32)
    s, c = (np.asarray(v, np.float64) for v in jax.jit(fm.sincos)(x))
    x64 = x.astype(np.float64)
    assert np.abs(s - np.sin(x64)).max() < 1.5e-7
    assert np.abs(c - np.cos(x64)).max() < 1.5e-7
    # in ulps where the result is not tiny (near a zero of sin/cos only the absolute
    # error, ~1e-15 there, is meaningful)
    for got, want in ((s, np.sin(x64)), (c, np.cos(x64))):
        sel = (np.abs(x) <= 20) & (np.abs(want) > 1e-6)
        assert _ulps(got[sel].astype(np.float32), want[sel]).max() <= 2.0
    np.testing.assert_array_equal(np.asarray(jax.jit(fm.sin)(x)), s.astype(np.float32))
    np.testing.assert_array_equal(np.asarray(jax.jit(fm.cos)(x)), c.astype(np.float32))
    bad = np.asarray(jax.jit(fm.sincos)(np.float32([np.inf, -np.inf, np.nan])))
    assert np.isnan(bad).all()


def test_wrap_and_hypot():
    x = np.concatenate([np.linspace(-1e4, 1e4, 1_000_001), np.pi * np.arange(-9, 10)]).astype(np.float32)
    w = np.asarray(jax.jit(fm.wrap)(x), np.float64)
    exact = np.pi - np.mod(np.pi - x.astype(np.float64), 2 * np.pi)
    d = np.abs(w - exact)
    assert np.minimum(d, 2 * np.pi - d).max() < 3e-7  # ±π are one point
    assert (w > -np.float32(np.pi)).all() and (w <= np.float32(np.pi)).all()
    rng = np.random.default_rng(2)
    a, b = (rng.normal(size=(2, 100_000)) * 10.0 ** rng.uniform(-15, 15, (2, 100_000))).astype(np.float32)
    h = np.asarray(jax.jit(fm.hypot)(a, b), np.float64)
    assert (np.abs(h / np.hypot(a.astype(np.float64), b.astype(np.float64)) - 1) < 2.5e-7).all()
    with jax.enable_x64(True):
        y = rng.uniform(-50, 50, 1000)
        np.testing.assert_array_equal(np.asarray(fm.wrap(y)), np.pi - np.mod(np.pi - y, 2 * np.pi))
        np.testing.assert_array_equal(np.asarray(fm.sin(y)), np.asarray(jnp.sin(y)))
        np.testing.assert_array_equal(np.asarray(fm.hypot(y, 2 * y)), np.asarray(jnp.hypot(y, 2 * y)))
