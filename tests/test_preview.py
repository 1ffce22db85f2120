"""The preview generator (issue 20): causal by construction, its window DP against a brute
force over every move sequence, its parameters, and preview rows through the batch engine."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxik
from jaxik import Settings, Trajectory
from jaxik.batch._batch import group_settings
from jaxik.batch._replay import replay_rows
from jaxik.core._program import Ahead, Pose, probe
from jaxik.engine import _step
from jaxik.methods import _preview as PV
from jaxik.methods._preview import PreviewParams
from jaxik.outputs import _inspect

DT = 0.01
# Two near samples 15 steps apart and a far one 30 steps after them (m = round(0.6 / ((2 + 2)·0.01))
# = 15): the engine lets the step read 60 steps ahead.
SMALL = PreviewParams(horizon=0.6, window=2, far=1, replan=5, drive_weight=0.1)
REACH = 60


def test_ahead_reads_no_further_than_its_reach():
    a = _step.ahead(lambda j: j, jnp.int32(7), 5)
    assert [int(a.pose(i)) for i in (-3, 0, 2, 5, 6, 100)] == [7, 7, 9, 12, 12, 12]
    assert int(PV.lookahead(Settings(method="preview", params=SMALL), DT)) == REACH
    # The default: 4 samples 20 steps apart, then 8 samples 40 steps apart (4 s).
    assert int(PV.lookahead(Settings(method="preview"), DT)) == 400


@pytest.mark.e2e  # one simulate compile of the plan: ~7 s CPU cold (the accessor's clip is checked above, cheaply)
def test_q7_up_to_k_ignores_the_path_after_k_plus_its_reach():
    # The seed's scenario (NumPy, no compile of its own): the base moves (q7 to about -1.6 m
    # under SMALL, measured) and no stop; one simulate compile serves both runs.
    A = jaxik.paper_path()
    st = Settings(method="preview", params=SMALL)
    cut = 1000
    far = np.asarray(A.r).copy()
    far[cut:, 2] += 5.0  # out of reach from step `cut` on
    B = Trajectory(t=A.t, r=jnp.asarray(far), a=A.a, b=A.b, s=A.s)
    ra, rb = jaxik.simulate(A, st), jaxik.simulate(B, st)
    # Step k reads up to k + REACH: every decision before the first that reads step `cut`
    # is the same, and so is q7 up to the step after it.
    first = (cut - REACH + SMALL.replan - 1) // SMALL.replan * SMALL.replan  # decisions at multiples of replan
    q7a = np.asarray(ra.q7)
    assert np.ptp(q7a[:first]) > 0.1  # the base moved before the cut: the equality below is not vacuous
    np.testing.assert_array_equal(q7a[:first + 1], np.asarray(rb.q7)[:first + 1])
    for f in ("J_plus", "J_minus", "J_hold", "direction"):
        np.testing.assert_array_equal(np.asarray(getattr(ra, f))[:first], np.asarray(getattr(rb, f))[:first])
    # ... and that decision sees it: its window's last sample is out of reach for every
    # move, so no move keeps the window clean (predicted peaks +inf), where one of A's does.
    peaks = [np.asarray([getattr(r, f)[first] for f in ("J_hold", "J_plus", "J_minus")]) for r in (ra, rb)]
    assert np.isfinite(peaks[0]).any() and np.isinf(peaks[1]).all()


def _brute_force(grid, seg, q_here, q7, p: PreviewParams, settings: Settings, span):
    """The plan's choice by enumerating every sequence of cells over the window (NumPy,
    float64): the base moves at most one cell w per m steps, so from a sample to the next
    its offset changes by at most their time apart (1 near, 2 to and between the far samples,
    whose offsets are even). Each sequence's key is summed in the DP's own order of
    operations, so that the minimum over sequences is bit-equal to the DP's and ties fall
    alike."""
    q, ok, Jt = (np.asarray(x, np.float64) for x in grid)
    times, offsets, half = PV.layout(p)
    S = len(times)
    clean = ok.astype(bool) & np.all(np.abs(q) < np.asarray(settings.arm.q_max), -1)
    floor_cost = np.exp((p.floor - 1) / p.softness)
    cost = np.exp((np.maximum(Jt, p.floor) - 1) / p.softness)
    eps = 1e-5 * floor_cost
    B = (S + PV.CHECKS) * (2 + p.terminal + p.drive_weight * np.exp(3.0))
    dead = S * B
    omega = np.asarray(settings.drive.omega_max)

    def move(a, b, hop=span):  # clean?, cost of a move between two samples ``hop`` s apart
        dq = np.abs(a - b)
        if not np.all(dq <= float(settings.metric.jump_speed) * hop) or ((a[4] >= 0) != (b[4] >= 0)):
            return False, 0.0
        x = np.clip(np.max(dq / (omega * hop)), p.floor, 1 + 3 * p.softness)
        return True, p.drive_weight * (np.exp((x - 1) / p.softness) - floor_cost)

    # The steps until the next decision, at the plan's checkpoints, for each first move.
    qs, oks, Js = (np.asarray(x, np.float64) for x in seg)  # (CHECKS, 3 moves, ...)
    at = [round((c + 1) * p.replan / PV.CHECKS) for c in range(PV.CHECKS)]
    seg_ok, seg_cost = {}, {}
    for t, mv in enumerate(PV.MOVES):
        ok_t, cost_t, prev = True, 0.0, q_here
        for c in range(PV.CHECKS):
            ok_t &= move(qs[c, t], prev, (at[c] - (at[c - 1] if c else 0)) * DT)[0] and bool(oks[c, t])
            ok_t &= bool(np.all(np.abs(qs[c, t]) < np.asarray(settings.arm.q_max)))
            ok_t &= abs(q7 + at[c] * mv * float(settings.gen.q7_dot) * DT) < float(settings.arm.q7_max)
            cost_t = cost_t + np.exp((max(Js[c, t], p.floor) - 1) / p.softness)
            prev = qs[c, t]
        seg_ok[mv], seg_cost[mv] = ok_t, cost_t

    def sequences(i, o):  # every continuation of offset o at sample i (cell indices)
        if i == S - 1:
            yield ()
            return
        for c in range(offsets.shape[1]):
            if abs(offsets[i + 1, c] - o) <= times[i + 1] - times[i]:
                for rest in sequences(i + 1, offsets[i + 1, c]):
                    yield (c, *rest)

    best = {}
    for mv in PV.MOVES:
        c0 = int(np.flatnonzero(offsets[0] == mv)[0])
        for rest in sequences(0, mv):
            d = (c0, *rest)
            hops = np.diff(times) * span
            ok_first, c_first = move(q[0, d[0]], q_here)
            L = 0  # the samples the sequence keeps clean
            while L < S and clean[L, d[L]] and (L == 0 or move(q[L, d[L]], q[L - 1, d[L - 1]], hops[L - 1])[0]):
                L += 1
            if L == 0:
                key = dead
            else:
                if L == S:
                    margin = p.terminal * np.exp((Jt[S - 1, d[S - 1]] - 1) / p.softness)
                    k = (cost[S - 1, d[S - 1]] + margin) + (S - 1) * B
                else:
                    k = (dead - B) + cost[L - 1, d[L - 1]]
                for i in range(L - 2, -1, -1):
                    moved = abs(offsets[i + 1, d[i + 1]] - offsets[i, d[i]])
                    k = ((k + move(q[i, d[i]], q[i + 1, d[i + 1]], hops[i])[1] + moved * (i + 2) * eps) - B) + cost[i, d[i]]
                key = k
            ok = ok_first and seg_ok[mv]
            key = ((key + c_first) + seg_cost[mv]) + abs(mv) * eps if ok else dead
            best[mv] = min(best.get(mv, np.inf), key)
    keys = [best[mv] for mv in (0, 1, -1)]
    choice = (0, 1, -1)[int(np.argmin(keys))]
    return choice, min(keys) >= dead, {mv: best[mv] < B for mv in (0, 1, -1)}


@jax.jit
def _plans(r, a, b, q7, k0, settings):
    p = settings.params
    times, offsets, _ = PV.layout(p)

    def one(r, a, b, q7):
        ahead = Ahead(k=k0, pose=lambda i: Pose(r[k0 + i], a[k0 + i], b[k0 + i]))
        q_here = probe(Pose(r[k0], a[k0], b[k0]), q7, settings.arm, settings.gen)[0]
        m = PV.coarse_step(p, jnp.asarray(DT, q7.dtype))
        poses = jax.vmap(ahead.pose)(jnp.asarray(times) * m)
        cells = q7 + jnp.asarray(offsets, q7.dtype) * settings.gen.q7_dot * m * DT
        grid = jax.vmap(jax.vmap(probe, in_axes=(None, 0, None, None)), in_axes=(0, 0, None, None))(
            poses, cells, settings.arm, settings.gen)
        at = jnp.asarray([round((c + 1) * p.replan / PV.CHECKS) for c in range(PV.CHECKS)])
        seg_cells = q7 + at[:, None] * jnp.asarray(PV.MOVES, q7.dtype) * settings.gen.q7_dot * DT
        seg = jax.vmap(jax.vmap(probe, in_axes=(None, 0, None, None)), in_axes=(0, 0, None, None))(
            jax.vmap(ahead.pose)(at), seg_cells, settings.arm, settings.gen)
        plan = PV.plan(q7, q_here, ahead, settings, jnp.asarray(DT, q7.dtype), p)
        return plan, q_here, (grid[0], grid[1], grid[3]), (seg[0], seg[1], seg[3])

    return jax.vmap(one)(r, a, b, q7)


@pytest.mark.e2e  # a float64 compile of the window's grid and the plan: ~18 s CPU cold
def test_the_window_dp_is_the_best_sequence_of_moves():
    """Every cell sequence over a window of 2 near samples and 1 far one (the defaults'
    layout, small), in float64, against the DP's choice."""
    with jax.enable_x64(True):
        settings = Settings(method="preview", params=SMALL)
        trajs = jaxik.sample_paths("spline", 0, np.arange(4), 400, DT, dtype="float64")
        span = int(PV.coarse_step(SMALL, DT)) * DT
        rng = np.random.default_rng(1)
        seen, dead, partial = set(), 0, 0
        for k0 in range(30, 340, 20):
            q7 = rng.uniform(-0.4, 1.4, 4)
            plan, q_here, grid, seg = _plans(trajs.r, trajs.a, trajs.b, jnp.asarray(q7), k0, settings)
            for i in range(4):
                g, sg = (tuple(np.asarray(x[i]) for x in y) for y in (grid, seg))
                choice, dead_end, full = _brute_force(g, sg, np.asarray(q_here[i]), q7[i], SMALL, settings, span)
                assert bool(plan.dead_end[i]) == dead_end
                if not dead_end:
                    assert int(plan.direction[i]) == choice, (k0, i)
                for j, mv in enumerate(PV.MOVES):  # a finite predicted peak where the move keeps the window clean
                    assert np.isfinite(float(plan.peaks[i, j])) == full[mv]
                seen.add(choice)
                dead += dead_end
                partial += not all(full.values())
        # The cases cover every choice, dead ends and windows some move cannot keep clean.
        assert seen == {-1, 0, 1} and dead > 0 and partial > dead, (seen, dead, partial)


