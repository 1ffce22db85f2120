"""Success levels (docs/method.md, "Success levels"): smooth and drivable at their thresholds.

Hand-built histories are folded through the metrics' own init/update/finalize: a valid
pose held still, one joint or the base moved at a chosen speed, reversals placed at chosen
steps. The path (0.3 m at 0.3 m/s) ends at t = 1.0 s of a 2 s run, so its path time is 1 s
and a count of n reversals is a rate of n per second.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik.engine import _metrics as metrics
from jaxik.methods._relay import STOP_DEAD_END, GeneratorOutput

T = 201
DT = 0.01
# Measured (float64; float32 gives the same counts) on jaxik.paper_path, 27.35 s.
REVERSALS_Q7DOT_06 = [215, 219, 262, 302, 211, 302]
SWITCHES_Q7DOT_06 = 358
Q0 = np.array([0.1, 0.2, -0.8, 0.3, 0.5, 0.2])  # a reachable pose inside every limit


@jax.jit
def _fold(q, q7, direction, stop_at, offset, drive, metric):
    """Metrics of emitting program ``(q, q7)`` at every step (``stop_at``: a dead end there)."""
    arm = jaxik.ArmParams()
    t = jnp.arange(T) * DT
    s = jnp.minimum(0.3 * t, 0.3)
    r_des, a_des, _ = jax.vmap(lambda qq, qq7: jaxik.fk(qq, qq7, arm))(q, q7)
    r_des = r_des + offset

    def body(state, xs):
        qk, q7k, dk, rk, ak, sk, tk, k = xs
        live = k <= stop_at
        out = GeneratorOutput(
            q=qk, q7=q7k, reachable=jnp.asarray(True), J=jnp.zeros(6, qk.dtype), J_total=jnp.zeros((), qk.dtype),
            J_plus=jnp.zeros((), qk.dtype), J_minus=jnp.zeros((), qk.dtype), direction=dk, emitted=live,
            stop_reason=jnp.where(k == stop_at, STOP_DEAD_END, 0).astype(jnp.int32), stopped=k >= stop_at,
        )
        state, _ = metrics.update(state, out, rk, ak, sk, k, tk, 0.9, arm, drive, metric, DT)
        return state, None

    xs = (q, q7, direction, r_des, a_des, s, t, jnp.arange(T, dtype=jnp.int32))
    state, _ = jax.lax.scan(body, metrics.init(q.dtype), xs)
    return metrics.finalize(state, s[-1], t[-1], DT, drive, metric)


def run(q=None, q7=None, direction=None, stop_at=10**6, offset=0.0, drive=None, metric=None):
    q = np.tile(Q0, (T, 1)) if q is None else q
    q7 = np.zeros(T) if q7 is None else q7
    direction = np.zeros(T, np.int32) if direction is None else direction
    with jax.enable_x64(True):
        m = _fold(jnp.asarray(q), jnp.asarray(q7), jnp.asarray(direction, jnp.int32), jnp.asarray(stop_at, jnp.int32),
                  jnp.asarray([offset, 0.0, 0.0]), drive or jaxik.DriveParams(), metric or jaxik.MetricParams())
        return jax.tree.map(np.asarray, m)


def wave(turns, joint=3, speed=0.5):
    """Q0 with ``joint`` moving at ``speed`` rad/s, reversing direction at the steps ``turns``."""
    sign = np.ones(T - 1)
    for k in turns:
        sign[k:] *= -1
    q = np.tile(Q0, (T, 1))
    q[1:, joint] += np.cumsum(sign) * speed * DT
    return q


def ramp(joint, speed, steps=(20, 40)):
    q = np.tile(Q0, (T, 1))
    a, b = steps
    q[:, joint] += np.clip(np.arange(T) - a, 0, b - a) * speed * DT
    return q


def test_held_pose_is_every_level():
    m = run()
    assert metrics.LEVELS == ("completed", "clean", "smooth", "drivable")
    assert all(bool(getattr(m, level)) for level in metrics.LEVELS)
    assert m.path_time == pytest.approx(1.0, abs=1e-12)
    assert m.reversals.sum() == 0 and m.contour_max == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("turns, threshold, smooth", [
    ((50, 100), 2.0, True),          # 2 reversals in a 1 s path: 2/s, at the bound
    ((50, 100), 1.99, False),        # the same run just under a bound of 1.99/s
    ((40, 80, 120), 2.0, False),     # 3/s: over the bound
    ((40, 80, 160), 3.0, True),      # a reversal after the path ends counts; the hold adds no seconds
])
def test_smooth_at_its_threshold(turns, threshold, smooth):
    m = run(q=wave(turns), metric=jaxik.MetricParams(max_reversal_rate=threshold))
    assert m.clean
    assert m.reversals.tolist() == [0, 0, 0, len(turns), 0, 0]
    np.testing.assert_allclose(m.reversal_rate, [0, 0, 0, len(turns), 0, 0], atol=1e-12)
    assert bool(m.smooth) is smooth and bool(m.drivable) is smooth


def test_rates_of_a_stopped_run_use_the_time_it_ran():
    # A dead end at t = 0.5 s, one reversal before it: 2 per second of the half second run.
    m = run(q=wave((25,)), stop_at=50)
    assert not m.completed and not m.smooth
    assert m.reversals[3] == 1 and m.reversal_rate[3] == pytest.approx(2.0, abs=1e-12)
    assert m.path_time == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("speed, drivable", [(1.49, True), (1.51, False)])
def test_drivable_joint_speed(speed, drivable):
    m = run(q=ramp(0, speed))  # omega_max = 1.5 rad/s
    assert m.smooth and m.max_qdot[0] == pytest.approx(speed, rel=1e-9)
    assert bool(m.drivable) is drivable


@pytest.mark.parametrize("speed, drivable", [(0.49, True), (0.51, False)])
def test_drivable_base_speed_and_switches(speed, drivable):
    q7 = np.clip(np.arange(T) - 20, 0, 20) * speed * DT  # moves from step 20 to 40
    direction = ((np.arange(T) >= 20) & (np.arange(T) < 40)).astype(np.int32)
    q = np.tile(Q0, (T, 1))
    m = run(q=q, q7=q7, direction=direction)  # v7_max = 0.5 m/s
    assert m.smooth and m.max_q7dot == pytest.approx(speed, rel=1e-9)
    assert bool(m.drivable) is drivable
    assert m.base_switches == 2 and m.base_switch_rate == pytest.approx(2.0, abs=1e-12)


@pytest.mark.parametrize("offset, drivable", [(0.0049, True), (0.0051, False)])
def test_drivable_contour_tolerance(offset, drivable):
    m = run(offset=offset)  # contour_tol = 5 mm
    assert m.smooth and m.contour_max == pytest.approx(offset, abs=1e-12)
    assert bool(m.drivable) is drivable


def test_relay_chatter_on_the_seed_scenario_is_not_smooth():
    """The seed's scenario with the relay at q̇7 = 0.6 m/s: clean (no jump, no limit), but
    the base switches on and off hundreds of times and every joint reverses at several
    per second: not smooth, and not drivable (q̇7 over v7_max = 0.5 m/s)."""
    with jax.enable_x64(True):
        traj = jaxik.paper_path(dt=0.01, dtype=np.float64)
        m = jax.tree.map(np.asarray, jaxik.simulate(traj, gen=jaxik.GeneratorParams(q7_dot=0.6)).metrics)
    assert m.completed and m.clean and not m.smooth and not m.drivable
    assert m.reversals.tolist() == REVERSALS_Q7DOT_06
    assert m.base_switches == SWITCHES_Q7DOT_06
    assert (m.reversal_rate > 2.0).all()
    np.testing.assert_allclose(m.reversal_rate, m.reversals / m.path_time, rtol=1e-12)
