"""The feasibility oracle against brute force, the relay, a replay of its plan and reach."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik.methods import _oracle
from jaxik.batch._replay import plan_run
from jaxik.methods._relay import probe
from jaxik.core._params import ArmParams, DriveParams, GeneratorParams, MetricParams, Settings
from jaxik.engine._metrics import DRIVE_SLACK

A0, B0 = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])


def _traj(r, dt, a=None, b=None):
    T = len(r)
    a = np.tile(A0, (T, 1)) if a is None else a
    b = np.tile(B0, (T, 1)) if b is None else b
    return jaxik.Trajectory(t=np.arange(T) * dt, r=np.asarray(r), a=a, b=b)


def _short_case(rng, T):
    """A short path near the third singular position (x* − q7 changes sign, φ ≈ 0)."""
    x0, z0 = rng.uniform(-0.06, 0.06), rng.uniform(0.35, 0.6)
    v = rng.uniform(-1, 1, 3) * np.array([0.015, 0.005, 0.015])
    return np.array([x0, rng.uniform(1.0, 1.2), z0]) + np.arange(T)[:, None] * v


@jax.jit
def _probe_table(traj, settings, q7):
    one = lambda r, a, b: jax.vmap(lambda x: probe(jaxik.Pose(r, a, b), x, settings.arm, settings.gen))(q7)  # noqa: E731
    return jax.vmap(one)(traj.r, traj.a, traj.b)


def _brute(traj, settings, m):
    """Enumerate every move sequence on the grid (moves of up to m cells per step)."""
    dt = float(traj.t[1] - traj.t[0])
    h = settings.gen.q7_dot * dt / m
    T = traj.t.shape[0]
    N = int(np.ceil(settings.arm.q7_max / h)) - 1
    js = np.arange(-N, N + 1)
    q7 = js * h
    q, ok, _, Jt = (np.asarray(x) for x in _probe_table(traj, settings, q7))  # (T, cells, ...)
    clean = ok & np.all(np.abs(q) / np.asarray(settings.arm.q_max) < 1, -1) & (np.abs(q7) / settings.arm.q7_max < 1)
    moves = np.array(list(itertools.product(range(-m, m + 1), repeat=T - 1))).reshape(-1, T - 1)
    offset = np.concatenate([np.zeros((len(moves), 1), int), np.cumsum(moves, -1)], -1)  # (S, T)
    off = np.abs(offset) > N  # off the grid (beyond the q7 limit): dirty
    cell = np.clip(offset, -N, N) + N
    k = np.arange(T)[None]
    good = clean[k, cell] & ~off
    qs = q[k, cell]  # (S, T, 6)
    jump = np.any(np.abs(np.diff(qs, axis=1)) / dt > settings.metric.jump_speed, -1)
    good[:, 1:] &= ~jump
    n_ok = np.where(good.all(-1), T, np.argmin(good, -1))
    peak = np.where(n_ok == T, np.max(Jt[k, cell], -1), np.inf)
    return float(peak.min()), int(n_ok.max()) - 1


# A tiny grid (q7 = 0, ±0.05, ±0.1) for short paths, jumps above 5 rad/s.
SHORT = Settings(arm=ArmParams(q7_max=0.13), gen=GeneratorParams(q7_dot=5.0), metric=MetricParams(jump_speed=5.0))


# Moves of one cell in the README's layer; of up to two cells (refine 2: its own compile of
# the oracle and the probe table, ~5 s CPU) in the heavier layer CI runs after it.
@pytest.mark.parametrize("m,T,n_cases", [(1, 10, 10), pytest.param(2, 7, 8, marks=pytest.mark.e2e)])
def test_oracle_matches_brute_force(m, T, n_cases):
    with jax.enable_x64(True):
        rng = np.random.default_rng(7 + m)
        feasible = 0
        for _ in range(n_cases):
            traj = _traj(_short_case(rng, T), 0.01)
            res = _oracle.oracle(traj, SHORT, refine=m, block=4)
            J_bf, last_bf = _brute(traj, SHORT, m)
            assert res.feasible == np.isfinite(J_bf)
            assert res.J_star == J_bf  # the same probes: exactly equal
            assert res.blocking_step == (-1 if res.feasible else last_bf + 1)
            s = np.asarray(traj.arc_length)
            assert res.progress == pytest.approx(s[last_bf] / s[-1] if last_bf >= 0 else 0.0, abs=1e-12)
            if res.feasible and m == 1:
                # The recovered plan, replayed through the shared step and metrics: clean, and
                # its peak J is J_star (the probe traced per cell block and per step rounds
                # alike to an ulp).
                met = plan_run(traj, SHORT, res.q7).metrics
                assert bool(met.clean) and int(met.n_emitted) == T
                assert float(jnp.max(met.max_J)) == pytest.approx(res.J_star, abs=1e-13)
            feasible += res.feasible
        # The cases are a mix: some feasible, some not (else the comparison says little).
        assert 0 < feasible < n_cases


def test_unreachable_point_blocks_with_reach():
    with jax.enable_x64(True):
        T = 10
        r = np.array([0.02, 1.1, 0.5]) + np.arange(T)[:, None] * np.array([0.001, 0.0, 0.0])
        r[5] = [0.02, 0.0, 2.5]  # z beyond L1 + L2 + L3 + L4 = 1.9 below the base: no q7 reaches it
        traj = _traj(r, 0.01)
        res = jaxik.oracle(traj, SHORT, block=4)  # the public name
        assert isinstance(res, jaxik.OracleResult)
        assert not res.feasible and res.J_star == np.inf
        assert res.blocking == "reach" and res.blocking_step == 5
        s = np.asarray(traj.arc_length)  # the polyline's, through the spike
        assert res.progress == pytest.approx(s[4] / s[9], abs=1e-12) and 0 < res.progress < 0.01
        assert np.all(np.isfinite(res.q7[:5])) and np.all(np.isnan(res.q7[5:]))


def test_q7_limit_blocks():
    # The tool runs along +x at 10 m/s; the base (5 m/s) keeps up until its limit ±0.13.
    with jax.enable_x64(True):
        T = 10
        r = np.stack([0.3 + 0.1 * np.arange(T), np.full(T, 1.1), np.full(T, 0.5)], -1)
        st = Settings(arm=SHORT.arm, gen=SHORT.gen, metric=MetricParams(jump_speed=1e3))
        res = _oracle.oracle(_traj(r, 0.01), st, block=4)
        assert not res.feasible and res.blocking == "q7 limit" and res.blocking_step == 8
        assert np.nanmax(np.abs(res.q7)) == pytest.approx(0.1, abs=1e-12)


@pytest.fixture(scope="module")
def paper_oracle():
    traj = jaxik.paper_path()
    return traj, _oracle.oracle(traj, Settings())


def test_replayed_plan_is_clean_with_peak_J_star(paper_oracle):
    traj, res = paper_oracle
    assert res.feasible and res.progress == 1.0
    out = plan_run(traj, Settings(), res.q7)
    m = out.metrics
    assert bool(m.clean) and int(m.n_emitted) == traj.t.shape[0]
    # Same probe, traced once per cell block and once per step: float32 rounding aside.
    assert float(jnp.max(m.max_J)) == pytest.approx(res.J_star, abs=2e-7)
    assert np.max(np.abs(np.diff(res.q7))) <= 0.3 * 0.01 * (1 + 1e-5)
    # The seed's scenario: the relay completes it cleanly at peak J 0.964 (measured);
    # the best base motion keeps every enabled indicator below 0.730.
    assert res.J_star == pytest.approx(0.7298, abs=1e-3)


# Soundness on random batches (relay clean => oracle feasible, J_star <= the relay's peak J)
# and the single-trajectory entry against the batch kernel: tests/test_methods_batch.py,
# on the rows of jaxik.run_batch itself.


@jax.jit
def _probe_rows(r, a, b, q7, settings):
    """``probe`` at every (step, cell) of a stretch of steps: q (K, C, 6), ok, Jt (K, C)."""
    q, ok, _, Jt = jax.vmap(lambda r, a, b: jax.vmap(lambda x: probe(jaxik.Pose(r, a, b), x, settings.arm,
                                                                      settings.gen))(q7))(r, a, b)
    return q, ok, Jt


def _numpy_dp(traj, settings, chunk=500):
    """The oracle's definition (jaxik.methods._oracle_dp, m = 1) as a plain NumPy DP on
    ``probe``'s numbers at every cell of the grid (and one guard cell each side), each step
    over the cells within one of the alive ones (no other can be alive or a candidate):
    (feasible, J_star, blocking, blocking_step, drive_feasible, drive_J_star)."""
    dt = float(traj.t[1] - traj.t[0])
    f = np.asarray(traj.r).dtype.type
    h = f(settings.gen.q7_dot * dt)
    N = int(np.ceil(np.float64(settings.arm.q7_max) / np.float64(h))) - 1
    js = np.arange(-N - 1, N + 2)
    q7 = js.astype(f) * h
    qmax = np.asarray(settings.arm.q_max, f)
    omega = np.asarray(settings.drive.omega_max, f) * (1 + DRIVE_SLACK)
    v7_ok = h / f(dt) <= f(settings.drive.v7_max) * (1 + DRIVE_SLACK)
    exists, q7_ok = np.abs(js) <= N + 1, (np.abs(js) <= N) & ~(np.abs(q7) / f(settings.arm.q7_max) >= 1)
    C, T = len(js), traj.t.shape[0]
    V = np.where(js == 0, -np.inf, np.inf).astype(f)
    VD, Q = V.copy(), np.full((C, 6), np.nan, f)
    last = d_last = -1
    blocking, blocking_step = 0, -1
    for k0 in range(0, T, chunk):
        sl = np.minimum(np.arange(k0, k0 + chunk), T - 1)  # one shape: one compile
        qs, oks, Jts = (np.asarray(x) for x in _probe_rows(traj.r[sl], traj.a[sl], traj.b[sl], jnp.asarray(q7),
                                                             settings))
        for t in range(min(chunk, T - k0)):
            k, alive = k0 + t, np.flatnonzero(V < np.inf)
            if alive.size == 0:
                break
            c = np.arange(max(alive[0] - 1, 0), min(alive[-1] + 2, C))  # the band and one each side
            q, ok, Jt = qs[t, c], oks[t, c], Jts[t, c]
            ratio = np.abs(q) / qmax
            limit_ok = np.all(ratio < 1, -1)
            best, best_d, has_pred = np.full(len(c), np.inf, f), np.full(len(c), np.inf, f), np.zeros(len(c), bool)
            for d in ((0,) if k == 0 else (-1, 0, 1)):
                src = c + d
                inside = (src >= 0) & (src < C)
                src = np.clip(src, 0, C - 1)
                Vd, VDd = np.where(inside, V[src], np.inf), np.where(inside, VD[src], np.inf)
                with np.errstate(invalid="ignore"):
                    speed = np.abs(q - Q[src]) / f(dt)
                    jump = np.any(speed > f(settings.metric.jump_speed), -1)
                    within = (np.all(speed <= omega, -1) | (k == 0)) & (v7_ok or d == 0)
                best = np.minimum(best, np.where((Vd < np.inf) & ~jump, Vd, np.inf))
                best_d = np.minimum(best_d, np.where((VDd < np.inf) & ~jump & within, VDd, np.inf))
                has_pred |= Vd < np.inf
            smooth = best < np.inf
            clean = exists[c] & ok & limit_ok & q7_ok[c] & smooth
            if not clean.any():  # the furthest candidate's check names the blocking constraint
                cand = exists[c] & has_pred
                tier = np.where(cand, np.where(~ok, 0, np.where(~limit_ok, 1, np.where(~smooth, 2,
                                                                                          np.where(~q7_ok[c], 3, 4)))), -1)
                worst = np.where(cand & (tier == 1), np.max(np.where(np.isnan(ratio), np.inf, ratio), -1), np.inf)
                top = int(tier.max())
                blocking = 1 if top <= 0 else 2 + int(np.argmax(ratio[np.argmin(worst)])) if top == 1 else \
                    8 if top == 2 else 9
                blocking_step = k
            V, VD = np.full(C, np.inf, f), np.full(C, np.inf, f)
            V[c] = np.where(clean, np.maximum(best, Jt), np.inf)
            VD[c] = np.where(clean & (best_d < np.inf), np.maximum(best_d, Jt), np.inf)
            Q[c] = q
            last = k if (V < np.inf).any() else last
            d_last = k if (VD < np.inf).any() else d_last
    feasible, d_feasible = last == T - 1, d_last == T - 1
    return (feasible, float(V.min()) if feasible else np.inf, blocking, blocking_step, d_feasible,
            float(VD.min()) if d_feasible else np.inf)


# The paper's path under settings that make each outcome: feasible; feasible but not within
# the drives; blocked by a jump; blocked by a joint limit (the oracle's compile is shared).
# (The NumPy DP runs ~1.5 s a case: the two blocked cases in the heavier layer.)
DP_CASES = {"feasible": Settings(), "not within the drives": Settings(drive=DriveParams(omega_max=np.full(6, 0.4))),
            "jump": Settings(metric=MetricParams(jump_speed=0.3)),
            "joint limit": Settings(arm=ArmParams(q_max=np.full(6, 0.9)))}
OUTCOMES = {"feasible": (True, True, "none"), "not within the drives": (True, False, "none"),
            "jump": (False, False, "jump"), "joint limit": (False, False, "q2 limit")}


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.e2e) if c in ("jump", "joint limit") else c
                                  for c in DP_CASES])
def test_oracle_equals_a_numpy_dp_on_probe(paper_oracle, case):
    """The kernel (alive-band rounds of probes computed ahead, one buffer) against the
    definition as a plain NumPy DP on ``probe``'s numbers. The two compile the IK in
    different XLA fusions, whose rounding differs in the last bits on some cells:
    J_star agrees to a few ulps, every other column exactly (benchmarks/README.md,
    "The oracle"). Each case gives a different outcome."""
    traj, st = paper_oracle[0], DP_CASES[case]
    res = paper_oracle[1] if case == "feasible" else _oracle.oracle(traj, st)
    f, J, blocking, bstep, df, dJ = _numpy_dp(traj, st)
    assert (res.feasible, res.drive_feasible, res.blocking, res.blocking_step) == \
        (f, df, _oracle.BLOCKING[blocking] if not f else "none", bstep if not f else -1)
    tol = 16 * np.finfo(np.asarray(traj.r).dtype).eps
    for got, want in ((res.J_star, J), (res.drive_J_star, dJ)):
        assert got == want or abs(got - want) <= tol * abs(want)
    assert (res.feasible, res.drive_feasible, res.blocking) == OUTCOMES[case]
