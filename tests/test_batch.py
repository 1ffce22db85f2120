"""The batch engine against simulate (streaming vs full history), chunking, ids, bad input."""

import dataclasses

import jax
import numpy as np
import pandas as pd
import pytest

import jaxik
from jaxik.batch._batch import chunk_columns, group_settings, make_plan, stack_settings
from jaxik.batch._table import metrics_columns
from jaxik.core import _registry
from jaxik.engine._kernel import MethodGroup

STEPS = 400
DT = 0.02
CHUNK = 12  # 36 rows per family: three chunks, so chunking is exercised


def _settings():
    base = jaxik.Settings()
    fixed = dataclasses.replace(base, gen=jaxik.GeneratorParams(enabled=False))
    fast = jaxik.Settings(
        gen=jaxik.GeneratorParams(J_th=0.8, q7_dot=0.5, dq7=0.02),
        drive=jaxik.DriveParams(omega_max=np.full(6, 0.8), v7_max=0.4),
        metric=jaxik.MetricParams(jump_speed=5.0, reversal_band=0.05),
        tool_speed=0.25,
    )
    subset = jaxik.Settings(gen=jaxik.GeneratorParams(indicators=np.array([True, False, False, True, False, True])),
                            arm=jaxik.ArmParams(q7_max=1.0))
    return [fixed, base, fast, subset]


FAMILIES = [
    jaxik.SeedLike(orientation=jaxik.Orientation(probability=0.5, angle=(0.3, 1.0))),
    jaxik.Spline(),
]


@pytest.fixture(scope="module")
def batch64():
    """The settings, and a family's float64 rows by its index in FAMILIES (each family's
    kernel compiled when first asked for: the spline's only in the e2e layer)."""
    sets, frames = _settings(), {}

    def frame(i: int) -> pd.DataFrame:
        if i not in frames:
            frames[i] = jaxik.run_batch(FAMILIES[i], 9, sets, seed=3, steps=STEPS, dt=DT, dtype="float64",
                                        chunk_size=CHUNK)
        return frames[i]

    return sets, frame


def _compare(row, metrics, where):
    cols = metrics_columns(jax.tree.map(lambda x: np.asarray(x)[None], metrics))
    for k, v in cols.items():
        a, b = v[0], row[k]
        if isinstance(a, str) or np.asarray(a).dtype == object:
            assert a == b, (where, k, a, b)
        elif np.asarray(a).dtype.kind in "biu":
            assert int(a) == int(b), (where, k, a, b)
        else:
            assert abs(float(a) - float(b)) <= 1e-9, (where, k, a, b)


# The second family (its own kernel and draw, ~9 s CPU) in the heavier layer.
@pytest.mark.parametrize("k", [0, pytest.param(1, marks=pytest.mark.e2e)], ids=[f.name for f in FAMILIES])
def test_streaming_metrics_equal_simulate_histories(batch64, k):
    sets, frame = batch64
    fam, df = FAMILIES[k], frame(k)
    n = 0
    with jax.enable_x64(True):
        for j, st in enumerate(sets):
            traj = jaxik.sample_paths(fam, 3, np.arange(9), STEPS, DT, speed=float(st.tool_speed), dtype="float64")
            for i in range(9):
                run = jaxik.simulate(traj[i], st.arm, st.gen, st.drive, st.metric)
                row = df[(df.trajectory == i) & (df.setting == j)].iloc[0]
                _compare(row, run.metrics, (fam.name, i, j))
                n += 1
    assert n == 36
    # The comparison is only worth something if the rows cover every outcome.
    assert set(df.stop_reason) == {"none", "dead end", "unreachable"}
    assert df.has_jump.any() and df.has_violation.any() and df.clean.any()


