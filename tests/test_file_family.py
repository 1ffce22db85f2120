"""Users' own paths (issue 21): read_path / write_path, every bad file refused in one line,
the ``file`` family in sweeps and in the kernel (unperturbed rows equal simulate on
read_path, perturbed rows reproducible whatever the chunking, the table shared, never per row).

The in-process layer reads, refuses, parses and samples (no kernel is compiled: the table's
sharing is checked on the kernel's traced program); the runs of the kernel, the CLI and the
mission sweep are the end-to-end layer (``-m e2e``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

import jaxik
from jaxik.batch._table import metrics_columns
from jaxik.paths import File, PathFileError, read_path, write_path
from jaxik.paths import _pathfile
from jaxik.runs import _folder

ROOT = Path(__file__).resolve().parents[1]
DT = 0.02
T = 200  # 3.98 s of path


def _planned(T=T, dt=DT):
    """A reachable path in front of the arm, out beyond the fixed base's reach (x to 1 m),
    the tool pitching about x and back: float64 t, r, a, b."""
    u = np.arange(T) / (T - 1)
    t = np.arange(T) * dt
    r = np.stack([0.25 + 0.75 * u, 1.1 + 0.03 * np.sin(2 * np.pi * u), 0.75 + 0.1 * u ** 2], 1)
    p = 0.3 * np.sin(np.pi * u) ** 2
    a = np.stack([np.zeros(T), np.cos(p), np.sin(p)], 1)
    b = np.stack([np.zeros(T), -np.sin(p), np.cos(p)], 1)
    return t, r, a, b


def _someone_elses_csv(path: Path, T=T, dt=DT) -> Path:
    """The format as another tool writes it: a byte-order mark, columns in another order with
    spaces, times to 2 decimals, an extra text column."""
    t, r, a, b = _planned(T, dt)
    head = "\ufeffx, y, z, t, note, ax, ay, az, bx, by, bz"
    rows = [", ".join([*(f"{v:.17g}" for v in r[i]), f"{t[i]:.2f}", "ok",
                       *(f"{v:.17g}" for v in (*a[i], *b[i]))]) for i in range(T)]
    path.write_text("\n".join([head, *rows]) + "\n", encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def csv(tmp_path_factory) -> Path:
    return _someone_elses_csv(tmp_path_factory.mktemp("paths") / "theirs.csv")


# ---------------------------------------------------------------- read_path / write_path
def test_read_path_reads_someone_elses_csv(csv):
    tr = read_path(csv)
    t, r, a, b = _planned()
    assert np.array_equal(tr.r, r) and np.array_equal(tr.a, a) and np.array_equal(tr.b, b)
    assert np.array_equal(tr.t, np.array([float(f"{x:.2f}") for x in t]))
    seg = np.linalg.norm(np.diff(r, axis=0), axis=1)
    np.testing.assert_allclose(tr.s, np.concatenate([[0], np.cumsum(seg)]), rtol=0, atol=1e-15)


def _frames(q):
    """Unit, orthogonal a and b from random quaternions (n, 4)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    a = np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], 1)
    b = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], 1)
    return a, b


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(2, 40), st.sampled_from([".csv", ".parquet"]),
       st.floats(1e-6, 1e3), st.floats(-1e6, 1e6))
def test_a_float64_round_trip_is_exact(tmp_path_factory, seed, n, suffix, dt, t0):
    rng = np.random.default_rng(seed)
    a, b = _frames(rng.standard_normal((n, 4)))
    tr = jaxik.Trajectory(t=t0 + dt * np.arange(n), r=rng.standard_normal((n, 3)) * 10.0 ** rng.integers(-8, 8),
                          a=a, b=b)
    f = tmp_path_factory.mktemp("rt") / f"p{suffix}"
    write_path(tr, f)
    back = read_path(f)
    for k in "trab":
        assert np.array_equal(np.asarray(getattr(back, k)), np.asarray(getattr(tr, k), np.float64)), k


