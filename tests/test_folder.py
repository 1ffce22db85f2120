"""The output folder's guarantees (jaxik.runs._folder, _parts, _size) and the strict boundary
checks: names, paths, the OS lock (against a real second process, and after kill -9),
jaxik's marker, the parts manifest under faults, the one-row-per-key check and the size
refusal."""

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import tomllib
import tracemalloc
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

import jaxik
from jaxik.runs import _folder as fo
from jaxik.runs import _parts as pt
from jaxik.runs import _size as sz
from jaxik.runs._sweep import count_settings
from jaxik.core._validate import check_real, check_uint32

ROOT = Path(__file__).resolve().parents[1]
SWEEPS = ROOT / "sweeps"


# ---------------------------------------------------------------- names and paths
@pytest.mark.parametrize("name", ["default", "relay grid 2", "seed_like-v1.5", "Messungen-ü", "x" * 100])
def test_safe_names_pass(name):
    assert fo.check_name(name) == name


@pytest.mark.parametrize("name, why", [
    ("", "empty"), (".", "'.' or '..'"), ("..", "'.' or '..'"), ("../../tmp/evil", "'/'"),
    ("/tmp/evil", "'/'"), ("a/b/c", "'/'"), ("a\\b", "'\\\\'"), ("C:evil", "':'"),
    ("new\nline", "printable"), ("nul\0byte", "printable"), ("esc\x1b[31m", "printable"), ("tab\there", "printable"),
    ("x" * 101, "at most 100 characters, got 101"), ("x" * 300, "got 300"), ("😀" * 60, "at most 200 bytes"),
    ("-rf", "start with"), (".hidden", "start with"), (" lead", "space"), ("trail ", "space"), ("dot.", "end with"),
    ("\ud800", "printable"), (123, "must be a string"), (None, "must be a string"), (["a"], "must be a string"),
])
def test_unsafe_names_are_refused_naming_key_and_value(name, why):
    with pytest.raises(fo.FolderError) as e:
        fo.check_name(name)
    assert isinstance(e.value, ValueError)
    msg = str(e.value)
    assert msg.startswith(f"name = {name!r}: ") and why in msg and "\n" not in msg


def test_default_out_stays_inside_root(tmp_path):
    root = tmp_path / "runs"
    assert fo.default_out("exp", root) == root / "exp"
    assert fo.default_out("exp", root, suffix="-20261216") == root / "exp-20261216"
    with pytest.raises(fo.FolderError, match="name = '../x'"):
        fo.default_out("../x", root)
    with pytest.raises(fo.FolderError, match="name \\+ suffix"):
        fo.default_out("x" * 95, root, suffix="-20261216")
    # A link planted under runs/ cannot lead a run out of it.
    root.mkdir()
    (root / "trap").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(fo.FolderError, match="outside"):
        fo.default_out("trap", root)