def test_rows_end_hold_seconds_after_their_path(batch64):
    # Duration follows the path (issue 12 item 3): a faster tool shortens most paths below
    # the run's 8 s, so rows end at their own L/v + hold. Same shapes and methods as the
    # fixture (hold is a traced argument): no new compile.
    sets, _ = batch64
    fast = [dataclasses.replace(st, tool_speed=0.6) for st in sets]
    hold = 0.5
    df = jaxik.run_batch(FAMILIES[0], 9, fast, seed=3, steps=STEPS, dt=DT, dtype="float64", chunk_size=CHUNK,
                         hold=hold)
    full = jaxik.run_batch(FAMILIES[0], 9, fast, seed=3, steps=STEPS, dt=DT, dtype="float64", chunk_size=CHUNK)
    n = jaxik.row_steps(FAMILIES[0], 3, np.arange(9), STEPS, DT, 0.6, hold, dtype="float64")
    # Just inside the bound: t_end = (n-1)·dt <= L/v + hold < n·dt, and n < STEPS for most.
    paths = jaxik.sample_family(FAMILIES[0], 3, np.arange(9), "float64")
    with jax.enable_x64(True):
        end = np.asarray(paths.total_length) / 0.6 + hold
    assert ((n - 1) * DT <= end + 1e-12).all() and (end < n * DT).all()
    assert (n < STEPS).sum() >= 6
    done = df.completed.to_numpy()
    np.testing.assert_allclose(df.stop_time[done], ((n[df.trajectory] - 1) * DT)[done], rtol=0, atol=1e-12)
    assert (df.path_time <= df.stop_time + 1e-12)[done].all()
    # Past its end a row counts nothing: fewer emitted steps than the full-length run.
    short = (n[df.trajectory] < STEPS) & done & full.completed.to_numpy()
    assert short.sum() >= 4 and (df.n_emitted[short] < full.n_emitted[short]).all()
    with jax.enable_x64(True):
        traj = jaxik.sample_paths(FAMILIES[0], 3, np.arange(9), STEPS, DT, speed=0.6, dtype="float64")
        # Fixed and relay, each row simulated over its own steps (one compile per length:
        # two paths ending early are enough).
        for j in (0, 1):
            for i in np.flatnonzero(n < STEPS)[:2]:
                run = jaxik.simulate(jax.tree.map(lambda x: x[i][: n[i]], traj), fast[j])
                _compare(df[(df.trajectory == i) & (df.setting == j)].iloc[0], run.metrics, (i, j))


def test_table_has_every_setting_and_no_nan(batch64):
    sets, frame = batch64
    df = frame(0)
    assert len(df) == 9 * len(sets)
    assert list(df.row) == list(range(len(df)))
    assert (df.groupby("setting").trajectory.apply(sorted).apply(list) == [list(range(9))] * 4).all()
    assert list(df.drop_duplicates("setting").method) == ["fixed", "relay", "relay", "relay"]
    assert df.drop_duplicates("setting").J_th.tolist() == [0.9, 0.9, 0.8, 0.9]
    assert df.drop_duplicates("setting")[["J1_on", "J2_on", "J4_on"]].values.tolist()[3] == [True, False, True]
    numeric = df.select_dtypes(include=[np.number])
    assert np.isfinite(numeric.to_numpy(float)).all()
    assert (df[df.method == "fixed"].base_travel == 0).all()
    assert (df[df.method == "fixed"].stop_reason != "dead end").all()


def test_a_chunk_alone_gives_the_same_rows(batch64):
    sets, frame = batch64
    # The last chunk (rows 24..35) computed on its own, with the same kernel shape.
    (c, alone), = jaxik.iter_batch(FAMILIES[0], 9, sets, seed=3, steps=STEPS, dt=DT, dtype="float64",
                                   chunk_size=CHUNK, chunks=[2])
    assert c == 2
    pd.testing.assert_frame_equal(alone, frame(0).iloc[24:36].reset_index(drop=True))


def test_a_kernel_compiles_once_for_all_its_chunks():
    """The chunks' kernels are compiled ahead, beside the first chunk (compile_ahead), and a
    chunk that needs a kernel being compiled waits for it instead of compiling it again:
    one compile of the fixed base's kernel (the relay's, generator off: float32) for three
    chunks, and the rows of one chunk."""
    from jax._src.dispatch import BACKEND_COMPILE_EVENT

    compiled, listening = [], [True]

    def listen(event, duration, fun_name="", **_):
        if listening[0] and event == BACKEND_COMPILE_EVENT:
            compiled.append(fun_name)

    jax.monitoring.register_event_duration_secs_listener(listen)
    fixed = jaxik.Settings(method="fixed")
    try:  # 41 steps: a kernel no other test compiles
        three = jaxik.run_batch("seed_like", 30, fixed, seed=5, steps=41, dt=DT, dtype="float32", chunk_size=12)
    finally:
        listening[0] = False
    assert compiled.count("jit(local)") == 1, compiled
    one = jaxik.run_batch("seed_like", 30, fixed, seed=5, steps=41, dt=DT, dtype="float32", chunk_size=30)
    pd.testing.assert_frame_equal(three, one)