def _write(path: Path, text: str | bytes) -> Path:
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    return path


HEAD = "t,x,y,z,ax,ay,az,bx,by,bz"
GOOD = ["0,0.3,1,0.7,0,1,0,0,0,1", "0.1,0.31,1,0.7,0,1,0,0,0,1", "0.2,0.32,1,0.7,0,1,0,0,0,1"]


def _bad(*rows, head=HEAD):
    return "\n".join([head, *rows]) + "\n"


# (file text, what the one-line refusal must hold: row and column, or why)
BAD_FILES = {
    "missing column": (_bad(*GOOD, head="t,x,y,z,ax,ay,az,bx,by"), ["column 'bz' missing"]),
    "not numeric": (_bad(GOOD[0], "0.1,0.31,1,abc,0,1,0,0,0,1", GOOD[2]), ["row 2", "column 'z'", "'abc'"]),
    "empty cell": (_bad(GOOD[0], GOOD[1], "0.2,0.32,1,0.7,0,1,0,,0,1"), ["row 3", "column 'bx'", "empty"]),
    "nan": (_bad(GOOD[0], "0.1,nan,1,0.7,0,1,0,0,0,1", GOOD[2]), ["row 2", "column 'x'", "not a finite"]),
    "inf": (_bad(*GOOD[:2], "0.2,0.32,1,0.7,0,1,0,0,0,-inf"), ["row 3", "column 'bz'", "not a finite"]),
    "t not increasing": (_bad(GOOD[0], GOOD[1], "0.1,0.32,1,0.7,0,1,0,0,0,1"), ["row 3", "column 't'", "strictly"]),
    "one row": (_bad(GOOD[0]), ["1 data row", "column 't'", "at least 2"]),
    "a not unit": (_bad(GOOD[0], "0.1,0.31,1,0.7,0,1.001,0,0,0,1", GOOD[2]),
                   ["row 2", "'ax, ay, az'", "not a unit", "1e-05"]),
    "b not unit": (_bad(*GOOD[:2], "0.2,0.32,1,0.7,0,1,0,0,0,0.5"), ["row 3", "'bx, by, bz'", "not a unit"]),
    "not orthogonal": (_bad(GOOD[0], "0.1,0.31,1,0.7,0,1,0,0,0.01,0.99995", GOOD[2]),
                       ["row 2", "'ax..az' and 'bx..bz'", "not orthogonal"]),
    "not utf-8": (("t,x,y,z,ax,ay,az,bx,by,bz\n" + GOOD[0] + "\n").encode() + b"0.1,0.31,\xff1,0.7\n",
                  ["not UTF-8", "0xff", "line 3"]),
    "not a table": (_bad(GOOD[0], "0.1,0.31,1,0.7,0,1,0,0,0,1,7,8"), ["not a CSV table"]),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_every_bad_file_is_refused_in_one_line(tmp_path, case):
    text, wants = BAD_FILES[case]
    f = _write(tmp_path / "bad.csv", text)
    with pytest.raises(PathFileError) as e:
        read_path(f)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(f)), msg
    for w in wants:
        assert w in msg, (w, msg)