def test_check_out_refuses_files_system_trees_and_paths_under_files(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("mine")
    assert fo.check_out(tmp_path / "new" / "deep") == tmp_path / "new" / "deep"
    assert fo.check_out(tmp_path) == tmp_path
    cases = [(f, "is not a folder"), (f / "sub", "is a file"), (f / "a" / "b", "is a file"),
             ("/proc/jaxik", "inside /proc"), ("/proc/self/cwd/x", "inside /proc"), ("/sys/x", "inside /sys"),
             ("/dev/shm/x", "inside /dev"), ("", "non-empty"), ("a\0b", "NUL"), (None, "non-empty"),
             (tmp_path / ("x" * 300), "cannot be used")]
    for path, why in cases:
        with pytest.raises(fo.FolderError) as e:
            fo.check_out(path)
        assert why in str(e.value) and str(e.value).startswith("--out ")
    assert f.read_text() == "mine"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write any folder")
def test_check_out_refuses_an_unwritable_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    with pytest.raises(fo.FolderError, match="not writable"):
        fo.check_out(ro / "run")


# ---------------------------------------------------------------- lock
# The holder loads _folder.py alone (it imports nothing from jaxik), so it starts without JAX.
HOLDER = textwrap.dedent("""
    import importlib.util, sys, time
    spec = importlib.util.spec_from_file_location("_folder", sys.argv[2])
    folder = sys.modules["_folder"] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(folder)
    with folder.lock_folder(sys.argv[1]):
        print("locked", flush=True)
        time.sleep(60)
""")


def test_second_writer_in_the_same_process_is_refused(tmp_path):
    with fo.lock_folder(tmp_path / "run"):
        with pytest.raises(fo.LockedError, match=f"pid {os.getpid()}"):
            with fo.lock_folder(tmp_path / "run"):
                pass
    with fo.lock_folder(tmp_path / "run"):  # released on exit
        pass


def test_lock_held_by_another_process_and_released_by_kill_9(tmp_path):
    out = tmp_path / "run"
    child = subprocess.Popen([sys.executable, "-c", HOLDER, str(out), fo.__file__], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "locked"
        with pytest.raises(fo.LockedError) as e:
            with fo.lock_folder(out):
                pass
        assert f"pid {child.pid}" in str(e.value) and str(out) in str(e.value)
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
        with fo.lock_folder(out):  # the kernel dropped the dead holder's lock
            assert (out / fo.LOCK).read_text().strip() == str(os.getpid())
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


# ---------------------------------------------------------------- marker and --force
def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None for p in sorted(folder.rglob("*"))}


def test_force_and_resume_need_jaxiks_marker(tmp_path):
    assert fo.check_reuse(tmp_path / "missing") == "new"
    (tmp_path / "empty").mkdir()
    assert fo.check_reuse(tmp_path / "empty", force=True) == "new"
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "report.md").write_text("my notes")
    (foreign / "sweep.toml").write_text("name = 'x'")
    (foreign / fo.MARKER).write_text("not jaxik's")  # a marker must be jaxik's own, not just a name
    before = _tree(foreign)
    for kw, why in [({}, "pass --force"), ({"force": True}, "not written by jaxik"),
                    ({"resume": True}, "not a folder written by jaxik"), ({"force": True, "resume": True}, "exclude")]:
        with pytest.raises(fo.FolderError, match=why):
            fo.check_reuse(foreign, **kw)
    assert _tree(foreign) == before  # nothing changed, not even a lock file
    with pytest.raises(fo.FolderError, match="no such folder"):
        fo.check_reuse(tmp_path / "missing", resume=True)
    ours = tmp_path / "ours"
    ours.mkdir()
    fo.write_marker(ours)
    assert fo.is_jaxik_folder(ours) and not fo.is_jaxik_folder(foreign)
    assert fo.check_reuse(ours, force=True) == "replace" and fo.check_reuse(ours, resume=True) == "resume"
    with pytest.raises(fo.FolderError, match="pass --force"):
        fo.check_reuse(ours)


def test_claim_folder_checks_locks_and_marks(tmp_path):
    out = tmp_path / "run"
    with fo.claim_folder(out) as mode:
        assert mode == "new" and fo.is_jaxik_folder(out)
        with pytest.raises(fo.LockedError):
            with fo.claim_folder(out, resume=True):
                pass
        (out / "runs.parquet").write_text("rows")
    with pytest.raises(fo.FolderError, match="pass --force"):  # finished: a plain rerun is refused
        with fo.claim_folder(out):
            pass
    with fo.claim_folder(out, force=True) as mode:
        assert mode == "replace"
    with fo.claim_folder(out, resume=True) as mode:
        assert mode == "resume"
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    with pytest.raises(fo.FolderError, match="not written by jaxik"):
        with fo.claim_folder(foreign, force=True):
            pass
    assert _tree(foreign) == {"notes.txt": b"keep"}
    with pytest.raises(fo.FolderError, match="--resume .*inside /proc"):
        with fo.claim_folder("/proc/run", resume=True):
            pass


# ---------------------------------------------------------------- parts manifest
N_ROWS, CHUNK = 10, 4  # parts of rows 0-3, 4-7, 8-9 for each family


