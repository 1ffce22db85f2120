"""The seed's scenario (docs/method.md, "What the seed reports") on ``jaxik.paper_path``.

The numbers are what this path produces with the seed's arm at dt = 0.01 s (measured in
float32 and float64; docs/paper_path.md lists them and compares them with the seed).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import jax
import numpy as np
import pytest

import jaxik
from jaxik.paths._paper import EXCURSION_ANGLE, SPEED, Y0

DT = 0.01
HALF_PI = math.pi / 2
POINT = {p.name: p for p in jaxik.PAPER_EVENTS}


def _numpy(tree):
    return jax.tree.map(lambda x: np.asarray(x), tree)


@pytest.fixture(scope="module", params=["float32", "float64"])
def runs(request):
    """paper_path and its fixed-base and generator runs, as NumPy, in one precision."""
    with jax.enable_x64(request.param == "float64"):
        traj = jaxik.paper_path(DT)
        fixed = jaxik.simulate(traj, gen=jaxik.GeneratorParams(enabled=False))
        gen = jaxik.simulate(traj)
        return SimpleNamespace(
            dtype=request.param, traj=_numpy(traj), fixed=_numpy(fixed), gen=_numpy(gen)
        )


def _window(t, tp, half):
    return np.nonzero(np.abs(t - tp) <= half + 1e-6)[0]


def _jump_step(run, tp, joint=3):
    """Index k of the largest |q[k] − q[k−1]| of ``joint`` with t[k] within 0.1 s of ``tp``."""
    t, q = run.t, run.q
    w = _window(t, tp, 0.1)
    w = w[w > 0]
    return w[np.argmax(np.abs(q[w, joint] - q[w - 1, joint]))]


def _at(t, tp):
    return int(np.searchsorted(t, tp - 1e-6))


# ---------------------------------------------------------------- the trajectory
def test_trajectory_is_valid(runs):
    tr = runs.traj
    T = tr.t.shape[0]
    assert tr.t.dtype == np.dtype(runs.dtype) and tr.r.dtype == np.dtype(runs.dtype)
    assert tr.r.shape == tr.a.shape == tr.b.shape == (T, 3) and tr.s.shape == (T,)
    np.testing.assert_allclose(np.diff(tr.t), DT, atol=1e-5)
    total = POINT["12"].s
    assert tr.t[-1] * SPEED >= total and tr.t[-2] * SPEED < total  # ends on the end point
    np.testing.assert_allclose(tr.s[-1], total, rtol=1e-6)
    np.testing.assert_allclose(tr.s[:-1], SPEED * tr.t[:-1], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(tr.r[:, 1], Y0, atol=1e-6)  # the vertical plane y = 1 m
    np.testing.assert_allclose(np.linalg.norm(tr.a, axis=1), 1, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(tr.b, axis=1), 1, atol=1e-6)
    np.testing.assert_allclose(np.sum(tr.a * tr.b, axis=1), 0, atol=1e-6)
    # Constant tool speed along the path: chords of 3 mm on the tightest (1 cm) arc are
    # 0.4 % shorter than the arc.
    speed = np.linalg.norm(np.diff(tr.r[:-1], axis=0), axis=1) / DT
    assert np.all(np.abs(speed - SPEED) < 0.005 * SPEED)


def test_orientation_turns_only_between_points_9_and_10(runs):
    tr = runs.traj
    s9, s10 = POINT["9"].s, POINT["10"].s
    out = (tr.s < s9 - 1e-6) | (tr.s > s10 + 1e-6)
    np.testing.assert_allclose(tr.a[out], np.broadcast_to([0, 1, 0], tr.a[out].shape), atol=1e-6)
    np.testing.assert_allclose(tr.b[out], np.broadcast_to([0, 0, 1], tr.b[out].shape), atol=1e-6)
    # A pitch about x and back: a stays in the y-z plane, peak 0.4 rad half-way.
    inside = ~out
    assert inside.sum() > 100
    np.testing.assert_allclose(tr.a[inside, 0], 0, atol=1e-6)
    pitch = np.arctan2(tr.a[inside, 2], tr.a[inside, 1])
    np.testing.assert_allclose(pitch.max(), EXCURSION_ANGLE, atol=1e-4)
    mid = tr.s[inside][np.argmax(pitch)]
    assert abs(mid - (s9 + s10) / 2) < 0.004


def test_named_points_are_where_they_say():
    names = [p.name for p in jaxik.PAPER_EVENTS]
    assert names == ["1", "2", "3", "4", "5", "6", "7", "6'", "8", "9", "4'", "10", "11", "12"]
    s = np.array([p.s for p in jaxik.PAPER_EVENTS])
    assert np.all(np.diff(s) > 0) and s[0] == 0
    np.testing.assert_allclose([p.t for p in jaxik.PAPER_EVENTS], s / SPEED)
    arm = jaxik.ArmParams()
    names = ("2", "3", "4", "8", "4'", "5", "9", "11")
    with jax.enable_x64(True):
        spec = jaxik.paper_path_spec()
        assert isinstance(spec.geometry, jaxik.PlanarPath)
        np.testing.assert_allclose(float(spec.total_length), POINT["12"].s, rtol=1e-12)

        @jax.jit
        @jax.vmap
        def solve(s):
            p = jaxik.evaluate(spec, s)
            return (p.r,) + jaxik.ik(p.r, p.a, p.b, 0.0, arm)

        at = np.array([POINT[n].s for n in names] + [POINT["11"].s + 0.003])
        r, q, ok = (np.asarray(v) for v in solve(at))
    row = dict(zip(names, range(len(names))))
    for name in ("2", "3", "4", "8", "4'"):  # the crossings of x = 0 (sign of α)
        assert abs(r[row[name], 0]) < 1e-9, name
    assert ok[:-1].all()
    assert abs(q[row["4"], 4]) < 1e-6  # point 4 is the third singular position: q5 = 0
    for name in ("5", "9"):  # |q3| = π/2 where W is sqrt(L2² + L3²) from the shoulder
        assert abs(abs(q[row[name], 2]) - HALF_PI) < 1e-6, name
    assert abs(q[row["11"], 2]) < 1e-5  # the fixed base's reach boundary: q3 = 0 ...
    assert not ok[-1]  # ... and one sample further is out of reach


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan"), float("inf")])
def test_bad_dt(dt):
    with pytest.raises(ValueError, match="dt"):
        jaxik.paper_path(dt)


# ---------------------------------------------------------------- fixed base (fig. 6)
def test_fixed_base_jump_at_point_2(runs):
    """q4 from −1.25 to +1.25 (q6 the opposite) while q5 passes ~0, at the tip of the V."""
    r, tp = runs.fixed, POINT["2"].t
    k = _jump_step(r, tp)
    assert 0 <= r.t[k] - tp <= DT + 1e-6
    assert r.q[k, 3] - r.q[k - 1, 3] > 2.9  # one step of ~3 rad: the wrist reverses
    before, after = _at(r.t, tp - 0.15), _at(r.t, tp + 0.15)
    np.testing.assert_allclose([r.q[before, 3], r.q[after, 3]], [-1.256, 1.256], atol=0.01)
    np.testing.assert_allclose([r.q[before, 5], r.q[after, 5]], [1.257, -1.257], atol=0.01)
    assert r.q[k - 1, 4] > 0 > r.q[k, 4] and np.all(np.abs(r.q[k - 1:k + 1, 4]) < 0.025)
    w = _window(r.t, tp, 0.15)
    assert np.abs(r.q[w, 4]).min() < 0.025  # q5 through ~0: third singular position


@pytest.mark.parametrize("name, q5", [("3", 0.2374), ("8", 0.9781), ("4'", 0.5493)])
def test_fixed_base_flips_through_half_pi(runs, name, q5):
    """q4 and q6 reach ±π/2 and flip sign together with q5 where x* crosses 0 away from P."""
    r, tp = runs.fixed, POINT[name].t
    k = _jump_step(r, tp)
    assert 0 <= r.t[k] - tp <= DT + 1e-6
    q4, q6, q5s = r.q[k - 1:k + 1, 3], r.q[k - 1:k + 1, 5], r.q[k - 1:k + 1, 4]
    assert np.all(np.abs(q4) > 1.55) and np.all(np.abs(q6) > 1.55)
    assert q4[0] * q4[1] < 0 and q6[0] * q6[1] < 0 and q4[0] * q6[0] < 0
    assert q5s[0] * q5s[1] < 0
    np.testing.assert_allclose(np.abs(q5s), q5, atol=0.003)
    assert abs(q4[1] - q4[0]) > 3.1


def test_fixed_base_passes_point_4_without_reversal(runs):
    """Through P horizontally: q5 passes 0 with q4 = q6 = 0, no joint jumps."""
    r, tp = runs.fixed, POINT["4"].t
    w = _window(r.t, tp, 0.1)
    # float32 resolves q5 = arccos(·) near 0 only to ~3e-4 rad, which leaves q4 a few
    # hundredths of noise at the two samples 1.5 mm either side of P.
    tol = 0.08 if runs.dtype == "float32" else 0.01
    assert np.abs(r.q[w, 3]).max() < tol and np.abs(r.q[w, 5]).max() < tol
    assert np.abs(np.diff(r.q[w], axis=0)).max() < 0.1  # below the 10 rad/s jump speed
    q5 = r.q[w, 4]
    assert q5[0] > 0 > q5[-1] and np.abs(q5).min() < 0.002


def test_fixed_base_q3_beyond_its_limit_from_5_to_9(runs):
    r = runs.fixed
    over = np.nonzero((np.abs(r.q[:, 2]) > HALF_PI) & r.emitted)[0]
    assert np.all(np.diff(over) == 1)  # one interval
    assert abs(r.t[over[0]] - POINT["5"].t) <= DT and abs(r.t[over[-1]] - POINT["9"].t) <= DT
    np.testing.assert_allclose(np.nanmax(np.abs(r.q[:, 2])), 1.7425, atol=0.002)
    assert int(r.metrics.limit_steps[2]) == len(over)


def test_fixed_base_stops_at_the_reach_boundary(runs):
    r, m = runs.fixed, runs.fixed.metrics
    assert not bool(m.completed)
    assert jaxik.STOP_REASONS[int(m.stop_reason)] == "unreachable"
    t11 = POINT["11"].t
    assert 0 < float(m.stop_time) - t11 <= DT + 1e-5  # the first sample past point 11
    np.testing.assert_allclose(float(m.progress), POINT["11"].s / POINT["12"].s, atol=0.002)
    last = np.nonzero(r.emitted)[0][-1]
    assert abs(r.q[last, 2]) < 0.05  # q3 → 0: full stretch
    assert r.stopped[last + 1] and not r.stopped[last]


def test_fixed_base_metrics(runs):
    m = runs.fixed.metrics
    # q4, q6: 3 steps at the V tip + one at each of the three flips; q5 only at the flips.
    np.testing.assert_array_equal(m.jumps, [0, 0, 0, 6, 3, 6])
    np.testing.assert_array_equal(m.limit_steps[[0, 1, 3, 4, 5, 6]], 0)


# ---------------------------------------------------------------- generator (fig. 8)
def test_generator_completes_cleanly(runs):
    m = runs.gen.metrics
    assert bool(m.completed) and bool(m.clean)
    assert float(m.progress) == 1.0
    np.testing.assert_array_equal(m.jumps, 0)
    np.testing.assert_array_equal(m.limit_steps, 0)
    assert np.all(m.max_limit_ratio < 0.97)
    np.testing.assert_allclose(float(m.max_abs_q7), 1.185, atol=0.01)
    assert np.abs(runs.gen.q7).max() < jaxik.ArmParams().q7_max
    np.testing.assert_allclose(float(m.base_travel), 1.635, atol=0.02)
    # No jump, but fast wrists instead (the seed: "q̇4, q̇6 grow"), well under 10 rad/s.
    np.testing.assert_allclose(m.max_qdot[[3, 5]], [4.35, 4.36], atol=0.05)


def test_generator_moves_the_base_only_above_threshold(runs):
    g = runs.gen
    moving = g.direction != 0
    assert 500 < moving.sum() < 600
    assert np.all(g.J_total[moving] > 0.9)
    assert not np.any(g.J_total[~moving] > 0.9)  # and never a dead end
    dq7 = np.diff(g.q7)
    np.testing.assert_allclose(np.abs(dq7[moving[:-1]]), 0.3 * DT, atol=1e-6)
    np.testing.assert_array_equal(dq7[~moving[:-1]], 0)


def test_generator_reacts_to_q5_near_0_at_point_2(runs):
    """As in the seed: at point 2 the fourth indicator exceeds J_th and the base moves."""
    g = runs.gen
    w = _window(g.t, POINT["2"].t - 0.1, 0.2)  # 1.31 .. 1.71 s
    assert np.all(g.direction[w] == -1)
    assert np.all(np.argmax(g.J[w], axis=1) == 3)
    # ... and q5 keeps its sign, so q4 and q6 never flip.
    q5 = g.q[:, 4]
    assert np.all(q5 > 0.1)