@pytest.mark.parametrize("kw, key", [(dict(window=0), "window"), (dict(window=2.5), "window"),
                                     (dict(replan=True), "replan"), (dict(horizon=-1.0), "horizon"),
                                     (dict(softness=0.0), "softness"), (dict(window=3, far=1), "window")])
def test_parameters_are_checked(kw, key):
    with pytest.raises(ValueError, match=f"PreviewParams.{key}"):
        PreviewParams(**kw)


SWEEP = """
name = "preview"
seed = 2
trajectories = 3
dt = 0.01
steps = 301
dtype = "float64"

[family]
name = "spline"

[[group]]
label = "preview"
method = "preview"
window = 2
far = 1
replan = 5
[group.grid]
horizon = [0.3, 0.6]

[[group]]
label = "preview, 3 samples"
method = "preview"
window = 3
far = 0
replan = 5
horizon = 0.4
"""


@pytest.mark.e2e  # compiles a float64 batch kernel and simulate: ~40 s on the loaded 2-core machine
def test_preview_groups_through_the_batch_engine_equal_their_replays():
    sweep = jaxik.parse_sweep(SWEEP)
    built = sweep.build_settings()
    assert [s.params.horizon for s in built] == [0.3, 0.6, 0.4] and [s.params.window for s in built] == [2, 2, 3]
    # One kernel per value of the static window and far: the horizon grid shares one.
    assert [list(g.index) for g in group_settings(built)] == [[0, 1], [2]]
    with jax.enable_x64(True):
        df = jaxik.run_batch("spline", 3, built[:2], seed=2, steps=301, dt=DT, dtype="float64", hold=1.0)
        assert set(df["horizon"]) == {0.3, 0.6} and (df["window"] == 2).all() and (df["replan"] == 5).all()
        reps = replay_rows(sweep.families[0], 2, df["trajectory"].tolist(), [built[s] for s in df["setting"]],
                           steps=301, dt=DT, dtype="float64", hold=1.0)
        for (_, row), rep in zip(df.iterrows(), reps):
            # The kernel evaluates the path at k + i·m itself, the replay reads the sampled
            # trajectory: the same program ahead, so the same run.
            _, diff = _inspect.compare(row, rep.run.metrics, rtol=1e-12, atol=1e-12)
            assert diff == {}, (row.trajectory, row.setting, diff)
        assert df["base_travel"].max() > 0