def _write_part(parts: Path, spec: pt.PartSpec, rows=None):
    rows = np.arange(spec.first, spec.last + 1) if rows is None else np.asarray(rows)
    df = pd.DataFrame({"row": rows, "trajectory": rows % 5, "family": spec.family, "setting": rows // 5,
                       "value": np.sin(rows + 0.5 * (spec.family == "spline"))})
    df.to_parquet(parts / spec.name, index=False)


@pytest.fixture
def parts(tmp_path):
    d = tmp_path / "parts"
    d.mkdir()
    specs = pt.expected_parts(["seed_like", "spline"], N_ROWS, CHUNK)
    for s in specs:
        _write_part(d, s)
        pt.record_part(d, s)
    return d, specs


def test_expected_parts_follow_the_plan():
    specs = pt.expected_parts(["seed_like", "spline"], N_ROWS, CHUNK)
    assert [(s.name, s.first, s.last, s.rows) for s in specs[:3]] == [
        ("seed_like-00000.parquet", 0, 3, 4), ("seed_like-00001.parquet", 4, 7, 4), ("seed_like-00002.parquet", 8, 9, 2)]
    assert [s.family for s in specs] == ["seed_like"] * 3 + ["spline"] * 3


def test_intact_parts_verify(parts):
    d, specs = parts
    good, bad = pt.verify_parts(d, specs)
    assert good == specs and bad == []
    entry = __import__("json").loads((d / pt.MANIFEST / f"{specs[4].name}.json").read_text())
    assert entry["chunk"] == 1 and entry["family"] == "spline" and (entry["first"], entry["last"], entry["rows"]) == (4, 7, 4)
    assert entry["sha256"] == pt.file_sha256(d / specs[4].name) and len(entry["sha256"]) == 64


def _only_bad(d, specs):
    good, bad = pt.verify_parts(d, specs)
    assert len(good) + len(bad) == len(specs)
    return {s.name: why for s, why in bad}


