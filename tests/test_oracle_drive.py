"""The oracle's drive-limited yardstick (issue 18 item 2): ``drive_feasible``.

``drive_feasible``: some q7 plan on the oracle's grid follows the path cleanly with every
``|Δq_i|/dt <= ω_i,max`` and ``|Δq7|/dt <= v7_max`` at every step (up to DRIVE_SLACK, as
the drivable level). Checked against a brute force over every move sequence on tiny
cases, and for soundness on batch rows: drive_feasible ⇒ feasible, J* <= drive J*, and
relay drivable ⇒ drive_feasible (the relay moves on the grid).
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik import Settings
from jaxik.core._params import DriveParams, cast_floats
from jaxik.core._program import Pose, probe
from jaxik.engine._metrics import DRIVE_SLACK
from jaxik.methods._oracle_dp import _row_grid

T, DT = 6, 0.05  # 3^5 = 243 move sequences per case


def _cases():
    """Tiny trajectories: windows of T steps of seed_like paths at a fast tool, each with
    drive limits drawn so that some cases are feasible but not within the drives."""
    rng = np.random.default_rng(7)
    long = jaxik.sample_paths("seed_like", 11, np.arange(6), 160, DT, speed=1.5)
    out = []
    for i in range(6):
        for k0 in rng.choice(160 - T, 3, replace=False):
            sl = slice(int(k0), int(k0) + T)
            # The window's own times from 0 (not the run's times less the first: their float32
            # differences vary by an ulp between windows, and with them the grid's static size).
            traj = jaxik.Trajectory(t=np.arange(T, dtype=np.float32) * np.float32(DT), r=long.r[i][sl],
                                    a=long.a[i][sl], b=long.b[i][sl], s=long.s[i][sl])
            drive = DriveParams(omega_max=np.asarray(rng.uniform(0.4, 4.0, 6)),
                                v7_max=float(rng.choice([0.2, 0.5])))
            out.append((traj, Settings(tool_speed=1.5, drive=drive)))
    return out


@jax.jit
def _probe_table(traj, q7, st):
    """The probe at every (step, q7 cell): one compiled program for every case (same shapes)."""
    return jax.vmap(lambda k: jax.vmap(probe, in_axes=(None, 0, None, None))(
        Pose(traj.r[k], traj.a[k], traj.b[k]), q7, st.arm, st.gen))(jnp.arange(T))


def _brute(traj, settings):
    """(feasible, J*, drive_feasible, drive J*) over every move sequence from q7 = 0."""
    dtype = traj.r.dtype
    st = cast_floats(settings, dtype)
    dt = traj.t[1] - traj.t[0]
    h, n = _row_grid(st, dt, 1, dtype)
    js = np.arange(-(T - 1), T)
    q7 = jnp.asarray(js, dtype) * h
    pr = _probe_table(traj, q7, st)
    q, ok, Jt = np.asarray(pr[0]), np.asarray(pr[1]), np.asarray(pr[3])
    qmax, q7max = np.asarray(st.arm.q_max), np.asarray(st.arm.q7_max)
    cell_ok = ok & np.all(np.abs(q) / qmax < 1, -1) & (np.abs(js) <= int(n)) & ~(np.abs(np.asarray(q7)) / q7max >= 1)
    dt = np.asarray(dt)
    omega = np.asarray(st.drive.omega_max) * np.asarray(1 + DRIVE_SLACK, dtype)
    v7 = np.asarray(st.drive.v7_max) * np.asarray(1 + DRIVE_SLACK, dtype)
    jump_speed = np.asarray(st.metric.jump_speed)
    c0 = T - 1
    best, best_d = np.inf, np.inf
    for moves in itertools.product((-1, 0, 1), repeat=T - 1):
        cells = c0 + np.concatenate([[0], np.cumsum(moves)])
        steps = np.arange(T)
        if not cell_ok[steps, cells].all():
            continue
        speed = np.abs(q[steps[1:], cells[1:]] - q[steps[:-1], cells[:-1]]) / dt
        if (speed > jump_speed).any():
            continue
        peak = Jt[steps, cells].max()
        best = min(best, peak)
        within = (speed <= omega).all() and all(abs(d) * np.asarray(h) / dt <= v7 for d in moves)
        if within:
            best_d = min(best_d, peak)
    return np.isfinite(best), best, np.isfinite(best_d), best_d


def test_drive_feasible_matches_a_brute_force_on_tiny_cases():
    kinds = set()
    for traj, st in _cases():
        res = jaxik.oracle(traj, st)
        f, J, df, dJ = _brute(traj, st)
        assert res.feasible == f and res.drive_feasible == df
        assert res.J_star == pytest.approx(J, rel=1e-6) and res.drive_J_star == pytest.approx(dJ, rel=1e-6)
        assert res.feasible or not res.drive_feasible
        kinds.add((f, df))
    # The cases are not vacuous: feasible within the drives, feasible beyond them only, and infeasible.
    assert {(True, True), (True, False), (False, False)} <= kinds


@pytest.mark.e2e  # the heavier layer: compiles a relay and an oracle kernel of their own (~7 s CPU)
def test_drive_feasible_is_sound_on_batch_rows():
    base = Settings()
    rows = jaxik.run_batch("seed_like", 8, [base, dataclasses.replace(base, method="oracle")], seed=3, steps=301,
                           dt=0.01)
    orc = rows[rows["method"] == "oracle"].set_index("trajectory")
    rel = rows[rows["method"] == "relay"].set_index("trajectory").reindex(orc.index)
    f, df = orc["feasible"] == 1.0, orc["drive_feasible"] == 1.0
    assert (~df | f).all()  # drive_feasible ⇒ feasible
    assert (orc.loc[df, "drive_J_star"] >= orc.loc[df, "J_star"]).all()
    assert np.isinf(orc.loc[~df, "drive_J_star"]).all()
    assert (orc["drive_progress"] <= orc["oracle_progress"]).all()
    assert (~rel["drivable"].astype(bool) | df).all()  # relay drivable ⇒ drive_feasible
    assert rel["drivable"].astype(bool).any() and df.any()  # not vacuous
    other = rows[rows["method"] != "oracle"]
    assert other[["drive_feasible", "drive_progress", "drive_J_star"]].isna().all().all()