def test_the_reports_curve_counts_recall_among_the_oracles_feasible_paths():
    import pandas as pd

    from reports import _preview as R

    n = 20
    feasible = np.arange(n) < 16  # 16 feasible, of them 12 drive-feasible
    drive = np.arange(n) < 12
    rows = [dict(method="oracle", setting=0, trajectory=i, feasible=float(feasible[i]), drive_feasible=float(drive[i]),
                 clean=feasible[i], drivable=False) for i in range(n)]
    # The relay: clean on 10 feasible paths; the preview: on 15 feasible and 1 infeasible, drivable on 9.
    rows += [dict(method="relay", setting=1, trajectory=i, clean=i < 10, drivable=i < 4) for i in range(n)]
    rows += [dict(method="preview", setting=2, trajectory=i, clean=i < 15 or i == 19, drivable=i < 9, horizon=2.0,
                  window=10, far=5, replan=15) for i in range(n)]
    runs = pd.DataFrame(rows).assign(family="spline", label="")
    assert R.has_preview(runs) and not R.has_preview(runs[runs["method"] != "preview"])
    (points,) = R.table(runs).values()
    relay, preview = points
    assert (relay["method"], relay["horizon"], relay["ik_per_step"]) == ("relay", 0.0, 3.0)
    assert (relay["recall"]["k"], relay["recall"]["n"]) == (10, 16)
    assert (preview["recall"]["k"], preview["recall"]["n"], preview["clean"]["k"]) == (15, 16, 16)
    assert (preview["drive_recall"]["k"], preview["drive_recall"]["n"]) == (9, 12)
    # 15 samples of 21 cells and 3 x CHECKS checkpoints every 15 steps, beside the program's.
    assert preview["ik_per_step"] == pytest.approx(1 + (15 * 21 + 9) / 15)
    assert preview["recall"]["lo"] < 15 / 16 < preview["recall"]["hi"]