def test_faulty_parts_are_named_with_the_reason(parts):
    d, specs = parts
    p = [d / s.name for s in specs]
    data = p[0].read_bytes()
    p[0].write_bytes(data[: len(data) // 2])  # truncated
    p[1].write_bytes(b"")  # empty
    shutil.copy(p[3], p[2])  # a copied part, manifest untouched
    flipped = bytearray(p[4].read_bytes())
    flipped[len(flipped) // 2] ^= 0xFF  # same size, one byte changed
    p[4].write_bytes(bytes(flipped))
    p[5].unlink()  # missing
    bad = _only_bad(d, specs)
    assert set(bad) == {specs[i].name for i in (0, 1, 2, 4, 5)}
    assert bad[specs[4].name] == "content hash differs from the manifest (changed or copied)"
    assert "truncated" in bad[specs[0].name] and f"{len(data) // 2} bytes" in bad[specs[0].name]
    assert bad[specs[1].name] == "empty file"
    assert "truncated or replaced" in bad[specs[2].name] or "hash differs" in bad[specs[2].name]
    assert bad[specs[5].name] == "missing"


def test_a_part_copied_with_its_manifest_entry_is_caught(parts):
    d, specs = parts
    shutil.copy(d / specs[0].name, d / specs[1].name)
    shutil.copy(d / pt.MANIFEST / f"{specs[0].name}.json", d / pt.MANIFEST / f"{specs[1].name}.json")
    bad = _only_bad(d, specs)
    assert list(bad) == [specs[1].name]
    assert "does not match the plan" in bad[specs[1].name] and "chunk 0 (expected 1)" in bad[specs[1].name]


def test_parts_with_wrong_ids_or_family_are_caught_even_if_recorded(parts):
    # A writer bug (not a user's copy): the manifest is consistent but the content is not.
    d, specs = parts
    _write_part(d, specs[1], rows=[4, 5, 5, 7])  # duplicated row, one missing
    pt.record_part(d, specs[1])
    wrong = pt.PartSpec(specs[2].name, "spline", 2, 8, 9)
    _write_part(d, wrong)
    pt.record_part(d, specs[2])
    (d / specs[3].name).write_bytes(b"PAR1 not really parquet PAR1")
    pt.record_part(d, specs[3])
    (d / pt.MANIFEST / f"{specs[4].name}.json").unlink()  # the process died between part and entry
    (d / pt.MANIFEST / f"{specs[5].name}.json").write_text("{not json")
    bad = _only_bad(d, specs)
    assert set(bad) == {s.name for s in specs[1:]}
    assert "ids 4..7" in bad[specs[1].name] and "once each" in bad[specs[1].name]
    assert "holds family ['spline'], expected 'seed_like'" == bad[specs[2].name]
    assert bad[specs[3].name].startswith("unreadable parquet")
    assert "not in the manifest" in bad[specs[4].name]
    assert bad[specs[5].name] == "unreadable manifest entry"
    for s in specs[1:]:
        pt.forget_part(d, s)
        assert not (d / s.name).exists() and not (d / pt.MANIFEST / f"{s.name}.json").exists()
    assert not list(d.glob("*.tmp")) and not list((d / pt.MANIFEST).glob("*.tmp"))


# ---------------------------------------------------------------- one row per key
def _runs(families=("seed_like", "spline"), n_set=3, n_traj=4):
    f, s, t = np.meshgrid(np.arange(len(families)), np.arange(n_set), np.arange(n_traj), indexing="ij")
    return pd.DataFrame({"family": np.asarray(families, object)[f.ravel()], "setting": s.ravel(), "trajectory": t.ravel()})


def _count(table, families=("seed_like", "spline"), n_set=3, n_traj=4):
    """The rows of a whole table through one RowCheck (DataFrame or Arrow table)."""
    col = (lambda k: table.column(k).to_numpy(zero_copy_only=False)) if isinstance(table, pa.Table) \
        else (lambda k: table[k].to_numpy())
    check = pt.RowCheck(list(families), n_set, n_traj)
    check.add(col("family"), col("setting"), col("trajectory"))
    return check.finish()


def test_unique_rows_accepts_exactly_one_row_per_key():
    runs = _runs()
    assert _count(runs) == 24
    assert _count(pa.Table.from_pandas(runs.sample(frac=1, random_state=0))) == 24
    check = pt.RowCheck(["seed_like", "spline"], 3, 4)  # streamed part by part, as a merge does
    for part in np.array_split(np.arange(24), 5):
        sub = runs.iloc[part]
        check.add(sub["family"], sub["setting"], sub["trajectory"])
    assert check.finish() == 24


@pytest.mark.parametrize("edit, why", [
    (lambda r: pd.concat([r, r.iloc[[7]]]), "row (family 'seed_like', setting 1, trajectory 3) appears more than once"),
    (lambda r: r.drop(index=13), "1 row(s) missing, e.g. (family 'spline', setting 0, trajectory 1)"),
    (lambda r: r.assign(setting=r["setting"].where(r.index != 0, 3)), "setting 3 outside [0, 3)"),
    (lambda r: r.assign(trajectory=r["trajectory"].where(r.index != 0, -1)), "trajectory -1 outside [0, 4)"),
    (lambda r: r.assign(family=r["family"].where(r.index != 0, "paper")), "unexpected family 'paper'"),
])
def test_unique_rows_refuses_duplicates_gaps_and_strays(edit, why):
    with pytest.raises(fo.FolderError) as e:
        _count(edit(_runs()))
    assert why in str(e.value)


# ---------------------------------------------------------------- size
def test_estimate_refuses_runaway_sizes_before_allocating():
    est = sz.estimate(1000, 6, 3001, "float32", n_families=2)
    assert (est.rows, est.settings, est.steps) == (12000, 6, 3001)
    assert est.memory_bytes == sz.BASE_BYTES + 12000 * sz.ROW_BYTES + 6 * sz.SETTING_BYTES
    assert est.seconds == pytest.approx(12000 * 3001 / 2.66e6)
    assert sz.check_size(est, memory=8 * 2**30) is est
    with pytest.raises(sz.SizeError, match=r"trajectories = 1,000,000,000,000: at most 2,147,483,647"):
        sz.check_size(sz.estimate(10**12, 1, 3001), n_trajectories=10**12, max_rows=10**15)
    with pytest.raises(sz.SizeError) as e:
        sz.check_size(sz.estimate(256, 10**9, 3001), memory=16 * 2**30)
    msg = str(e.value)
    assert "256,000,000,000 rows (1,000,000,000 settings)" in msg and "16 GB available" in msg and "--max-rows" in msg
    with pytest.raises(sz.SizeError, match=r"--max-rows 10,000: 12,000 rows"):
        sz.check_size(est, max_rows=10_000)
    assert sz.check_size(sz.estimate(10**6, 100, 10), max_rows=10**8).rows == 10**8  # the user raised the limit
    free = sz.available_memory()
    assert free is None or 2**20 < free < 2**50


def test_count_settings_matches_the_parser_without_expanding():
    for f in sorted(SWEEPS.glob("*.toml")):
        doc = tomllib.loads(f.read_text())
        assert count_settings(doc) == len(jaxik.load_sweep(f).settings), f.name
    huge = tomllib.loads("[random]\ndq7 = {low = 0.01, high = 0.1, count = 1_000_000_000}\n"
                         "[grid]\nJ_th = [0.8, 0.9]\n")
    assert count_settings(huge) == 2 * 10**9
    groups = tomllib.loads("[[group]]\nmethod = 'fixed'\n[[group]]\n[group.grid]\nJ_th = [0.8, 0.9, 0.95]\n"
                           "q7_dot = [0.1, 0.2]\n[group.random]\ndq7 = {low = 0.01, high = 0.1, count = 5}\n")
    assert count_settings(groups) == 1 + 3 * 2 * 5


def test_setting_bytes_bounds_the_measured_cost_of_a_setting():
    grid = ", ".join(f"{0.5 + i / 1000:.3f}" for i in range(100))
    text = f"trajectories = 2\nsteps = 10\n[grid]\nJ_th = [{grid}]\nq7_dot = [0.1, 0.2, 0.3, 0.4, 0.5]\n"
    from jaxik.batch._batch import stack_settings

    tracemalloc.start()
    try:
        sw = jaxik.parse_sweep(text)
        table = stack_settings(sw.build_settings())
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert np.shape(table.gen.J_th) == (500,)
    assert 200 < peak / 500 < sz.SETTING_BYTES


# ---------------------------------------------------------------- strict boundary checks
@pytest.mark.parametrize("value, why", [
    ("1.0", "the string '1.0'"), (None, "got None"), (True, "the boolean True"), (1 + 2j, "complex number"),
    (np.array([1, 2j]), "complex numbers"), (np.array([True]), "booleans"), (["1", "2"], "strings"),
    ({"a": 1}, "got dict"), ([[1, 2], [3]], "must be a real number or array"),
])
def test_check_real_refuses_what_is_not_a_real_number(value, why):
    with pytest.raises(ValueError) as e:
        check_real("Settings.tool_speed", value)
    assert str(e.value).startswith("Settings.tool_speed must") and why in str(e.value)


def test_check_real_passes_numbers_and_placeholders():
    assert check_real("x", 3).dtype.kind == "i" and check_real("x", [0.5, 1.0]).shape == (2,)
    assert check_real("x", None, allow_none=True) is None
    import jax

    assert check_real("x", jax.ShapeDtypeStruct((3,), np.float32)) is None


@pytest.mark.parametrize("value", [-1, 2**32, 2**70, 1.0, True, "3", None, [1, -2], np.array([2**32]),
                                   np.array([1.5]), [True, 1], np.array([-1], np.int8)])
def test_check_uint32_refuses_values_that_would_wrap(value):
    with pytest.raises(ValueError, match=r"^seed must (lie in|be an integer in|hold integers in) \[0, 2\*\*32\)"):
        check_uint32("seed", value)


def test_check_uint32_keeps_valid_ids():
    assert check_uint32("ids", 2**32 - 1) == 2**32 - 1
    np.testing.assert_array_equal(check_uint32("ids", np.array([0, 2**32 - 1], np.uint32)), [0, 2**32 - 1])
    np.testing.assert_array_equal(check_uint32("ids", [3, 1, 2]), [3, 1, 2])


def _traj(**kw):
    t = np.linspace(0.0, 1.0, 5)
    r = np.stack([t, np.zeros(5), np.zeros(5)], -1)
    a = np.tile([0.0, 0.0, 1.0], (5, 1))
    b = np.tile([1.0, 0.0, 0.0], (5, 1))
    return jaxik.Trajectory(**{"t": t, "r": r, "a": a, "b": b, "s": t.copy(), **kw})


@pytest.mark.parametrize("field, value, why", [
    ("t", "0 1 2", "Trajectory.t must be a real number or array, got the string"),
    ("r", None, "Trajectory.r must be a real number or array, got None"),
    ("a", np.tile([0.0, 0.0, 1.0 + 0j], (5, 1)), "Trajectory.a must hold real numbers, got complex"),
    ("b", np.ones((5, 3), bool), "Trajectory.b must hold real numbers, got booleans"),
    ("s", np.array([0.0, 0.2, 0.1, 0.3, 0.4]), "Trajectory.s must be non-decreasing, got 0.2 then 0.1 at index 1"),
    ("s", ["0"] * 5, "Trajectory.s must hold real numbers, got strings"),
])
def test_trajectory_refuses_non_numbers_and_a_decreasing_s(field, value, why):
    with pytest.raises(ValueError) as e:
        _traj(**{field: value})
    assert why in str(e.value)


def test_trajectory_still_rebuilds_under_jax_transforms():
    import jax

    tr = _traj()
    assert jax.jit(lambda x: x)(tr).s.shape == (5,)
    assert jax.eval_shape(lambda x: x, tr).r.shape == (5, 3)
    two = jax.tree.map(lambda x: np.stack([x, x]), tr)
    assert jax.vmap(lambda x: x.r.sum())(two).shape == (2,)
    assert _traj(s=None).arc_length.shape == (5,)


# ---------------------------------------------------------------- library strictness (issue 10, item 9)
from jaxik.core._params import ArmParams, DriveParams, GeneratorParams, MetricParams  # noqa: E402


@pytest.mark.parametrize("cls, field", [(ArmParams, "L2"), (ArmParams, "q_max"), (GeneratorParams, "J_th"),
                                        (DriveParams, "v7_max"), (MetricParams, "jump_speed"),
                                        (jaxik.Settings, "tool_speed")])
@pytest.mark.parametrize("value, why", [("0.5", "got the string '0.5'"), (None, "got None"),
                                        (0.5 + 0j, "got the complex number (0.5+0j)"), (True, "got the boolean True"),
                                        (["0.5"] * 6, "must hold real numbers, got strings")])
def test_parameter_classes_refuse_what_is_not_a_real_number(cls, field, value, why):
    with pytest.raises(ValueError) as e:
        cls(**{field: value})
    msg = str(e.value)
    assert msg.startswith(f"{cls.__name__}.{field} must ") and why in msg, msg


def test_parameter_classes_keep_numbers_and_rebuild_under_jax_transforms():
    import jax

    st = jaxik.Settings(arm=ArmParams(L2=np.float32(0.7), q_max=np.full(6, 1.5)), tool_speed=1)
    assert float(st.tool_speed) == 1.0 and float(st.arm.L2) == pytest.approx(0.7)
    assert jax.jit(lambda s: s)(st).tool_speed == 1
    assert jax.eval_shape(lambda s: s, st).arm.q_max.shape == (6,)
    two = jaxik.stack_settings([st, jaxik.Settings()])
    assert jax.vmap(lambda s: s.arm.L2 + s.tool_speed)(two).shape == (2,)
    with pytest.raises(ValueError, match=r"GeneratorParams.indicators must be a boolean mask .* got 'J1'"):
        GeneratorParams(indicators="J1")
    with pytest.raises(ValueError, match=r"ArmParams.L2 must lie in \(0.0, inf\], got 0.0"):  # just outside
        ArmParams(L2=0.0)
    assert float(ArmParams(L2=1e-9).L2) == 1e-9  # just inside


@pytest.mark.parametrize("call, why", [
    (lambda: jaxik.run_batch("seed_like", 2, seed=-1, steps=5), "seed = -1: out of range, must lie in [0, 4294967296)"),
    (lambda: jaxik.run_batch("seed_like", 2, seed=2**32, steps=5), "seed = 4294967296: out of range, must lie in [0, 4294967296)"),
    (lambda: jaxik.run_batch("seed_like", 2, seed=1.0, steps=5), "seed = 1.0: must be an integer"),
    (lambda: next(jaxik.iter_batch("seed_like", 2, seed=True, steps=5)), "seed = True: must be an integer"),
    (lambda: jaxik.run_batch("seed_like", 2**31, steps=5), "n_paths = 2147483648: out of range, must lie in [1, 2147483647]"),
    (lambda: jaxik.sample_paths("seed_like", 0, [1, 2**32 + 1], 5, 0.01), "ids must lie in [0, 2**32), got 4294967297"),
    (lambda: jaxik.sample_paths("seed_like", 0, [-1], 5, 0.01), "ids must lie in [0, 2**32), got -1"),
    (lambda: jaxik.sample_paths("seed_like", 0, [1.5], 5, 0.01), "ids must hold integers in [0, 2**32), got dtype"),
    (lambda: jaxik.paths.sample_family("seed_like", 2**32, [0]), "seed = 4294967296: out of range, must lie in [0, 4294967296)"),
])
def test_batch_entry_points_check_seed_and_ids(call, why):
    with pytest.raises(ValueError) as e:
        call()
    assert why in str(e.value), str(e.value)


def test_ids_just_inside_uint32_are_their_own_paths():
    import jax

    paths = jaxik.paths.sample_family("seed_like", 2**32 - 1, [2**32 - 1, 0])  # the largest seed and id
    first = np.asarray(jax.tree.leaves(paths)[0])
    assert first.shape[0] == 2 and not np.array_equal(first[0], first[1])


# ---------------------------------------------------------------- issue 17: links and the file inspect writes
def test_check_no_links_finds_a_link_at_any_name_a_run_writes(tmp_path):
    out = tmp_path / "run"
    (out / "parts" / "manifest").mkdir(parents=True)
    (out / "notes.txt").write_text("x")
    fo.check_no_links(out)
    (out / "notes.txt.link").symlink_to(out / "notes.txt")  # a name no run writes: left alone
    fo.check_no_links(out)
    for rel in ("meta.json", "parts/manifest/a.json", "figures"):
        (out / rel).symlink_to(tmp_path)
        with pytest.raises(fo.FolderError, match=f"^{out / rel}: is a symbolic link .to {tmp_path}.; jaxik never"):
            fo.check_no_links(out)
        (out / rel).unlink()
    assert not fo.is_resumable(out)
    (out / "meta.json").write_text("{}")
    assert fo.is_resumable(out)


def test_check_out_file(tmp_path):
    assert fo.check_out_file(tmp_path / "a" / "b.rrd") == tmp_path / "a" / "b.rrd"
    (tmp_path / "link.rrd").symlink_to(tmp_path / "elsewhere.rrd")
    (tmp_path / "file").write_text("x")
    for path, why in [(tmp_path, "is a folder"), ("/proc/x.rrd", "inside /proc"), ("/sys/x/y.rrd", "inside /sys"),
                      (tmp_path / ("x" * 256), "more than the"), (tmp_path / "link.rrd", "is a symbolic link"),
                      (tmp_path / "file" / "x.rrd", "exists and is not a folder"), ("", "non-empty")]:
        with pytest.raises(fo.FolderError, match=why):
            fo.check_out_file(path)
