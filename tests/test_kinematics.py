"""Forward and inverse kinematics (docs/method.md, "Frames and forward kinematics" and
"Inverse kinematics: formula (2) of the seed, read").

What is checked:
- FK against an independent NumPy chain and the poses docs/method.md states in words;
- FK(IK(FK(q))) = FK(q) over the docs/method.md branch domain (hypothesis, batches of
  configurations per example), in float64 and float32, near the full stretch and the
  third singular position, and at the exact special points (q3 = 0, q5 = 0, x* − q7 = 0);
- IK(FK(q)) = q where the branch is unique, and which configuration is returned otherwise;
- reachability: the annulus |L2 − L3| <= |W − shoulder| <= L2 + L3, NaN outside;
- the seed's printed forms of formula (2), implemented literally here in NumPy, give the
  same joints as jaxik.ik wherever docs/method.md says they are valid;
- jit / vmap / scan and the dtype rules.

Tolerances are the ones issue 2 asks for. The pose tolerances leave out configurations
with W within 1e-6 m (float64) / 1e-3 m (float32) of the vertical through the base (the
first singular position; see ``in_domain``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import jaxik
from jaxik.core._kinematics import fk_parts

PI = np.pi
ARM = jaxik.ArmParams()
B = 64  # configurations per hypothesis example (half edge-biased by hypothesis, half uniform)
HYP = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

_fk_j = jax.jit(jax.vmap(jaxik.fk, in_axes=(0, 0, None)))
_ik_j = jax.jit(jax.vmap(jaxik.ik, in_axes=(0, 0, 0, 0, None)))
_pts_j = jax.jit(jax.vmap(jaxik.joint_points, in_axes=(0, 0, None)))
NPAD = 4096  # every batched call is padded to this many rows: one compile per dtype


def _padded(fn):
    def call(*args):
        *batched, arm = args
        batched = [np.asarray(x) for x in batched]
        n = len(batched[0])
        outs = []
        for lo in range(0, n, NPAD):
            chunk = [x[lo:lo + NPAD] for x in batched]
            m = len(chunk[0])
            chunk = [np.concatenate([x, np.repeat(x[-1:], NPAD - m, 0)]) for x in chunk]
            out = fn(*chunk, arm)
            outs.append(jax.tree.map(lambda o: np.asarray(o)[:m], out))
        return jax.tree.map(lambda *o: np.concatenate(o), *outs)

    return call


_fk, _ik, _pts = _padded(_fk_j), _padded(_ik_j), _padded(_pts_j)
# Single poses (jitted: op-by-op dispatch of the IK costs seconds; the eager path is
# checked once, in test_jit_vmap_scan_agree_with_eager).
_fk1, _ik1, _pts1 = jax.jit(jaxik.fk), jax.jit(jaxik.ik), jax.jit(jaxik.joint_points)


def wrap(x):
    return PI - np.mod(PI - x, 2 * PI)


# ---------------------------------------------------------------- an independent FK
def _rx(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def np_fk(q, q7, L=(0.4, 0.7, 0.7, 0.1)):
    """T = Tx(q7) Tz(L1) Rz(q1) Rx(q2) Ty(L2) Rx(q3) Ty(L3) Ry(q4) Rz(q5) Ty(L4) Ry(q6)."""
    L1, L2, L3, L4 = L
    ey = np.array([0.0, 1.0, 0.0])
    p = np.array([q7, 0.0, L1])
    R = _rz(q[0]) @ _rx(q[1])
    p = p + R @ ey * L2
    R = R @ _rx(q[2])
    w = p + R @ ey * L3
    R = R @ _ry(q[3]) @ _rz(q[4])
    r = w + R @ ey * L4
    R = R @ _ry(q[5])
    return r, R[:, 1], R[:, 2], w


# ---------------------------------------------------------------- strategies
def _floats(lo, hi, open_=False):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, exclude_min=open_, exclude_max=open_)


@st.composite
def configs(draw, q3=(-PI, 0.0), q5=None, band=0.0, n=B):
    """``n`` configurations of the docs/method.md branch domain (the domain condition is
    returned as a mask, so every batch has the same shape and nothing recompiles).

    q2 ∈ (−π/2, π/2), q3 ∈ (q3[0], q3[1]) open, q1 ∈ [−π, π], q7 ∈ [−5, 5]; the wrist
    angles have magnitude in [band, π − band] (band > 0 keeps them off 0 and ±π, where
    arccos/arcsin of ±1 limit the conditioning); ``q5`` overrides q5's magnitude range.
    """
    h = n // 2
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)

    def col(lo, hi, open_=False):
        a = draw(hnp.arrays(np.float64, h, elements=_floats(lo, hi, open_)))
        return np.concatenate([a, rng.uniform(lo, hi, n - h)])

    def wrist(lo, hi):
        mag = col(lo, hi)
        sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
        return mag * sign

    q5lo, q5hi = q5 if q5 is not None else (band, PI - band)
    q = np.stack([
        col(-PI, PI), col(-PI / 2, PI / 2, True), col(q3[0], q3[1], True),
        wrist(band, PI - band), wrist(q5lo, q5hi), wrist(band, PI - band),
    ], 1)
    q7 = col(-5.0, 5.0)
    return q, q7


def in_domain(q, arm=ARM, axis_clearance=0.0):
    """The docs/method.md condition L2 cos q2 + L3 cos(q2 + q3) > 0 (W in front of the column).

    ``axis_clearance`` > 0 asks W to be that far (m) from the vertical through the base:
    at the first singular position q1 = atan2(−W_x, W_y) is decided by rounding, and a
    compiled (jit/vmap) IK is then not self-consistent (see the report)."""
    return arm.L2 * np.cos(q[:, 1]) + arm.L3 * np.cos(q[:, 1] + q[:, 2]) > axis_clearance


# Clearance from the column axis used by the tolerance tests (see in_domain).
AXIS64, AXIS32 = 1e-6, 1e-3


def roundtrip(q, q7, dtype, arm=ARM):
    """Max abs error of (r, a, b) per row for FK(IK(FK(q))) vs FK(q), the IK result and flag."""
    q, q7 = q.astype(dtype), q7.astype(dtype)
    r, a, b = _fk(q, q7, arm)
    qi, ok = _ik(r, a, b, q7, arm)
    r2, a2, b2 = _fk(qi, q7, arm)
    err = np.maximum.reduce([np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)).max(1)
                             for x, y in ((r, r2), (a, a2), (b, b2))])
    return err, np.asarray(qi, np.float64), np.asarray(ok)


# ---------------------------------------------------------------- forward kinematics
def test_fk_rest_pose_as_stated_in_model():
    r, a, b = _fk1(np.zeros(6), 0.0, ARM)
    np.testing.assert_allclose(r, [0, 1.5, 0.4], atol=1e-7)
    np.testing.assert_allclose(a, [0, 1, 0], atol=1e-7)
    np.testing.assert_allclose(b, [0, 0, 1], atol=1e-7)
    pts = _pts1(np.zeros(6), 0.25, ARM)
    np.testing.assert_allclose(pts[3], [0.25, 1.4, 0.4], atol=1e-6)  # W = (q7, L2+L3, L1)


def test_fk_q2_tilts_down_and_vertical_line():
    # q2 = +π/2, q3 = 0: L1, L2, L3 on one vertical line, pointing down (+z).
    pts = np.asarray(_pts1(np.array([0, PI / 2, 0, 0, 0, 0.0]), 0.0, ARM))
    np.testing.assert_allclose(pts[2], [0, 0, 1.1], atol=1e-6)
    np.testing.assert_allclose(pts[3], [0, 0, 1.8], atol=1e-6)
    pts = np.asarray(_pts1(np.array([0, 0.3, 0, 0, 0, 0.0]), 0.0, ARM))
    assert pts[2, 2] > 0.4  # the elbow goes deeper


def test_fk_matches_numpy_chain():
    rng = np.random.default_rng(0)
    q = rng.uniform(-4, 4, (50, 6))
    q7 = rng.uniform(-3, 3, 50)
    with jax.enable_x64(True):
        r, a, b = (np.asarray(x) for x in _fk(q, q7, ARM))
        pts = np.asarray(_pts(q, q7, ARM))
    for i in range(50):
        r0, a0, b0, w0 = np_fk(q[i], q7[i])
        np.testing.assert_allclose(r[i], r0, atol=1e-13)
        np.testing.assert_allclose(a[i], a0, atol=1e-13)
        np.testing.assert_allclose(b[i], b0, atol=1e-13)
        np.testing.assert_allclose(pts[i, 3], w0, atol=1e-13)
        np.testing.assert_allclose(pts[i, 4], r0, atol=1e-13)


# ---------------------------------------------------------------- FK(IK(FK(q)))

def _check_roundtrip(q, q7, dtype, tol):
    """Every in-domain configuration is reachable and FK(IK(FK(q))) is within ``tol``
    (away from the column axis, where q1 is set by rounding)."""
    x64 = dtype == np.float64
    with jax.enable_x64(x64):
        err, _, ok = roundtrip(q, q7, dtype)
    clearance = AXIS64 if x64 else AXIS32
    # float64 reaches every in-domain pose; float32 those clear of the column axis.
    assert ok[in_domain(q) if x64 else in_domain(q, axis_clearance=AXIS32)].all()
    m = in_domain(q, axis_clearance=clearance)
    assert err[m].max(initial=0) < tol, err[m].max()


@HYP
@given(configs(band=1e-3))
def test_roundtrip_float64_domain(cq):
    """1e-9 in float64 with the wrist angles at least 1e-3 from 0 and ±π."""
    _check_roundtrip(*cq, np.float64, 1e-9)


@HYP
@given(configs(band=0.0))
def test_roundtrip_float64_whole_domain_1e6(cq):
    """Every configuration of the domain, wrist angles included, within 1e-6 in float64."""
    _check_roundtrip(*cq, np.float64, 1e-6)


@HYP
@given(st.one_of(configs(q3=(-1e-3, 0.0), band=0.0), configs(q5=(0.0, 1e-3), band=0.0)))
def test_roundtrip_float64_near_full_stretch_and_q5_zero(cq):
    """Within 1e-3 rad of q3 = 0 or of q5 = 0: 1e-6 (arcsin/arccos near ±1)."""
    _check_roundtrip(*cq, np.float64, 1e-6)


@HYP
@given(configs(band=0.0))
def test_roundtrip_float32_whole_domain(cq):
    """float32 within 1e-4 over the whole domain, wrist angles at 0 and ±π included."""
    _check_roundtrip(*cq, np.float32, 1e-4)


def _edge_batch(j, val, n=4000, seed=1):
    rng = np.random.default_rng(seed)
    q = np.stack([rng.uniform(-PI, PI, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-PI, 0, n),
                  *rng.uniform(-PI, PI, (3, n))], 1)
    q[:, j] = val
    q = q[in_domain(q, axis_clearance=AXIS32)]
    return q, rng.uniform(-3, 3, len(q))


# Exact special points of the wrist: arccos(±1) / 0-by-0 territory for formula (2).
_WRIST_EDGES = [(3, 0.0), (3, PI), (4, 0.0), (4, PI), (5, 0.0), (5, PI)]


@pytest.mark.parametrize("j,val", _WRIST_EDGES)
def test_roundtrip_exact_wrist_edges(j, val):
    """q4, q5 or q6 exactly 0 or π: 1e-9 in float64, 1e-4 in float32 (part of the domain)."""
    q, q7 = _edge_batch(j, val)
    with jax.enable_x64(True):
        err, _, ok = roundtrip(q, q7, np.float64)
    assert ok.all()
    assert err.max() < 1e-9, err.max()
    err, _, ok = roundtrip(q, q7, np.float32)
    assert ok.all()
    assert err.max() < 1e-4, err.max()


@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-9), (np.float32, 1e-4)])
def test_full_stretch_q3_zero_exactly(dtype, tol):
    """q3 = 0: reachable (the rounding excess is clipped, not flagged) and reproduced."""
    rng = np.random.default_rng(4)
    n = 3000
    band = 1e-3 if dtype == np.float64 else 0.1
    mag = lambda: rng.uniform(band, PI - band, n) * rng.choice([-1, 1], n)  # noqa: E731
    q = np.stack([rng.uniform(-PI, PI, n), rng.uniform(-1.55, 1.55, n), np.zeros(n), mag(), mag(), mag()], 1)
    with jax.enable_x64(dtype == np.float64):
        err, qi, ok = roundtrip(q, rng.uniform(-3, 3, n), dtype)
    assert ok.all()
    assert err.max() < tol, err.max()
    # The branch q3 ∈ (−π, 0]: at full stretch q3 comes back as 0 up to the arcsin
    # conditioning (sqrt of the rounding): 1e-7 in float64, 2e-3 in float32.
    assert np.abs(qi[:, 2]).max() < (1e-7 if dtype == np.float64 else 2e-3)
    assert qi[:, 2].max() <= (1e-15 if dtype == np.float64 else 1e-6)


@pytest.mark.parametrize("dtype,excess", [(np.float64, 1e-7), (np.float32, 1e-3)])
def test_beyond_full_stretch_is_flagged(dtype, excess):
    """Just past the reach (by far more than rounding): reachable = False and q all NaN."""
    rng = np.random.default_rng(5)
    n = 500
    q = np.stack([rng.uniform(-PI, PI, n), rng.uniform(-1.5, 1.5, n), np.zeros(n),
                  *rng.uniform(-PI, PI, (3, n))], 1)
    q7 = rng.uniform(-3, 3, n)
    with jax.enable_x64(dtype == np.float64):
        r, a, b = (np.asarray(x, np.float64) for x in _fk(q.astype(dtype), q7.astype(dtype), ARM))
        pts = np.asarray(_pts(q, q7, ARM), np.float64)
        out = (pts[:, 3] - pts[:, 1]) / np.linalg.norm(pts[:, 3] - pts[:, 1], axis=1, keepdims=True)
        r_far = r + excess * out  # W moves radially away from the shoulder
        qi, ok = _ik(r_far.astype(dtype), a.astype(dtype), b.astype(dtype), q7.astype(dtype), ARM)
    assert not np.asarray(ok).any()
    assert np.isnan(np.asarray(qi)).all()


def _q5_zero_batch(n=3000, seed=6):
    rng = np.random.default_rng(seed)
    q = np.stack([rng.uniform(-PI, PI, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-PI + 0.5, -0.5, n),
                  rng.uniform(-PI, PI, n), np.zeros(n), rng.uniform(-PI, PI, n)], 1)
    q = q[in_domain(q, axis_clearance=0.05)]
    return q, rng.uniform(-3, 3, len(q))


def test_q5_zero_exactly_pose_reproduced():
    q, q7 = _q5_zero_batch()
    with jax.enable_x64(True):
        err, qi, ok = roundtrip(q, q7, np.float64)
    assert ok.all()
    assert err.max() < 1e-6, err.max()
    # The roll about the forearm is q4 + q6 (q5 = 0): reproduced whatever the split.
    np.testing.assert_allclose(wrap(qi[:, 3] + qi[:, 5] - q[:, 3] - q[:, 5]), 0, atol=1e-6)


def test_q5_zero_explicit_pose_q4_zero_q6_takes_the_roll():
    # Row 0 an arbitrary pose with q5 = 0, row 1 the seed's rest pose q = 0.
    q = np.array([[0.3, 0.2, -0.5, 0.7, 0.0, 0.1], np.zeros(6)])
    q7 = np.array([0.4, 0.0])
    with jax.enable_x64(True):
        r, a, b = _fk(q, q7, ARM)
        qi, ok = _ik(r, a, b, q7, ARM)
    assert ok.all()
    assert qi[0, 3] == 0.0 and abs(qi[0, 4]) < 1e-7
    np.testing.assert_allclose(qi[0, [0, 1, 2, 5]], [0.3, 0.2, -0.5, 0.8], atol=1e-7)
    np.testing.assert_array_equal(np.abs(qi[1]), np.zeros(6))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_q5_zero_exactly_q4_returned_zero(dtype):
    """docs/method.md: at the third singular position q4 = 0 and q6 takes the whole roll.

    (q3 is kept 0.5 rad away from 0 and −π, where the arcsin conditioning of q2 makes the
    computed forearm direction, and with it q5, differ from 0 by more than rounding.)"""
    q, q7 = _q5_zero_batch()
    with jax.enable_x64(dtype == np.float64):
        err, qi, ok = roundtrip(q, q7, dtype)
    assert ok.all()
    assert (qi[:, 3] == 0).all(), np.mean(qi[:, 3] != 0)
    np.testing.assert_allclose(wrap(qi[:, 5] - q[:, 3] - q[:, 5]), 0, atol=1e-6 if dtype == np.float64 else 1e-3)


def _hex(*xs):
    return np.array([float.fromhex(x) for x in xs])


def test_batched_ik_equals_single_pose_ik():
    """vmap must not change the answer. Regression for the third-singular-position test
    being evaluated differently in two places of one fused batch kernel: this pose
    (FK of q = (1.25, 0.6796875, −1, 0, 0, 0), q7 = 2.29655446429944, exact bits below)
    came back from a batch of 64 as q4 = −π/2, q5 = −1.5e-8, q6 = 0, a pose 1.05 off,
    while the single call returned q4 = q5 = q6 = 0."""
    r = _hex("0x1.0f2f6ffd1fa4dp+0", "0x1.a4f7a40d6aaacp-2", "0x1.2d1ab770fb90fp-1")
    a = _hex("-0x1.cd2ab5e7ede56p-1", "0x1.32778ada710b8p-2", "-0x1.426b7e69ee696p-2")
    b = _hex("-0x1.31f8b5c9b8ca4p-2", "0x1.96aa315559d0dp-4", "0x1.e5f54b436e9d1p-1")
    q7 = 2.29655446429944
    with jax.enable_x64(True):
        single, _ = _ik1(r, a, b, q7, ARM)
        tile = lambda x: np.tile(x, (B, 1))  # noqa: E731
        batch, _ = _ik_j(tile(r), tile(a), tile(b), np.full(B, q7), ARM)  # unpadded: the shape matters
        r2, a2, b2 = (np.asarray(x) for x in _fk(np.asarray(batch), np.full(B, q7), ARM))
    np.testing.assert_allclose(np.asarray(batch), np.tile(np.asarray(single), (B, 1)), atol=1e-7)
    for x, y in ((r2, r), (a2, a), (b2, b)):
        np.testing.assert_allclose(x, tile(y), atol=1e-9)


def test_tool_straight_ahead_x_minus_q7_exactly_zero():
    """x* − q7 = 0 with the seed's a* = [0 1 0], b* = [0 0 1]: α = 0 takes sign(0) = +1,
    the pose is reproduced, and the result is the limit from x* − q7 → 0+ (not 0−:
    crossing 0 flips q5, the seed's reversal)."""
    rng = np.random.default_rng(8)
    n = 200
    q7 = rng.uniform(-3, 3, n)
    y = rng.uniform(0.6, 1.3, n)
    z = rng.uniform(0.0, 0.9, n)
    a = np.tile([0.0, 1.0, 0.0], (n, 1))
    b = np.tile([0.0, 0.0, 1.0], (n, 1))
    with jax.enable_x64(True):
        r = np.stack([q7, y, z], 1)
        assert (r[:, 0] - q7 == 0).all()
        qi, ok = (np.asarray(x) for x in _ik(r, a, b, q7, ARM))
        r2, a2, b2 = (np.asarray(x) for x in _fk(qi, q7, ARM))
        eps = 1e-9
        qp, _ = _ik(r + [eps, 0, 0], a, b, q7, ARM)
        qm, _ = _ik(r - [eps, 0, 0], a, b, q7, ARM)
    assert ok.all()
    for x, y_ in ((r, r2), (a, a2), (b, b2)):
        np.testing.assert_allclose(y_, x, atol=1e-9)
    assert (qi[:, 0] == 0).all()
    phi = qi[:, 1] + qi[:, 2]
    np.testing.assert_allclose(qi[:, 4], np.abs(phi), atol=1e-7)  # q5 = +|φ| (sign(0) = +1)
    np.testing.assert_allclose(np.asarray(qp), qi, atol=1e-6)
    np.testing.assert_allclose(np.asarray(qm)[:, 4], -qi[:, 4], atol=1e-6)


# ---------------------------------------------------------------- which configuration
@HYP
@given(configs(band=1e-3))
def test_ik_recovers_q_where_the_branch_is_unique(cq):
    """IK(FK(q)) = q for |q4| < π/2 and q5 ≠ 0, ±π (and the domain above).

    Why these conditions (derived from formula (2)): in the forearm frame a = (−cos q4
    sin q5, cos q5, sin q4 sin q5), so sign(α) = sign(cos q4 sin q5), which equals
    sign(q5) exactly when cos q4 > 0; q4's sign sign(α) sign(k cos φ) = sign(cos q4 sin q4);
    b·c = cos q6 and β = (c × b)·a = sin q6. For cos q4 < 0 the IK returns the other
    wrist (q4 + π, −q5, q6 + π), the same pose.
    """
    q, q7 = cq
    with jax.enable_x64(True):
        _, qi, ok = roundtrip(q, q7, np.float64)
    assert ok[in_domain(q)].all()
    # Unique also needs W off the column axis (q1) and off the elbow's ends q3 ∈ {0, −π}
    # (q2, q3 from arcsin of ±1, and W at the shoulder when L2 = L3).
    m = in_domain(q, axis_clearance=1e-3) & (q[:, 2] < -1e-3) & (q[:, 2] > -PI + 1e-3)
    front = m & (np.abs(q[:, 3]) < PI / 2 - 1e-3)
    back = m & (np.abs(q[:, 3]) > PI / 2 + 1e-3)
    tol = 1e-6
    np.testing.assert_allclose(wrap(qi[front] - q[front]), 0, atol=tol)
    other = q[back].copy()
    other[:, 3] = wrap(other[:, 3] + PI)
    other[:, 4] = -other[:, 4]
    other[:, 5] = wrap(other[:, 5] + PI)
    np.testing.assert_allclose(wrap(qi[back] - other), 0, atol=tol)


def test_ik_branch_for_any_configuration():
    """Outside the domain (elbow up, arm leaning back) the IK returns the elbow-down,
    front configuration of the same pose: q3 in (−π, 0], and FK reproduces the pose."""
    rng = np.random.default_rng(9)
    n = 5000
    q = rng.uniform(-PI, PI, (n, 6))
    w = np.abs(q[:, 3:])
    keep = np.minimum(w, PI - w).min(1) > 1e-3
    with jax.enable_x64(True):
        err, qi, ok = roundtrip(q[keep], rng.uniform(-3, 3, keep.sum()), np.float64)
    assert ok.all()
    assert err.max() < 1e-9
    assert qi[:, 2].max() <= 1e-15 and qi[:, 2].min() > -PI
    assert (np.abs(qi) <= PI).all()


# ---------------------------------------------------------------- reachability
@pytest.mark.parametrize("L", [(0.4, 0.7, 0.7, 0.1), (0.2, 0.9, 0.5, 0.15)])
def test_reachable_is_the_annulus_and_nan_outside(L):
    """reachable ⟺ |L2 − L3| <= |W − shoulder| <= L2 + L3 (a margin of 1e-9 apart), and
    an unreachable pose gives NaN everywhere (never a clipped pose)."""
    arm = jaxik.ArmParams(L1=L[0], L2=L[1], L3=L[2], L4=L[3])
    rng = np.random.default_rng(10)
    n = 4000
    q7 = rng.uniform(-2, 2, n)
    d = rng.uniform(0, 1.3 * (L[1] + L[2]), n)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.stack([q7, np.zeros(n), np.full(n, L[0])], 1) + d[:, None] * u
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(a, rng.normal(size=(n, 3)))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    r = w + L[3] * a
    inner, outer = abs(L[1] - L[2]), L[1] + L[2]
    clear = (np.abs(d - inner) > 1e-9) & (np.abs(d - outer) > 1e-9)
    want = (d >= inner) & (d <= outer)
    with jax.enable_x64(True):
        qi, ok = (np.asarray(x) for x in _ik(r, a, b, q7, arm))
        r2, a2, b2 = (np.asarray(x) for x in _fk(np.nan_to_num(qi), q7, arm))
    np.testing.assert_array_equal(ok[clear], want[clear])
    assert want.sum() > 500 and (~want).sum() > 500
    assert np.isnan(qi[~ok]).all()
    assert np.isfinite(qi[ok]).all()
    np.testing.assert_allclose(r2[ok & clear], r[ok & clear], atol=1e-8)
    np.testing.assert_allclose(a2[ok & clear], a[ok & clear], atol=1e-8)


def test_out_of_reach_float32_gives_nan():
    # Row 0 straight ahead beyond the reach; rows 1, 2 the same far point with the base at
    # 0 (out of reach) and moved 1.8 m towards it along x (within reach).
    r = np.array([[0.0, 2.5, 0.4], [2.0, 1.0, 0.4], [2.0, 1.0, 0.4]], np.float32)
    a = np.tile(np.array([0, 1, 0], np.float32), (3, 1))
    b = np.tile(np.array([0, 0, 1], np.float32), (3, 1))
    q, ok = _ik(r, a, b, np.array([0, 0, 1.8], np.float32), ARM)
    assert q.dtype == np.float32
    np.testing.assert_array_equal(ok, [False, False, True])
    assert np.isnan(q[:2]).all() and np.isfinite(q[2]).all()


# ---------------------------------------------------------------- the seed's printed forms
def _sgn(x):
    return np.where(x >= 0, 1.0, -1.0)  # docs/method.md: sign(0) = +1


def seed_printed_ik(r, a, b, q7, L=(0.4, 0.7, 0.7, 0.1)):
    """Formula (2) as printed in the seed, literally (with f1's r_x corrected to W_z and
    q6's "+" read as "="), one pose at a time, in NumPy."""
    L1, L2, L3, L4 = L
    ax, ay, az = a
    bx, by, bz = b
    rx, ry, rz = r[0] - q7, r[1], r[2]
    q1 = -np.arctan((rx - ax * L4) / (ry - ay * L4))
    f1 = (rz - az * L4 - L1) / L3
    f2 = -L2 / L3
    f3 = (ry - ay * L4) / (L3 * np.cos(q1))
    g1, g2, g3 = 2 * f1 * f2, 2 * f2 * f3, 1 - f1**2 - f2**2 - f3**2
    q2 = np.arcsin(g3 / np.sqrt(g1**2 + g2**2)) - np.arctan(f3 / f1)
    q3 = np.arcsin(f1 + f2 * np.sin(q2)) - q2
    q4, q5, q6 = seed_printed_wrist(q1, q2 + q3, a, b)
    return np.array([q1, q2, q3, q4, q5, q6])


def seed_printed_wrist(q1, phi, a, b):
    """The printed q4, q5, q6 (sign(k), the two-component β) for given q1 and φ = q2 + q3."""
    ax, ay, az = a
    bx, by, bz = b
    s1, c1, sp, cp = np.sin(q1), np.cos(q1), np.sin(phi), np.cos(phi)
    alpha = -np.arctan(ax / ay) - q1
    q5 = _sgn(alpha) * np.arccos(-ax * s1 * cp + ay * c1 * cp + az * sp)
    k = az - sp * np.cos(q5)
    q4 = _sgn(alpha) * _sgn(k) * np.arccos((-ax * c1 - ay * s1) / np.sin(q5))
    s4, c4 = np.sin(q4), np.cos(q4)
    gx = (-c1 * sp * c4 + s1 * s4) * bz - cp * c4 * by
    gy = cp * c4 * bx - (s1 * sp * c4 + c1 * s4) * bz
    beta = gx * ax + gy * ay
    q6 = _sgn(beta) * np.arccos(bx * (c1 * s4 + s1 * sp * c4) + by * (s1 * s4 - c1 * sp * c4) + bz * cp * c4)
    return q4, q5, q6


def _horizontal_a_poses(rng, n):
    """Poses with a_z = 0 and a_y > 0 (a* horizontal, pointing forward), b ⊥ a."""
    t = rng.uniform(-1.4, 1.4, n)
    a = np.stack([-np.sin(t), np.cos(t), np.zeros(n)], 1)
    side = np.stack([np.cos(t), np.sin(t), np.zeros(n)], 1)
    u = rng.uniform(-PI, PI, n)
    b = np.cos(u)[:, None] * np.array([0, 0, 1.0]) + np.sin(u)[:, None] * side
    q7 = rng.uniform(-2, 2, n)
    r = np.stack([q7 + rng.uniform(-0.8, 0.8, n), rng.uniform(0.2, 1.4, n), rng.uniform(-0.6, 1.2, n)], 1)
    return r, a, b, q7


def test_seed_printed_forms_equal_implemented_where_valid():
    """docs/method.md table: equal for W_y > 0, f1 < 0, |φ| < π/2 (cos φ > 0), a_y > 0, a_z = 0."""
    rng = np.random.default_rng(11)
    r, a, b, q7 = _horizontal_a_poses(rng, 20000)
    with jax.enable_x64(True):
        qi, ok = (np.asarray(x) for x in _ik(r, a, b, q7, ARM))
    wy = r[:, 1] - 0.1 * a[:, 1]
    f1 = (r[:, 2] - 0.1 * a[:, 2] - 0.4) / 0.7
    phi = qi[:, 1] + qi[:, 2]
    band = lambda x: np.minimum(np.abs(x), PI - np.abs(x)) > 1e-3  # noqa: E731 (arccos conditioning)
    valid = ok & (wy > 0) & (f1 < 0) & (np.abs(phi) < PI / 2) & (a[:, 1] > 0)
    valid &= band(qi[:, 3]) & band(qi[:, 4]) & band(qi[:, 5])
    assert valid.sum() > 2000
    seed = np.array([seed_printed_ik(r[i], a[i], b[i], q7[i]) for i in np.flatnonzero(valid)])
    np.testing.assert_allclose(seed, qi[valid], atol=1e-9)


def _misses(x, y, tol=1e-3):
    """Rows where x does not reproduce y (NaN, from an arcsin of more than 1, is a miss)."""
    return ~(np.abs(x - y).max(1) < tol)


def test_seed_printed_forms_fail_where_model_says_they_do():
    """The readings docs/method.md decided, shown on poses: where f1 > 0 the printed arctg(f3/f1)
    is off by π; where |φ| > π/2 the printed arcsin for q3 cannot return φ; where cos φ < 0
    the printed sign(k) picks the wrong q4 (given the right arm angles). jaxik.ik
    reproduces them all. (The two-component β, by contrast, is never wrong: see below.)"""
    rng = np.random.default_rng(12)
    with jax.enable_x64(True):
        # f1 > 0: W below the shoulder (z down); a, b as in the valid region.
        r, a, b, q7 = _horizontal_a_poses(rng, 4000)
        qi, ok = (np.asarray(x) for x in _ik(r, a, b, q7, ARM))
        f1 = (r[:, 2] - 0.4) / 0.7
        sel = np.flatnonzero(ok & (f1 > 0.05) & (r[:, 1] > 0.3))[:200]
        assert len(sel) > 50
        with np.errstate(invalid="ignore"):
            seed = np.array([seed_printed_ik(r[i], a[i], b[i], q7[i]) for i in sel])
            r_seed = np.array([np_fk(s, q7[i])[0] for s, i in zip(seed, sel)])
        r_impl = np.array([np_fk(qi[i], q7[i])[0] for i in sel])
        assert _misses(r_seed, r[sel]).all()
        np.testing.assert_allclose(r_impl, r[sel], atol=1e-9)

        # The forearm pointing back (|φ| > π/2, cos φ < 0), wrist off its edges.
        n = 4000
        q = np.stack([rng.uniform(-1, 1, n), rng.uniform(-1.2, 1.2, n), rng.uniform(-3.0, -0.2, n),
                      rng.uniform(0.2, 1.3, n), rng.uniform(0.2, 2.9, n), rng.uniform(-2.9, 2.9, n)], 1)
        q = q[(np.cos(q[:, 1] + q[:, 2]) < -0.1) & in_domain(q, axis_clearance=0.05)][:200]
        q7 = np.zeros(len(q))
        r, a, b = (np.asarray(x) for x in _fk(q, q7, ARM))
        qi, ok = (np.asarray(x) for x in _ik(r, a, b, q7, ARM))
        assert ok.all() and len(q) > 50
        with np.errstate(invalid="ignore"):
            seed = np.array([seed_printed_ik(r[i], a[i], b[i], 0.0) for i in range(len(q))])
            r_seed = np.array([np_fk(s, 0.0)[0] for s in seed])
            wrist = np.array([seed_printed_wrist(x[0], x[1] + x[2], a[i], b[i]) for i, x in enumerate(qi)])
        assert _misses(r_seed, r).all()  # the printed q3 gives |φ| <= π/2
        hybrid = np.concatenate([qi[:, :3], wrist], 1)  # the right arm, the printed wrist
        a_seed = np.array([np_fk(x, 0.0)[1] for x in hybrid])
        assert _misses(a_seed, a).all()  # sign(k) instead of sign(k cos φ)
        np.testing.assert_allclose(np.array([np_fk(x, 0.0)[0] for x in qi]), r, atol=1e-9)
        np.testing.assert_allclose(np.array([np_fk(x, 0.0)[1] for x in qi]), a, atol=1e-9)

        # a_z != 0 in the front region: the printed two-component β equals
        # (1 − a_z²) sin q6 (c × b is sin q6 · a, as c, b ⊥ a), so it has the sign of the
        # full triple product for every non-vertical a: the printed wrist still agrees.
        q = np.stack([rng.uniform(-1, 1, n), rng.uniform(-1.0, 0.5, n), rng.uniform(-1.2, -0.2, n),
                      rng.uniform(-1.3, 1.3, n), rng.uniform(0.2, 1.3, n), rng.uniform(-2.9, 2.9, n)], 1)
        q = q[(np.abs(q[:, 1] + q[:, 2]) < 1.4) & in_domain(q, axis_clearance=0.05)][:400]
        q7 = np.zeros(len(q))
        r, a, b = (np.asarray(x) for x in _fk(q, q7, ARM))
        qi, ok = (np.asarray(x) for x in _ik(r, a, b, q7, ARM))
        band = lambda x: np.minimum(np.abs(x), PI - np.abs(x)) > 1e-3  # noqa: E731
        sel = (a[:, 1] > 0.05) & (np.abs(a[:, 2]) > 0.3) & band(qi[:, 3]) & band(qi[:, 4]) & band(qi[:, 5])
        assert ok.all() and sel.sum() > 50
        wrist = np.array([seed_printed_wrist(x[0], x[1] + x[2], a[i], b[i]) for i, x in enumerate(qi)])
        np.testing.assert_allclose(wrist[sel], qi[sel, 3:], atol=1e-9)


# ---------------------------------------------------------------- jit, vmap, scan, dtypes
def test_jit_vmap_scan_agree_with_eager():
    rng = np.random.default_rng(13)
    q = np.stack([rng.uniform(-1, 1, 8), rng.uniform(-0.5, 1, 8), rng.uniform(-1.5, -0.3, 8),
                  rng.uniform(-1.4, 1.4, 8), rng.uniform(0.2, 2.8, 8), rng.uniform(-2.8, 2.8, 8)], 1)
    q7 = rng.uniform(-1, 1, 8)
    with jax.enable_x64(True):
        r, a, b = (np.asarray(x) for x in _fk(q, q7, ARM))
        eager = np.array([np.asarray(jaxik.ik(r[i], a[i], b[i], q7[i], ARM)[0]) for i in range(3)])
        jitted = np.array([np.asarray(_ik1(r[i], a[i], b[i], q7[i], ARM)[0]) for i in range(3)])
        vm, ok = _ik(r, a, b, q7, ARM)

        def body(c, x):
            qq, okk = jaxik.ik(*x, ARM)
            return c + okk.astype(jnp.int32), qq

        n_ok, scanned = jax.lax.scan(body, jnp.int32(0), (r, a, b, q7))
    np.testing.assert_allclose(jitted, eager, atol=1e-12)
    np.testing.assert_allclose(np.asarray(vm)[:3], eager, atol=1e-12)
    np.testing.assert_allclose(np.asarray(scanned)[:3], eager, atol=1e-12)
    np.testing.assert_allclose(np.asarray(scanned), np.asarray(vm), atol=1e-12)
    assert int(n_ok) == 8 and np.asarray(ok).all()
    np.testing.assert_allclose(wrap(eager - q[:3]), 0, atol=1e-9)


def test_dtype_follows_the_inputs():
    q = np.array([0.2, 0.3, -1.0, 0.4, 0.5, 0.6])
    r32, a32, b32 = _fk1(q.astype(np.float32), np.float32(0.1), ARM)
    assert r32.dtype == a32.dtype == b32.dtype == jnp.float32
    assert _fk1(q.astype(np.float32), 0.1, ARM)[0].dtype == jnp.float32  # a Python float does not promote
    qi, ok = _ik(*(np.asarray(x)[None] for x in (r32, a32, b32)), np.array([0.1], np.float32), ARM)
    assert qi.dtype == np.float32 and ok.dtype == np.bool_
    with jax.enable_x64(True):
        r, a, b = _fk1(q, 0.1, ARM)
        assert r.dtype == a.dtype == b.dtype == jnp.float64
        qi, ok = _ik(*(np.asarray(x)[None] for x in (r, a, b)), np.array([0.1]), ARM)
        assert qi.dtype == np.float64 and ok.dtype == np.bool_
        np.testing.assert_allclose(qi[0], q, atol=1e-12)
        # float32 poses stay float32 under x64.
        q32, _ = _ik(*(np.asarray(x, np.float32)[None] for x in (r, a, b)), np.array([0.1], np.float32), ARM)
        assert q32.dtype == np.float32
        np.testing.assert_allclose(q32[0], q, atol=1e-4)


def test_fk_parts_are_fk():
    """``fk_parts`` (the metrics' component-wise FK) gives fk's numbers, f32 and f64."""
    rng = np.random.default_rng(1)
    q = rng.uniform(-4, 4, (256, 6))
    q7 = rng.uniform(-3, 3, 256)
    parts = jax.jit(jax.vmap(lambda q, x: tuple(jnp.stack(v) for v in fk_parts(q, x, ARM))))
    for dtype, tol in ((np.float32, 2e-6), (np.float64, 1e-14)):
        with jax.enable_x64(dtype == np.float64):
            want = [np.asarray(x) for x in _fk(q.astype(dtype), q7.astype(dtype), ARM)]
            got = [np.asarray(x) for x in parts(q.astype(dtype), q7.astype(dtype))]
        for w, g in zip(want, got):
            assert g.dtype == dtype
            np.testing.assert_allclose(g, w, rtol=0, atol=tol)