# In float32 the fixed base's rows go through the relay's kernel, generator off
# (Method.batch_as): against its own step's kernel, every column bit for bit, alone in a
# tile and (the heavier layer) beside relay rows, which run the J± probes in their tiles.
# Here alone, on the shapes of the test above (its kernel: one compile fewer), a fast tool
# so that 41 steps see paths leave the fixed base's reach; beside relay rows and on more
# paths of the other families in the heavier layer. In float64 a few rows differ in the last bit (measured: max_qdot_q1 of 3 and
# contour_rms of 1 in 300 seed_like rows, at most 5.8e-16 relative), so the fixed base
# keeps its own kernel there.
@pytest.mark.parametrize("family,n,steps,speed,beside", [
    ("seed_like", 30, 41, 1.0, False),
    pytest.param("seed_like", 30, 41, 1.0, True, marks=pytest.mark.e2e),
    pytest.param("spline", 300, 1501, 0.6, True, marks=pytest.mark.e2e),
    pytest.param("workspace", 300, 1501, 0.6, True, marks=pytest.mark.e2e),
    pytest.param("paper", 8, 1501, 0.6, True, marks=pytest.mark.e2e),
])
def test_fixed_rows_in_the_relay_kernel_are_the_fixed_steps(family, n, steps, speed, beside):
    fixed = jaxik.Settings(method="fixed", tool_speed=speed)
    relay = jaxik.Settings(tool_speed=speed)
    seed = 5
    own = chunk_columns(jaxik.paths.family_from_name(family), make_plan(n, 1, n), 0,
                        [MethodGroup(_registry.get("fixed"), np.arange(1), stack_settings([fixed]))],
                        seed=seed, steps=steps, dt=DT, dtype_name="float32", hold=1.0)
    assert [g.method.name for g in group_settings([fixed, relay], "float32")] == ["relay"]
    assert [g.method.name for g in group_settings([fixed, relay], "float64")] == ["fixed", "relay"]
    for sets, j in (([fixed], 0), ([relay, fixed, relay], 1))[: 1 + beside]:
        df = jaxik.run_batch(family, n, sets, seed=seed, steps=steps, dt=DT, dtype="float32", hold=1.0,
                             chunk_size=3 * n)
        rows = df[df.setting == j].reset_index(drop=True)
        assert (rows.method == "fixed").all()
        for k, v in own.items():
            if k not in ("row", "setting"):
                assert np.array_equal(rows[k].to_numpy(), np.asarray(v), equal_nan=v.dtype.kind == "f"), (k, sets)
        # Worth something only with the outcomes each family has: seed_like paths end and
        # leave the fixed base's reach, workspace paths stay in it, the seed's path leaves it.
        assert set(rows.stop_reason) == {"seed_like": {"none", "unreachable"}, "spline": {"none", "unreachable"},
                                         "workspace": {"none"}, "paper": {"unreachable"}}[family]


# simulate's side of Method.batch_as: the fixed base's float32 replays run on the relay's
# program (generator off) and must be the fixed step's own, every history and metric, J±
# NaN as that step leaves them. Measured before it landed: 84 runs of seed_like, spline and
# workspace paths under three fixed settings, both cut lengths, and the seed's path at two
# speeds: identical. Here seed_like; the other families in the heavier layer.
@pytest.mark.parametrize("family", ["seed_like", pytest.param("spline", marks=pytest.mark.e2e),
                                    pytest.param("workspace", marks=pytest.mark.e2e)])