def test_bad_parquet_files_and_unreadable_ones_are_refused_in_one_line(tmp_path, monkeypatch):
    good = pd.read_csv(pd.io.common.StringIO(_bad(*GOOD)))
    cases = {}
    f = tmp_path / "null.parquet"
    good.assign(y=[1.0, None, 1.0]).to_parquet(f)
    cases[f] = ["row 2", "column 'y'", "null"]
    f = tmp_path / "text.parquet"
    good.assign(ax=["0", "zero", "0"]).to_parquet(f)
    cases[f] = ["row 2", "column 'ax'", "'zero'"]
    f = tmp_path / "flags.parquet"
    good.assign(az=[False, False, False]).to_parquet(f)
    cases[f] = ["column 'az'", "not numbers"]
    f = _write(tmp_path / "junk.parquet", b"PAR1 not really")
    cases[f] = ["not a Parquet file"]
    cases[tmp_path / "absent.csv"] = ["no such path file"]
    (tmp_path / "folder.csv").mkdir()
    cases[tmp_path / "folder.csv"] = ["not a regular file"]
    cases[_write(tmp_path / "path.txt", _bad(*GOOD))] = ["unknown path file format '.txt'"]
    for f, wants in cases.items():
        with pytest.raises(PathFileError) as e:
            read_path(f)
        assert "\n" not in str(e.value) and all(w in str(e.value) for w in wants), (f, str(e.value))
    # Too large for memory: refused from the file's size before it is read.
    big = _write(tmp_path / "big.csv", _bad(*GOOD))
    monkeypatch.setattr(_pathfile, "available_memory", lambda: 5 * big.stat().st_size)
    with pytest.raises(PathFileError, match=r"big.csv: too large for memory: reading it needs about \d+ bytes"):
        read_path(big)
    monkeypatch.setattr(_pathfile, "available_memory", lambda: 50 * big.stat().st_size)
    assert len(read_path(big).t) == 3


def test_read_path_resamples_at_dt_with_nlerp(tmp_path):
    # Non-uniform times; r linear in t; a turns about x at a constant rate.
    t = np.cumsum(np.r_[0, np.random.default_rng(0).uniform(0.03, 0.11, 40)]) + 5.0
    w = 0.4
    ang = w * (t - t[0])
    r = np.stack([0.2 + 0.1 * (t - t[0]), np.full_like(t, 1.0), 0.7 - 0.05 * (t - t[0])], 1)
    a = np.stack([np.zeros_like(t), np.cos(ang), np.sin(ang)], 1)
    b = np.stack([np.zeros_like(t), -np.sin(ang), np.cos(ang)], 1)
    f = tmp_path / "uneven.csv"
    lines = [HEAD] + [",".join(repr(float(x)) for x in row) for row in np.column_stack([t, r, a, b])]
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(PathFileError, match=r"row \d+, column 't': the times are not uniformly spaced.*pass dt="):
        read_path(f)
    tr = read_path(f, dt=0.01)
    tau = np.asarray(tr.t) - t[0]
    assert tr.t[0] == t[0] and len(tau) == _pathfile.rows_to_end(t[-1] - t[0], 0.01)
    exact_r = np.stack([0.2 + 0.1 * np.minimum(tau, t[-1] - t[0]), np.ones_like(tau),
                        0.7 - 0.05 * np.minimum(tau, t[-1] - t[0])], 1)
    np.testing.assert_allclose(tr.r, exact_r, atol=1e-14)  # linear in r: exact
    got = np.arctan2(tr.a[:, 2], tr.a[:, 1])
    # nlerp against slerp (the exact turn) between rows < 0.05 rad apart: well under 1e-4 rad.
    assert np.max(np.abs(got - w * np.minimum(tau, t[-1] - t[0]))) < 1e-4
    assert np.max(np.abs(np.linalg.norm(tr.b, axis=1) - 1)) < 1e-15 and np.max(np.abs(np.sum(tr.a * tr.b, 1))) < 1e-15
    # A file at the same dt from 0 comes back unchanged.
    uniform = tmp_path / "u.csv"
    write_path(jaxik.Trajectory(t=np.arange(5) * 0.01, r=r[:5], a=a[:5], b=b[:5]), uniform)
    same = read_path(uniform, dt=0.01)
    assert np.array_equal(same.r, r[:5]) and np.array_equal(same.a, a[:5]) and np.array_equal(same.b, b[:5])


# ---------------------------------------------------------------- the family in the kernel
@pytest.fixture(scope="module")
def unperturbed(csv):
    relay = jaxik.Settings(method="relay")
    df = jaxik.run_batch(File(path=str(csv)), 2, [relay], seed=1, steps=T, dt=DT, dtype="float64")
    with jax.enable_x64(True):
        run = jaxik.simulate(read_path(csv), relay)
    return df, run


