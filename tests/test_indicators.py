"""The six indicators and their combination (docs/method.md, "The six indicators").

Values at hand-computed poses (the arithmetic is written out next to each number), the
J2 reading of the seed's misprinted parenthesis, the ranges the text promises, and
``combine`` with disabled indicators and unreachable poses.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik

PI = np.pi
ARM = jaxik.ArmParams()
_ind = jax.jit(jaxik.indicators)
_ind_v = jax.jit(jax.vmap(jaxik.indicators, in_axes=(0, 0, 0, 0, None)))
_combine = jax.jit(jaxik.combine_indicators)


def J(q, r, a, q7, arm=ARM):
    with jax.enable_x64(True):
        return np.asarray(_ind(np.asarray(q, float), np.asarray(r, float), np.asarray(a, float), float(q7), arm))


def test_names():
    assert jaxik.INDICATOR_NAMES == ("J1", "J2", "J3", "J4", "J5", "J6")


def test_rest_pose():
    """q = 0, q7 = 0: the arm horizontal along +y, r = (0, L2+L3+L4, L1), a = [0 1 0].

    J1 = max(0/q_max, 0/q7_max) = 0; J2 = (2 − 1 − 1.5/1.5)/2 = 0 (fully stretched,
    horizontal: as far from the first singular position as can be); J3 = (π/2 + 0 − 0)/π
    = 1/2; J4 = 1 − 0 = 1 (q5 = 0 is the third singular position); J5 = 1 − 0 = 1;
    J6 = 1 − 0 = 1 (q3 = 0, the reach boundary)."""
    r, a, _ = jaxik.fk(np.zeros(6), 0.0, ARM)
    np.testing.assert_allclose(J(np.zeros(6), r, a, 0.0), [0, 0, 0.5, 1, 1, 1], atol=1e-7)


def test_general_pose_by_hand():
    """q = (0.3, −0.2, −1.0, 0.5, 0.7, −0.4), q7 = 1.5, r = (1.8, 0.4, 1.0), a = (0.6, 0, 0.8).

    (r and a need not be FK(q) here: each indicator is a formula of its arguments.)
    J1 = max(1.0/(π/2), 1.5/3) = 2/π;
    J2: r in the base frame is (0.3, 0.4, 1.0), √(0.3² + 0.4²) = 0.5, √(0.6² + 0²) = 0.6,
        J2 = (2 − 0.6 − 0.5/1.5)/2 = 8/15;
    J3 = (π/2 + 0.2 − 1.0)/π = 1/2 − 0.8/π;  J4 = 1 − 2·0.7/π;  J5 = 1 − (1.0 + 0.7)/π;
    J6 = 1 − 2·1.0/π."""
    q = [0.3, -0.2, -1.0, 0.5, 0.7, -0.4]
    want = [2 / PI, 8 / 15, 0.5 - 0.8 / PI, 1 - 1.4 / PI, 1 - 1.7 / PI, 1 - 2 / PI]
    np.testing.assert_allclose(J(q, [1.8, 0.4, 1.0], [0.6, 0.0, 0.8], 1.5), want, rtol=0, atol=1e-12)


def test_J1_joint_limits_and_q7():
    """J1 = max_i |q_i|/q_i,max over i = 1..7, each joint against its own limit."""
    arm = jaxik.ArmParams(q_max=np.array([1.0, 2.0, 3.0, 0.5, 1.0, 1.0]), q7_max=2.0)
    r, a = [0, 1.0, 0.4], [0, 1.0, 0]
    # |q4|/0.5 = 0.8 beats |q3|/3 = 0.5 and |q7|/2 = 0.25.
    assert J([0.1, 0.2, -1.5, -0.4, 0.3, 0.2], r, a, 0.5, arm)[0] == pytest.approx(0.8, abs=1e-12)
    # Now q7 dominates: 1.9/2 = 0.95; the sign of q7 does not matter.
    assert J([0.1, 0.2, -1.5, -0.4, 0.3, 0.2], r, a, -1.9, arm)[0] == pytest.approx(0.95, abs=1e-12)
    # At a limit J1 = 1, beyond it J1 > 1 (a violation is visible, not clipped).
    assert J([0.0, 0.0, 0.0, 0.5, 0.0, 0.0], r, a, 0.0, arm)[0] == pytest.approx(1.0, abs=1e-12)
    assert J([0.0, 0.0, 0.0, 0.0, 0.0, 1.2], r, a, 0.0, arm)[0] == pytest.approx(1.2, abs=1e-12)


def test_J2_reading_of_the_misprinted_parenthesis():
    """docs/method.md's reading (2 − |a_xy| − |r_xy|/(L2+L3+L4))/2 spans exactly [0, 1]:
    1 with the tool on the vertical through the base and a vertical (the first singular
    position), 0 fully stretched horizontally with a horizontal; base frame, so it moves
    with q7."""
    q = np.zeros(6)
    assert J(q, [0.7, 0.0, 1.2], [0, 0, 1.0], 0.7)[1] == pytest.approx(1.0, abs=1e-12)
    assert J(q, [0.7, 0.0, 1.2], [0, 0, -1.0], 0.7)[1] == pytest.approx(1.0, abs=1e-12)
    assert J(q, [0.7, 1.5, 0.4], [0, 1.0, 0], 0.7)[1] == pytest.approx(0.0, abs=1e-12)
    # Half-way cases: a vertical with r at full horizontal reach, and a horizontal with r on
    # the axis, both (2 − 1 − 0)/2 = (2 − 0 − 1)/2 = 1/2.
    assert J(q, [0.7, 1.5, 0.4], [0, 0, 1.0], 0.7)[1] == pytest.approx(0.5, abs=1e-12)
    assert J(q, [0.7, 0.0, 1.2], [1.0, 0, 0], 0.7)[1] == pytest.approx(0.5, abs=1e-12)
    # Shifting r_x and q7 together leaves J2 alone; shifting q7 alone changes it.
    j_a = J(q, [0.3, 0.4, 1.0], [0.6, 0, 0.8], 0.0)[1]
    j_b = J(q, [2.3, 0.4, 1.0], [0.6, 0, 0.8], 2.0)[1]
    j_c = J(q, [0.3, 0.4, 1.0], [0.6, 0, 0.8], 2.0)[1]
    assert j_a == pytest.approx(j_b, abs=1e-12) == pytest.approx(8 / 15, abs=1e-12)
    # |r_xy| = √(1.7² + 0.4²): (2 − 0.6 − √3.05/1.5)/2
    assert j_c == pytest.approx((1.4 - np.sqrt(3.05) / 1.5) / 2, abs=1e-12)


def test_J3_to_J6_at_the_singular_positions():
    r, a = [0, 1.0, 0.4], [0, 1.0, 0]
    # Second singular position (q2 = π/2, q3 = 0: L1, L2, L3 on one line): J3 = 1.
    assert J([0, PI / 2, 0, 0.3, 0.4, 0], r, a, 0)[2] == pytest.approx(1.0, abs=1e-12)
    # Elbow folded by π/2 with the upper arm horizontal: J3 = 0, J6 = 0.
    j = J([0, 0, -PI / 2, 0, PI / 2, 0], r, a, 0)
    assert j[2] == pytest.approx(0.0, abs=1e-12) and j[5] == pytest.approx(0.0, abs=1e-12)
    # q5 = ±π/2: J4 = 0; J5 = 1 − (π/2 + π/2)/π = 0.
    assert j[3] == pytest.approx(0.0, abs=1e-12) and j[4] == pytest.approx(0.0, abs=1e-12)
    # Signs do not matter: |q| everywhere.
    np.testing.assert_allclose(J([0.2, -0.3, -0.8, 0.1, -0.6, 0.2], r, a, 0.1),
                               J([-0.2, 0.3, 0.8, -0.1, 0.6, -0.2], r, a, -0.1), atol=1e-15)


def test_indicators_lie_in_unit_interval_within_the_limits():
    """The text: values in [0, 1]. That holds for every reachable program with all joints
    within their limits (|q_i| <= π/2, |q7| <= q7_max), the domain J is meant for."""
    rng = np.random.default_rng(0)
    n = 4000
    q = rng.uniform(-PI / 2, PI / 2, (n, 6))
    q7 = rng.uniform(-3, 3, n)
    with jax.enable_x64(True):
        r, a, _ = jax.jit(jax.vmap(jaxik.fk, in_axes=(0, 0, None)))(q, q7, ARM)
        j = np.asarray(_ind_v(q, r, a, q7, ARM))
    assert (j >= -1e-12).all() and (j <= 1 + 1e-12).all()
    # ... and each of them spans most of it over that box (J1, a max of seven ratios,
    # cannot get near 0 for random joints).
    assert (j.max(0) - j.min(0) > 0.7).all(), j.max(0) - j.min(0)


def test_nan_program_and_dtypes():
    q32 = np.array([0.3, -0.2, -1.0, 0.5, 0.7, -0.4], np.float32)
    r32, a32 = np.array([1.8, 0.4, 1.0], np.float32), np.array([0.6, 0, 0.8], np.float32)
    j32 = _ind(q32, r32, a32, np.float32(1.5), ARM)
    assert j32.dtype == jnp.float32
    np.testing.assert_allclose(j32, J(q32.astype(float), r32, a32, 1.5), atol=1e-6)
    with jax.enable_x64(True):
        assert _ind(q32.astype(float), r32.astype(float), a32.astype(float), 1.5, ARM).dtype == jnp.float64
    # An unreachable pose has q = NaN: the indicators that read q are NaN; J2 reads only the
    # pose and stays a number. combine() then counts the pose as +inf (below).
    jn = np.asarray(_ind(np.full(6, np.nan, np.float32), r32, a32, np.float32(0.0), ARM))
    assert np.isnan(jn[[0, 2, 3, 4, 5]]).all() and np.isfinite(jn[1])


# ---------------------------------------------------------------- combine
JV = np.array([0.1, 0.95, 0.3, 0.2, 0.5, 0.4])


@pytest.mark.parametrize("enabled,want", [
    ([1, 1, 1, 1, 1, 1], 0.95),     # all six (the default): the max
    ([1, 0, 1, 1, 1, 1], 0.5),      # J2 off: the next largest, J5
    ([1, 0, 0, 0, 0, 0], 0.1),      # J1 only
    ([0, 0, 1, 0, 0, 1], 0.4),      # J3 and J6
])
def test_combine_max_over_enabled(enabled, want):
    got = _combine(JV, np.array(enabled, bool), np.asarray(True))
    assert float(got) == pytest.approx(want, abs=1e-7)


def test_combine_unreachable_and_none_enabled():
    on = np.ones(6, bool)
    assert float(_combine(JV, on, np.asarray(False))) == np.inf
    # Unreachable wins over NaN indicators (there is no program at all).
    assert float(_combine(np.full(6, np.nan), on, np.asarray(False))) == np.inf
    assert float(_combine(JV, np.zeros(6, bool), np.asarray(False))) == np.inf
    # No indicator enabled: J = −inf, so J <= J_th always and the relay hovers.
    assert float(_combine(JV, np.zeros(6, bool), np.asarray(True))) == -np.inf
    # A disabled indicator is ignored even when it is NaN or huge.
    j = JV.copy()
    j[1] = np.nan
    assert float(_combine(j, np.array([1, 0, 1, 1, 1, 1], bool), np.asarray(True))) == pytest.approx(0.5, abs=1e-7)
    j[1] = 7.0
    assert float(_combine(j, np.array([1, 0, 1, 1, 1, 1], bool), np.asarray(True))) == pytest.approx(0.5, abs=1e-7)


def test_combine_vmaps_over_settings():
    enabled = np.array([[1, 1, 1, 1, 1, 1], [1, 0, 1, 1, 1, 1], [0, 0, 0, 0, 0, 0]], bool)
    ok = np.array([True, True, False])
    got = jax.vmap(jaxik.combine_indicators, in_axes=(None, 0, 0))(JV, enabled, ok)
    np.testing.assert_allclose(got, [0.95, 0.5, np.inf], atol=1e-7)


def test_the_relay_side_probe_is_the_probes_J():
    """``probe_total`` (the relay's J± probes: joints and indicators as separate scalars,
    one kernel) gives ``probe``'s J: on reachable poses (FK of random configurations, the
    indicators with random subsets enabled) to float rounding, +inf on the same
    unreachable ones (targets out of reach)."""
    from jaxik.core._program import probe, probe_total

    rng = np.random.default_rng(3)
    n = 512
    q = rng.uniform(-2.5, 2.5, (n, 6))
    q7 = rng.uniform(-1, 1, n)
    r, a, b = (np.array(x) for x in jax.vmap(jaxik.fk, in_axes=(0, 0, None))(q, q7, ARM))
    r[::7] += 5  # some far out of reach
    gens = jaxik.GeneratorParams(indicators=rng.uniform(size=(n, 6)) < 0.7)
    gens = jax.tree.map(lambda x: x if np.shape(x)[:1] == (n,) else np.broadcast_to(x, (n,) + np.shape(x)), gens)
    both = jax.jit(jax.vmap(lambda r, a, b, x, g: (probe(jaxik.Pose(r, a, b), x, ARM, g)[3],
                                                   probe_total(jaxik.Pose(r, a, b), x, ARM, g))))
    for dtype, tol in ((np.float32, 2e-6), (np.float64, 1e-13)):
        with jax.enable_x64(dtype == np.float64):
            want, got = (np.asarray(x) for x in both(*(v.astype(dtype) for v in (r, a, b, q7)), gens))
        assert got.dtype == dtype and np.isinf(want[::7]).all()
        assert np.array_equal(np.isinf(got), np.isinf(want)) and np.isinf(want).sum() < n / 3
        fin = np.isfinite(want)
        np.testing.assert_allclose(got[fin], want[fin], rtol=0, atol=tol)