def test_fixed_replays_on_the_relay_program_are_the_fixed_steps(family, monkeypatch):
    import dataclasses

    fixed = jaxik.Settings(method="fixed")
    paths = jaxik.sample_paths(family, 5, np.arange(8), 500, 0.01, dtype="float32")
    mapped = [jaxik.simulate(paths[i], fixed, steps=300 + 20 * i) for i in range(8)]
    monkeypatch.setitem(_registry._REGISTRY, "fixed", dataclasses.replace(_registry.get("fixed"), batch_as=None))
    own = [jaxik.simulate(paths[i], fixed, steps=300 + 20 * i) for i in range(8)]
    for a, b in zip(own, mapped):
        for f in a._fields:
            x, y = getattr(a, f), getattr(b, f)
            pairs = zip(x, y) if f == "metrics" else [(x, y)]
            assert all(np.array_equal(np.asarray(u), np.asarray(v), equal_nan=True) for u, v in pairs), f
        assert np.isnan(np.asarray(b.J_plus)).all() and np.isnan(np.asarray(b.J_minus)).all()
    # Paths that end and paths that leave the fixed base's reach (workspace paths stay in it).
    stops = {jaxik.STOP_REASONS[int(r.metrics.stop_reason)] for r in own}
    assert stops == ({"none"} if family == "workspace" else {"none", "unreachable"}), stops


# Its own float32 kernels of this shape (~7 s cold): the heavier layer.
@pytest.mark.e2e
def test_float32_engine_agrees_with_float64(batch64):
    sets, frame = batch64
    a = jaxik.run_batch(FAMILIES[0], 9, sets, seed=3, steps=STEPS, dt=DT, chunk_size=CHUNK, dtype="float32")
    c = frame(0)
    assert a.contour_max.dtype == np.float32 and c.contour_max.dtype == np.float64
    # The fixed base is a continuous function of the path: same events, reals to float32 rounding.
    f = (a.method == "fixed").to_numpy()
    for col in ("stop_step", "jumps", "violation_steps", "n_emitted"):
        np.testing.assert_array_equal(a[col][f], c[col][f])
    np.testing.assert_allclose(a.contour_max[f], c.contour_max[f], atol=2e-4)
    # The relay is a bang-bang rule: a rounding difference can flip one decision and the
    # runs part ways, so only most of them agree exactly.
    same = (a.stop_step == c.stop_step) & (a.jumps == c.jumps)
    assert same[~f].mean() >= 0.7


# jaxik.paths._draw.SAMPLE_BUCKET: small batches are sampled padded to a multiple of 16
# ids, so the replays' 1 and 2·worst rows share one program; a row must not depend on its
# batch (measured: every family, both dtypes; here seed_like and the seed's path in
# float32, more in the heavier layer).
@pytest.mark.parametrize("family,dtype", [("seed_like", "float32"), ("paper", "float32"),
                                          pytest.param("spline", "float64", marks=pytest.mark.e2e),
                                          pytest.param("workspace", "float64", marks=pytest.mark.e2e)])
def test_a_sampled_row_and_its_steps_do_not_depend_on_its_batch(family, dtype):
    from jaxik.paths import _draw

    ids = np.arange(70)  # beyond SMALL_BATCH: its own shape
    speed = np.linspace(0.6, 3.0, ids.size)  # fast: most rows end within the run
    whole = jaxik.sample_paths(family, 4, ids, 120, DT, speed=speed, dtype=dtype)
    steps = jaxik.row_steps(family, 4, ids, 120, DT, speed, 0.5, dtype)
    assert whole.r.shape == (70, 120, 3)
    assert family == "paper" or len(set(steps)) > 10  # the seed's path outlasts the run
    for sub in ([9], [3, 0, 61], np.arange(5, 22)):  # padded to 16, 16 and 32 ids
        part = jaxik.sample_paths(family, 4, sub, 120, DT, speed=speed[sub], dtype=dtype)
        assert part.r.shape == (len(sub), 120, 3)
        for f in ("t", "r", "a", "b", "s"):
            assert np.array_equal(np.asarray(getattr(part, f)), np.asarray(getattr(whole, f))[sub]), (f, sub)
        assert np.array_equal(jaxik.row_steps(family, 4, sub, 120, DT, speed[sub], 0.5, dtype), steps[sub])
    assert _draw._bucketed(np.arange(3), np.zeros(3))[0].size == _draw.SAMPLE_BUCKET