def _same_row(row, metrics, rtol):
    cols = metrics_columns(jax.tree.map(lambda x: np.asarray(x)[None], metrics))
    for k, v in cols.items():
        a, b = v[0], row[k]
        if np.asarray(a).dtype.kind in "biuO" or isinstance(a, str):
            assert a == b, (k, a, b)
        else:
            assert abs(float(a) - float(b)) <= rtol * max(abs(float(a)), 1.0) or (np.isnan(a) and np.isnan(b)), (k, a, b)


# The kernel's own runs compile a kernel each (~9 s of CPU cold): the end-to-end layer.
@pytest.mark.e2e
def test_unperturbed_rows_equal_simulate_on_read_path(unperturbed):
    df, run = unperturbed
    assert bool(run.metrics.completed) and float(run.metrics.base_travel) > 0.1  # the relay follows it out
    for _, row in df.iterrows():  # both trajectories are the file's own path
        _same_row(row, run.metrics, rtol=1e-12)


def test_the_table_is_shared_never_copied_per_row(tmp_path):
    short = _someone_elses_csv(tmp_path / "short.csv", T=137)  # 137 samples: a size nothing else has
    fam = File(path=[str(short), str(short)], time_scale=(0.9, 1.1))
    table = jaxik.paths.family_table(fam, T, DT, "float32")
    assert table.r.shape == (2, 137, 3) and table.s.shape == (2, 137)
    assert jaxik.paths.family_table(File(path=str(short), time_scale=(1.5, 2)), 60, DT, "float32").r.shape == (1, 41, 3)
    z = np.zeros(4, np.float32)
    paths = jaxik.Path(geometry=jaxik.paths.FilePath(file=np.arange(4, dtype=np.int32) % 2, offset=np.zeros((4, 3),
                                                     np.float32), scale=z + 1, yaw=z),
                       orientation=jax.tree.map(lambda x: np.stack([np.asarray(x)] * 4),
                                                jaxik.constant_orientation(np.float32)))
    # Inside the kernel no value holds a table's worth of samples per row: every (4, 137, ...)
    # or (137, 4, ...) shape would be a per-row copy.
    from jaxik.engine._kernel import _pair_run
    method = jaxik.methods.get("fixed")
    sts = jaxik.stack_settings([jaxik.Settings(method="fixed")] * 4)
    jaxpr = jax.make_jaxpr(lambda p, s, tab: _pair_run(method, p, s, T, DT, 1, np.inf, (), tab))(paths, sts, table)

    def shapes(jx):
        yield from (tuple(getattr(v.aval, "shape", ())) for v in (*jx.invars, *jx.constvars))
        for eq in jx.eqns:
            yield from (tuple(getattr(v.aval, "shape", ())) for v in eq.outvars)
            for p in eq.params.values():
                for sub in p if isinstance(p, (list, tuple)) else (p,):
                    sub = getattr(sub, "jaxpr", sub)
                    if hasattr(sub, "eqns"):
                        yield from shapes(sub)

    seen = list(shapes(jaxpr.jaxpr))
    assert seen.count((2, 137, 3)) >= 4  # the table enters the loop once, as it is
    assert not [s for s in seen if 137 in s and 4 in s]


