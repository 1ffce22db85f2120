"""Streaming metrics vs histories: every field of jaxik.Metrics (and every per-step flag
of the Run) recomputed independently in NumPy from the run's histories, following the
definitions in the docstring of jaxik/engine/_metrics.py. Float64; counts exactly, reals to 1e-9.

The drive model is recomputed from the emitted program (rate limiter) and drawn with a
NumPy forward kinematics of its own, so contour and orientation errors are checked end
to end, not read back from the run.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

import jaxik
import jaxik.engine._metrics

T = 300
DT = 0.01
TOL = 1e-9


# ---------------------------------------------------------------- NumPy FK
def _rot(axis, t):
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(t), np.zeros_like(t)
    rows = {
        0: ((o, z, z), (z, c, -s), (z, s, c)),
        1: ((c, z, s), (z, o, z), (-s, z, c)),
        2: ((c, -s, z), (s, c, z), (z, z, o)),
    }[axis]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def np_fk(q, q7, arm):
    """Batched T = Tx(q7) Tz(L1) Rz(q1) Rx(q2) Ty(L2) Rx(q3) Ty(L3) Ry(q4) Rz(q5) Ty(L4) Ry(q6)."""
    L1, L2, L3, L4 = (float(x) for x in (arm.L1, arm.L2, arm.L3, arm.L4))
    p = np.stack([q7, np.zeros_like(q7), np.full_like(q7, L1)], -1)
    R = _rot(2, q[:, 0]) @ _rot(0, q[:, 1])
    p = p + R[:, :, 1] * L2
    R = R @ _rot(0, q[:, 2])
    p = p + R[:, :, 1] * L3
    R = R @ _rot(1, q[:, 3]) @ _rot(2, q[:, 4])
    p = p + R[:, :, 1] * L4
    R = R @ _rot(1, q[:, 5])
    return p, R[:, :, 1]


# ---------------------------------------------------------------- the runs
def _planar(y0, start, heading, lengths, curvatures):
    return jaxik.planar_path(y0, np.asarray(start, float), float(heading), np.asarray(lengths, float),
                             np.asarray(curvatures, float))


# Every path has three segments (lines split where needed): one compile of the sampler.
CASES = {
    # Fixed base; a line along +x through x* − q7 = 0 with a* = [0 1 0]: α changes sign,
    # q4/q6 flip (jumps); then an arc and a line.
    "fixed_crossing": dict(
        geo=((0.9, (-0.35, 0.5), 0.0, (0.5, 0.4, 0.3), (0.0, 2.0, 0.0))), enabled=False),
    # The same path with the generator on, J_th = 0.5, and slow drives.
    "relay_crossing": dict(
        geo=((0.9, (-0.35, 0.5), 0.0, (0.5, 0.4, 0.3), (0.0, 2.0, 0.0))), J_th=0.5,
        drive=dict(omega_max=np.full(6, 0.4), v7_max=0.1)),
    # Out along +x beyond the fixed reach: the fixed base stops "unreachable" ...
    "fixed_leaves_reach": dict(geo=((0.8, (0.4, 0.5), 0.0, (0.4, 0.4, 0.4), (0.0, 0.0, 0.0))), enabled=False),
    # ... the relay follows it (and comes back: a base direction change); a low jump
    # speed and a wide reversal band.
    "relay_leaves_reach": dict(
        geo=((0.8, (0.4, 0.5), 0.0, (0.4, 0.4, 0.4), (0.0, 0.0, 0.0))), arm=dict(q7_max=0.25),
        metric=dict(jump_speed=2.0, reversal_band=0.05)),
    # The base runs into a small q7,max (violations of joint 7) until J1, which counts
    # |q7|/q7,max, leaves it nowhere to go: a dead end.
    "relay_q7_limit": dict(
        geo=((0.9, (-0.35, 0.5), 0.0, (0.5, 0.4, 0.3), (0.0, 2.0, 0.0))), arm=dict(q7_max=0.25)),
    # J6 only, the tool going down a vertical line 5 cm to the side: the base closes in
    # until the arm cannot bend more either way: a dead end mid-run.
    "relay_dead_end": dict(
        geo=((1.0, (0.05, 0.45), np.pi / 2, (0.2, 0.2, 0.1), (0.0, 0.0, 0.0))), J_th=0.05,
        indicators=np.isin(np.arange(6), [5])),
    # An orientation excursion (the seed's points 9–10), relay on, tight joint limits.
    "relay_excursion": dict(
        geo=((0.9, (-0.2, 0.3), 0.3, (0.4, 0.25, 0.25), (0.0, -1.5, -1.5))),
        excursion=dict(axis=(1.0, 0.3, 0.0), angle=0.8, s_start=0.1, s_end=0.6),
        arm=dict(q_max=np.array([1.5, 1.2, 1.2, 1.5, 1.0, 1.5]))),
    # Starts out of reach: nothing is ever emitted.
    "never_reachable": dict(geo=((0.8, (2.5, 0.5), 0.0, (0.2, 0.2, 0.1), (0.0, 0.0, 0.0))), enabled=False),
}


def _build(case):
    y0, start, heading, lengths, curv = case["geo"]
    geo = _planar(y0, start, heading, lengths, curv)
    ori = jaxik.constant_orientation(np.float64)
    if "excursion" in case:
        e = case["excursion"]
        ax = np.asarray(e["axis"], float)
        ori = jaxik.Excursion(a0=ori.a0, b0=ori.b0, axis=ax / np.linalg.norm(ax), angle=np.float64(e["angle"]),
                              s_start=np.float64(e["s_start"]), s_end=np.float64(e["s_end"]))
    traj = jaxik.sample(jaxik.Path(geo, ori), T, DT, 0.3)
    arm = jaxik.ArmParams(**case.get("arm", {}))
    gen = jaxik.GeneratorParams(
        J_th=case.get("J_th", 0.9), enabled=case.get("enabled", True),
        indicators=case.get("indicators", np.ones(6, bool)))
    drive = jaxik.DriveParams(**case.get("drive", {}))
    metric = jaxik.MetricParams(**case.get("metric", {}))
    return traj, arm, gen, drive, metric


@pytest.fixture(scope="module")
def runs():
    out = {}
    with jax.enable_x64(True):
        for name, case in CASES.items():
            traj, arm, gen, drive, metric = _build(case)
            run = jaxik.simulate(traj, arm, gen, drive, metric)
            out[name] = (jax.tree.map(np.asarray, traj), arm, gen, drive, metric, jax.tree.map(np.asarray, run))
    return out


# ---------------------------------------------------------------- recomputation
def recompute(traj, arm, gen, drive, metric, run):
    """Metrics and per-step flags from the histories, per the _metrics.py docstring."""
    dt = float(traj.t[1] - traj.t[0])
    E = run.emitted
    n = int(E.sum())
    # Emitted steps form a prefix: a run only ever stops, never resumes.
    assert (E == (np.arange(len(E)) < n)).all()
    idx = np.flatnonzero(E)
    P = np.concatenate([run.q[E], run.q7[E][:, None]], 1)  # the emitted program, q1..q7
    D = np.diff(P, axis=0)
    speed = np.abs(D) / dt
    js, band = float(metric.jump_speed), float(metric.reversal_band)
    limits = np.concatenate([np.asarray(arm.q_max, float), [float(arm.q7_max)]])

    m = {}
    m["n_emitted"] = n
    raised = np.flatnonzero(run.stop_reason_at != 0)
    assert len(raised) <= 1  # a stop is raised once
    m["stop_reason"] = int(run.stop_reason_at[raised[0]]) if len(raised) else 0
    m["stop_step"] = int(raised[0]) if len(raised) else -1
    m["completed"] = m["stop_reason"] == 0
    m["stop_time"] = float(traj.t[raised[0]]) if len(raised) else float(traj.t[-1])
    s = traj.s
    m["progress"] = float(np.clip(s[idx[-1]] / s[-1], 0, 1)) if n else 0.0

    jump = speed[:, :6] > js
    m["jumps"] = jump.sum(0)
    rev = np.zeros((max(n - 1, 0), 6), bool)
    last = np.zeros(6, int)
    for k in range(n - 1):
        d = np.where(D[k, :6] > band * dt, 1, np.where(D[k, :6] < -band * dt, -1, 0))
        rev[k] = (d != 0) & (last != 0) & (d != last)
        last = np.where(d != 0, d, last)
    m["reversals"] = rev.sum(0)
    m["max_qdot"] = speed[:, :6].max(0) if n > 1 else np.zeros(6)

    ratio = np.abs(P) / limits
    viol = ratio >= 1
    entry = viol & ~np.concatenate([np.zeros((1, 7), bool), viol[:-1]])
    m["limit_steps"] = viol.sum(0)
    m["limit_entries"] = entry.sum(0)
    m["max_limit_ratio"] = ratio.max(0) if n else np.zeros(7)

    J = run.J[E]
    m["time_above"] = (J > float(gen.J_th)).sum(0) * dt
    m["max_J"] = J.max(0) if n else np.zeros(6)

    m["base_travel"] = np.abs(D[:, 6]).sum()
    m["base_moving_fraction"] = (run.direction[E] != 0).sum() / max(n, 1)
    signs = np.sign(D[:, 6])
    signs = signs[signs != 0]
    m["base_direction_changes"] = int((signs[1:] != signs[:-1]).sum())
    m["max_abs_q7"] = np.abs(P[:, 6]).max() if n else 0.0

    # Drives: start on the first program, rate-limited after it; the base at v7_max.
    lim = np.concatenate([np.asarray(drive.omega_max, float), [float(drive.v7_max)]]) * dt
    qa = np.zeros((n, 7))
    for k in range(n):
        qa[k] = P[0] if k == 0 else qa[k - 1] + np.clip(P[k] - qa[k - 1], -lim, lim)
    r_act, a_act = np_fk(qa[:, :6], qa[:, 6], arm) if n else (np.zeros((0, 3)), np.zeros((0, 3)))
    err = np.linalg.norm(r_act - traj.r[E], axis=1)
    ori = 2 * np.arcsin(np.clip(np.linalg.norm(a_act - traj.a[E], axis=1) / 2, 0, 1))
    m["contour_max"] = err.max() if n else 0.0
    m["contour_rms"] = np.sqrt((err**2).sum() / max(n, 1))
    m["orientation_max"] = ori.max() if n else 0.0
    m["clean"] = m["completed"] and m["jumps"].sum() == 0 and m["limit_steps"].sum() == 0

    # Path time: the last step whose arc length grew; rates per second of min(path, stop).
    grew = np.concatenate([[True], s[1:] > np.maximum.accumulate(s)[:-1]])
    m["path_time"] = float(traj.t[np.flatnonzero(grew)[-1]])
    rate_time = max(min(m["path_time"], m["stop_time"]), dt)
    m["reversal_rate"] = m["reversals"] / rate_time
    m["max_q7dot"] = speed[:, 6].max() if n > 1 else 0.0
    moving = run.direction[E] != 0
    m["base_switches"] = int((moving[1:] != moving[:-1]).sum())
    m["base_switch_rate"] = m["base_switches"] / rate_time
    m["smooth"] = m["clean"] and bool((m["reversal_rate"] <= float(metric.max_reversal_rate)).all())
    slack = 1 + jaxik.engine._metrics.DRIVE_SLACK
    within = (m["max_qdot"] <= np.asarray(drive.omega_max, float) * slack).all() and (
        m["max_q7dot"] <= float(drive.v7_max) * slack)
    m["drivable"] = m["smooth"] and bool(within) and m["contour_max"] <= float(metric.contour_tol)

    # Per-step flags, as histories (False on steps that were not emitted).
    flags = dict(
        jump=np.zeros((len(E), 6), bool), reversal=np.zeros((len(E), 6), bool),
        violation=np.zeros((len(E), 7), bool), limit_entry=np.zeros((len(E), 7), bool),
    )
    flags["jump"][idx[1:]] = jump
    flags["reversal"][idx[1:]] = rev
    flags["violation"][idx] = viol
    flags["limit_entry"][idx] = entry
    drawn = dict(q_act=qa, r_act=r_act, contour_error=err, orientation_error=ori)
    return m, flags, drawn


INT_FIELDS = {"completed", "clean", "smooth", "drivable", "stop_reason", "stop_step", "n_emitted", "jumps",
              "reversals", "limit_steps", "limit_entries", "base_direction_changes", "base_switches"}


@pytest.mark.parametrize("name", list(CASES))
def test_every_metric_equals_its_recomputation(runs, name):
    traj, arm, gen, drive, metric, run = runs[name]
    want, _, _ = recompute(traj, arm, gen, drive, metric, run)
    got = run.metrics._asdict()
    assert set(got) == set(want), set(got) ^ set(want)
    for field, w in want.items():
        g = got[field]
        if field in INT_FIELDS:
            np.testing.assert_array_equal(g, w, err_msg=field)
        else:
            np.testing.assert_allclose(g, w, rtol=0, atol=TOL, err_msg=field)


@pytest.mark.parametrize("name", list(CASES))
def test_per_step_flags_and_drive_histories(runs, name):
    traj, arm, gen, drive, metric, run = runs[name]
    _, flags, drawn = recompute(traj, arm, gen, drive, metric, run)
    for field, w in flags.items():
        np.testing.assert_array_equal(getattr(run, field), w, err_msg=field)
    E = run.emitted
    for field, w in drawn.items():
        np.testing.assert_allclose(getattr(run, field)[E], w, rtol=0, atol=TOL, err_msg=field)
    # Not emitted: no error counted; the drives hold where they were.
    assert (run.contour_error[~E] == 0).all() and (run.orientation_error[~E] == 0).all()
    if E.any() and not E.all():
        n = int(E.sum())
        np.testing.assert_array_equal(run.q_act[n:], np.broadcast_to(run.q_act[n - 1], run.q_act[n:].shape))


@pytest.mark.parametrize("name", list(CASES))
def test_histories_are_consistent(runs, name):
    """The histories the metrics are read from: q7 follows the relay's decisions, stopped
    is True from the stop step on, q and q7 hold the last program after a stop, the
    emitted program reproduces the desired pose."""
    traj, arm, gen, drive, metric, run = runs[name]
    E = run.emitted
    n = int(E.sum())
    q7_dot = float(gen.q7_dot)
    for k in range(n - 1):
        assert run.q7[k + 1] == pytest.approx(run.q7[k] + run.direction[k] * q7_dot * DT, abs=1e-12)
    stop = np.flatnonzero(run.stop_reason_at)
    want_stopped = np.arange(T) >= (stop[0] if len(stop) else T)
    np.testing.assert_array_equal(run.stopped, want_stopped)
    if 0 < n < T:
        np.testing.assert_array_equal(run.q[n:], np.broadcast_to(run.q[n - 1], run.q[n:].shape))
        assert (run.q7[n:] == run.q7[n - 1]).all()
    if n == 0:
        assert np.isnan(run.q).all()
    if not bool(gen.enabled):
        assert (run.direction == 0).all() and (run.q7 == 0).all()
    r, a = np_fk(run.q[E], run.q7[E], arm)
    np.testing.assert_allclose(r, traj.r[E], atol=1e-9)
    np.testing.assert_allclose(a, traj.a[E], atol=1e-9)


def test_the_cases_cover_what_they_claim(runs):
    """The cross-check is only as good as the variety it sees."""
    m = {k: v[-1].metrics for k, v in runs.items()}
    assert m["fixed_crossing"].jumps[[3, 5]].min() >= 1 and bool(m["fixed_crossing"].completed)
    assert m["relay_crossing"].base_travel > 0 and m["relay_crossing"].contour_max > 1e-3
    assert int(m["fixed_leaves_reach"].stop_reason) == 2 and 0 < float(m["fixed_leaves_reach"].progress) < 1
    assert bool(m["relay_leaves_reach"].completed) and m["relay_leaves_reach"].jumps.sum() > 0
    assert int(m["relay_leaves_reach"].base_direction_changes) >= 1
    assert m["relay_q7_limit"].limit_steps[6] > 0 and m["relay_q7_limit"].limit_entries[6] >= 1
    assert int(m["relay_q7_limit"].stop_reason) == 1
    assert m["fixed_crossing"].reversals.sum() > 0
    assert int(m["relay_dead_end"].stop_reason) == 1 and 0 < int(m["relay_dead_end"].stop_step) < T - 1
    assert m["relay_excursion"].limit_steps[:6].sum() > 0 and m["relay_excursion"].orientation_max > 0
    assert int(m["never_reachable"].n_emitted) == 0 and int(m["never_reachable"].stop_step) == 0