def test_path_i_depends_only_on_seed_and_i():
    one = jaxik.sample_paths("spline", 7, [5], 50, DT)
    many = jaxik.sample_paths("spline", 7, np.arange(8), 50, DT)
    np.testing.assert_array_equal(np.asarray(one.r[0]), np.asarray(many.r[5]))
    other = jaxik.sample_paths("spline", 8, [5], 50, DT)
    assert not np.allclose(np.asarray(other.r[0]), np.asarray(one.r[0]))
    assert one.r.shape == (1, 50, 3) and one.t.shape == (1, 50)
    # Constant tool speed along the path: arc length grows by v·dt per step.
    s = np.asarray(many.s)
    ds = np.diff(s, axis=1)
    moving = ds > 0
    assert np.allclose(ds[moving][:-8], 0.3 * DT, rtol=1e-4)
    chord = np.linalg.norm(np.diff(np.asarray(many.r), axis=1), axis=-1)
    assert np.allclose(chord[moving], ds[moving], rtol=2e-2)


def test_paths_leave_the_fixed_base_reach():
    traj = jaxik.sample_paths("seed_like", 0, np.arange(64), 3001, 0.01)
    x_end = np.asarray(traj.r[:, -1, 0])
    # W must stay within L2 + L3 = 1.4 m of the shoulder with a fixed base: many paths go beyond.
    assert (x_end > 1.6).mean() > 0.3


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_paths=0), "n_paths"),
        (dict(steps=1), "steps"),
        (dict(dt=-0.01), "dt"),
        (dict(family="helix"), "unknown path family 'helix'"),
        (dict(settings=[]), "at least one"),
        (dict(chunk_size=0), "chunk_size"),
        (dict(dtype="float16"), "float32 or float64"),
        (dict(hold=-1.0), r"hold = -1.0: out of range, must lie in \[0.0, inf\]"),
        (dict(hold=float("nan")), r"hold = nan: out of range"),
        (dict(hold="1"), "hold = '1': must be a number"),
        (dict(unroll=0), r"unroll = 0: must be an integer >= 1"),
        (dict(unroll=-1), r"unroll = -1: must be an integer >= 1"),
        (dict(dt=True), r"dt = True: must be a number"),
        (dict(n_paths=True), r"n_paths = True: must be an integer"),
    ],
)
def test_bad_input_raises_before_compiling(kwargs, match):
    args = dict(family="seed_like", n_paths=4, steps=10, dt=0.01)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        jaxik.run_batch(**args)


def test_bad_settings_name_the_setting():
    with pytest.raises(ValueError, match=r"GeneratorParams.J_th must lie in \[0.0, 1.0\], got 1.5"):
        jaxik.GeneratorParams(J_th=1.5)
    with pytest.raises(ValueError, match=r"Settings.tool_speed"):
        jaxik.Settings(tool_speed=-0.1)
    with pytest.raises(ValueError, match=r"GeneratorParams.q7_dot"):
        jaxik.GeneratorParams(q7_dot=-1.0)
    with pytest.raises(ValueError, match=r"seed_like.length"):
        jaxik.SeedLike(length=(3.0, 1.0))


def test_summary_intervals():
    df = pd.DataFrame({
        "setting": [0] * 10 + [1] * 4, "family": "x", "method": ["fixed"] * 10 + ["relay"] * 4,
        "clean": [True] * 3 + [False] * 7 + [True] * 4, "completed": True, "has_jump": False,
        "has_violation": False, "dead_end": False, "unreachable": False,
        "base_travel": np.arange(14.0), "contour_max": 0.0, "contour_rms": 0.0, "orientation_max": 0.0,
        "progress": 1.0, "max_abs_q7": 0.0,
    })
    s = jaxik.summarize(df)
    # Wilson interval of 3/10 at 95 %: (0.1078, 0.6032); of 4/4: (0.5101, 1).
    assert s.clean_rate.tolist() == [0.3, 1.0]
    assert np.allclose(s.clean_lo, [0.10779, 0.51009], atol=1e-4)
    assert np.allclose(s.clean_hi, [0.60324, 1.0], atol=1e-4)
    # Mean 4.5 of 0..9 with t(9) = 2.2622 and sd 3.0277: ±2.1659.
    assert np.isclose(s.base_travel_mean[0], 4.5)
    assert np.isclose(s.base_travel_mean_hi[0] - 4.5, 2.2622 * 3.02765 / np.sqrt(10), atol=2e-3)
    assert s.base_travel_median.tolist() == [4.5, 11.5]
    assert s.n.tolist() == [10, 4]