def test_perturbed_rows_are_their_files_moved_and_retimed(csv, tmp_path):
    t, r, a, b = _planned()
    write_path(jaxik.Trajectory(t=t, r=r, a=a, b=b), tmp_path / "mine.parquet")
    fam = File(path=[str(csv), str(tmp_path / "mine.parquet")], offset_x=(-0.2, 0.2), offset_y=(-0.05, 0.05),
               offset_z=(0.0, 0.1), time_scale=(0.7, 1.6), yaw=(-0.3, 0.3))
    ids = np.array([0, 1, 2, 5, 7])
    with jax.enable_x64(True):
        g = jaxik.sample_family(fam, 4, ids, "float64").geometry
        tr = jaxik.sample_paths(fam, 4, ids, T, DT, dtype="float64")
    assert np.array_equal(np.asarray(g.file), ids % 2)  # trajectories cycle over the files
    assert sum(x.size for x in jax.tree.leaves(g)) == len(ids) * 6  # per row: file, offset (3), scale, yaw
    off, c, yaw = np.asarray(g.offset), np.asarray(g.scale), np.asarray(g.yaw)
    assert np.all((off >= [-0.2, -0.05, 0]) & (off <= [0.2, 0.05, 0.1])) and np.all((c >= 0.7) & (c <= 1.6))
    assert len(set(np.round(c, 9))) == len(ids)
    for j in range(len(ids)):
        # The NumPy rule (jaxik.paths._pathfile.interpolate_frames) between the file's rows at
        # u = k / scale, then the yaw about z through the first point and the offset.
        u = np.minimum(np.arange(T) / c[j], T - 1)
        i = np.floor(u).astype(int)
        i1 = np.minimum(i + 1, T - 1)
        rr, aa, bb = _pathfile.interpolate_frames(r[i], r[i1], a[i], a[i1], b[i], b[i1], u - i)
        cz, sz = np.cos(yaw[j]), np.sin(yaw[j])
        R = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        np.testing.assert_allclose(tr.r[j], (rr - r[0]) @ R.T + r[0] + off[j], atol=1e-12)
        np.testing.assert_allclose(tr.a[j], aa @ R.T, atol=1e-12)
        np.testing.assert_allclose(tr.b[j], bb @ R.T, atol=1e-12)
    steps = jaxik.row_steps(fam, 4, ids, T, DT, hold=0.5, dtype="float64")
    own = np.array([fam.loaded[f].duration for f in ids % 2])  # each row lasts its file's duration × scale
    assert np.array_equal(steps, np.minimum(np.floor((own * c + 0.5) / DT).astype(int), T - 1) + 1)
    assert steps.min() < T  # some rows end before the run


@pytest.mark.e2e
def test_perturbed_rows_do_not_depend_on_the_chunking(csv):
    fam = File(path=str(csv), offset_x=(-0.1, 0.1), time_scale=(0.8, 1.2), yaw=(-0.2, 0.2))
    relay = jaxik.Settings(method="relay")
    whole = jaxik.run_batch(fam, 5, [relay], seed=9, steps=T, dt=DT, dtype="float64", chunk_size=5)
    cut = jaxik.run_batch(fam, 5, [relay], seed=9, steps=T, dt=DT, dtype="float64", chunk_size=2)
    pd.testing.assert_frame_equal(whole, cut)
    assert whole["base_travel"].nunique() == 5  # five different copies
    one = jaxik.sample_family(fam, 9, [3], "float64")
    five = jaxik.sample_family(fam, 9, np.arange(5), "float64")
    assert all(np.array_equal(x[0], y[3]) for x, y in zip(jax.tree.leaves(one), jax.tree.leaves(five)))


# ---------------------------------------------------------------- sweeps
def _sweep(tmp_path: Path, family: str, duration: float = 3.98, extra: str = "") -> Path:
    f = tmp_path / "s.toml"
    f.write_text(f"""
trajectories = 4
dt = {DT}
duration = {duration}
dtype = "float64"
{extra}
[family]
name = "file"
{family}

[[group]]
method = "relay"
""")
    return f


def test_a_sweep_reads_its_files_relative_to_itself(tmp_path, csv):
    (tmp_path / "p").mkdir()
    for name in ("b.csv", "a.csv"):
        _someone_elses_csv(tmp_path / "p" / name, T=10 + len(name))
    write_path(read_path(csv), tmp_path / "p" / "c.parquet")
    sw = jaxik.load_sweep(_sweep(tmp_path, 'path = "p/*.csv"'))
    assert sw.families[0].names == ("a.csv", "b.csv")  # a glob's matches, sorted
    sw = jaxik.load_sweep(_sweep(tmp_path, 'path = ["p/c.parquet", "p/b.csv"]\noffset_x = [0, 0.1]'))
    fam = sw.families[0]
    assert fam.names == ("c.parquet", "b.csv") and fam.offset_x == (0.0, 0.1)
    assert repr(fam) == repr(File(path=[str(tmp_path / "p" / "c.parquet"), str(tmp_path / "p" / "b.csv")],
                                  offset_x=(0, 0.1)))
    # The same numbers in another file under the same name: the same family (fingerprint).
    other = tmp_path / "q"
    other.mkdir()
    for name in ("c.parquet", "b.csv"):
        (other / name).write_bytes((tmp_path / "p" / name).read_bytes())
    again = jaxik.load_sweep(_sweep(other, 'path = ["c.parquet", "b.csv"]\noffset_x = [0, 0.1]'))
    assert again.fingerprint() == sw.fingerprint()


@pytest.mark.parametrize("family, match", [
    ('path = "p.csv"\noffset = [0, 1]', r"unknown key 'family.offset' \(did you mean 'offset_[xyz]'\?\)"),
    ('path = "p.csv"\ntime_scale = [0, 1]', r"file.time_scale must lie in \(0.0, inf\]"),
    ('path = "p.csv"\nyaw = 0.1', r"file.yaw must be a \(low, high\) pair"),
    ('offset_x = [0, 1]', r"family: missing key 'path'"),
    ('path = 3', r"family.path = 3: must be a file name, a glob or a non-empty list"),
    ('path = []', r"family.path = \[\]: must be a file name"),
    ('path = "nothing*.csv"', r"nothing\*.csv' matches no file"),
    ('path = "absent.csv"', r"absent.csv: no such path file"),
])
def test_bad_family_keys_are_refused_like_every_sweep_key(tmp_path, csv, family, match):
    (tmp_path / "p.csv").write_bytes(csv.read_bytes())
    with pytest.raises(jaxik.SweepError, match=match) as e:
        jaxik.load_sweep(_sweep(tmp_path, family))
    assert "\n" not in str(e.value)


def test_a_path_longer_than_the_sweep_is_cut_with_a_warning(tmp_path, csv):
    (tmp_path / "p.csv").write_bytes(csv.read_bytes())
    with pytest.warns(jaxik.sweeps.PathLengthWarning, match=r"p.csv: lasts 3.98 s \(× time_scale 1.5: 5.97 s\), "
                      r"longer than the sweep's duration 2 s: its rows stop there \(progress < 1\)"):
        sw = jaxik.load_sweep(_sweep(tmp_path, 'path = "p.csv"\ntime_scale = [1, 1.5]', duration=2.0))
    fam = sw.families[0]
    assert jaxik.paths.family_table(fam, sw.steps, sw.dt, "float64").r.shape[1] == sw.steps + 1


def test_a_run_folders_sweep_reads_its_own_copies(tmp_path, csv):
    (tmp_path / "p.csv").write_bytes(csv.read_bytes())
    sw = jaxik.load_sweep(_sweep(tmp_path, 'path = "p.csv"\noffset_x = [0, 0.1]'))
    run = tmp_path / "run"
    run.mkdir()
    (run / _folder.MARKER).write_text("jaxik run folder")
    (run / "sweep.toml").write_text(sw.source)
    _folder.write_inputs(run, [(pf.name, pf.raw) for pf in sw.families[0].loaded])
    # One number changed in the original: another family, another fingerprint (a resume is refused).
    lines = csv.read_text().splitlines()
    lines[1] = "0.2500001" + lines[1][lines[1].index(","):]  # the first row's x
    (tmp_path / "p.csv").write_text("\n".join(lines) + "\n")
    changed = jaxik.load_sweep(_sweep(tmp_path, 'path = "p.csv"\noffset_x = [0, 0.1]'))
    assert changed.fingerprint() != sw.fingerprint() and changed.families[0] != sw.families[0]
    (tmp_path / "p.csv").unlink()  # the original is gone: the folder's copy is read
    again = jaxik.load_sweep(run / "sweep.toml")
    assert again.families[0].path == (str(run / "inputs" / "0" / "p.csv"),)
    assert again.fingerprint() == sw.fingerprint()


# main: run_sweep.py's main in this process (tests/conftest.py).


@pytest.mark.parametrize("case", ["missing column", "nan", "t not increasing", "not utf-8", "a not unit"])
def test_the_cli_refuses_a_bad_file_in_one_line_before_writing(tmp_path, main, capsys, case):
    _write(tmp_path / "bad.csv", BAD_FILES[case][0])
    out = tmp_path / "out"
    assert main([str(_sweep(tmp_path, 'path = "bad.csv"')), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("run_sweep.py: error: ") and "bad.csv: " in err, err
    assert not out.exists()


# ---------------------------------------------------------------- end to end
def _cli(args, **kw):
    return subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), *args], capture_output=True, text=True,
                          timeout=900, env=dict(os.environ), **kw)


@pytest.mark.e2e
def test_the_cli_exits_2_on_a_bad_file(tmp_path):
    _write(tmp_path / "bad.csv", BAD_FILES["not numeric"][0])
    p = _cli([str(_sweep(tmp_path, 'path = "bad.csv"')), "--out", str(tmp_path / "out")])
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "bad.csv: row 2, column 'z': 'abc' is not a number" in p.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.e2e
def test_a_sweep_of_someone_elses_csv_equals_simulate(tmp_path, csv):
    (tmp_path / "theirs.csv").write_bytes(csv.read_bytes())
    f = tmp_path / "s.toml"
    f.write_text(_sweep(tmp_path, 'path = "theirs.csv"').read_text().replace(
        '[[group]]\nmethod = "relay"', '[[group]]\nmethod = "fixed"\n[[group]]\nmethod = "relay"\n'
        '[[group]]\nmethod = "gradient"'))
    res = jaxik.run_sweep(f, tmp_path / "out", outputs=(), paper=False)
    runs = pd.read_parquet(tmp_path / "out" / "runs.parquet")
    assert len(runs) == 4 * 3 and set(runs["family"]) == {"file"}
    with jax.enable_x64(True):
        traj = read_path(tmp_path / "theirs.csv")
        for i, s in enumerate(res.sweep.build_settings()):
            run = jaxik.simulate(traj, s, steps=int(jaxik.row_steps(res.sweep.families[0], 0, [0], T, DT,
                                                                          hold=res.sweep.hold, dtype="float64")[0]))
            for _, row in runs[runs["setting"] == i].iterrows():
                _same_row(row, run.metrics, rtol=1e-12)


@pytest.mark.e2e
def test_the_mission_sweep_runs_and_its_report_shows_the_paths(tmp_path):
    out = tmp_path / "mission"
    p = _cli([str(ROOT / "sweeps" / "mission.toml"), "--trajectories", "2", "--out", str(out), "--quiet"])
    assert p.returncode == 0, p.stderr[-3000:]
    runs = pd.read_parquet(out / "runs.parquet")
    assert set(runs["family"]) == {"file"} and len(runs) == 2 * 8
    report = (out / "report.md").read_text()
    assert "![Sample paths](figures/paths.png)" in report and (out / "figures" / "paths.png").stat().st_size > 1000
    assert "hull_lawnmower.csv, pipe_follow.csv; grey, as planned" in report
    assert (out / "recording.rrd").stat().st_size > 0
    assert (out / "inputs" / "1" / "pipe_follow.csv").read_bytes() == (
        ROOT / "sweeps" / "paths" / "pipe_follow.csv").read_bytes()
    # inspect replays a perturbed row from the folder's own copies: every integer, boolean and
    # stop column equal (float32: real ones to rounding).
    from jaxik.inspect import inspect_row
    ins = inspect_row(out, 1, 1, oracle=False, fixed=False)
    assert all(isinstance(ins.row[k], (float, np.floating)) for k in ins.differences), ins.differences
