"""Fault tests of a sweep's output folder (issue 10): damaged parts on resume, a second
writer, kill -9 during the merge, --force on a foreign folder, hostile names.

One tiny sweep (4 trajectories × 3 settings, 40 steps, two chunks of 9 and 3 rows) is run once into a
reference folder; each test works on a copy and compares with it. The CLI is called
in-process (``run_sweep.main``) where no second process is needed; the two real
processes are a lock holder that loads only ``jaxik/runs/_folder.py`` and the run killed
during its merge.
"""

from __future__ import annotations

import errno
import hashlib
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest

import jaxik
from jaxik.runs import _folder, _parts
from jaxik.runs import _orchestrate as R

ROOT = Path(__file__).resolve().parents[1]

# One method (one kernel to compile), the shape of tests/test_schema.py's sweep (40 steps
# at dt 0.02, tiles of 10 rows on 2 devices): the suite compiles it once.
SWEEP = """
name = "faults"
seed = 3
trajectories = 4
dt = 0.02
steps = 40
chunk_size = 9
worst = 1
method = "fixed"

[family]
name = "seed_like"

[grid]
tool_speed = [0.2, 0.3, 0.4]
"""
PART0, PART1 = "seed_like-00000.parquet", "seed_like-00001.parquet"
QUICK = dict(outputs=(), paper=False)


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    f = tmp_path_factory.mktemp("faults") / "faults.toml"
    f.write_text(SWEEP)
    return f


@pytest.fixture(scope="module")
def reference(sweep_file):
    """The uninterrupted run: its folder and its runs.parquet bytes."""
    out = sweep_file.parent / "ref"
    res = jaxik.run_sweep(sweep_file, out, **QUICK)
    assert len(res.runs) == 12 and res.stats["computed_chunks"] == 2
    return out, (out / "runs.parquet").read_bytes()


@pytest.fixture
def copy(reference, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(reference[0], out)
    return out


@pytest.fixture(scope="module")
def cli():
    spec = importlib.util.spec_from_file_location("run_sweep_cli", ROOT / "run_sweep.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _main(cli, monkeypatch, capsys, *args):
    monkeypatch.setenv("JAXIK_CACHE", "off")  # the in-process CLI must not change the session's JAX config
    rc = cli.main([*map(str, args), "--quiet", "--no-report", "--no-recording"])
    return rc, capsys.readouterr().err


def snapshot(folder: Path) -> dict:
    """Every file under ``folder`` with its bytes' hash and mtime: what "nothing changes" means."""
    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_every_part_is_recorded_in_the_manifest(reference):
    out, _ = reference
    for name, rows, first, last in ((PART0, 9, 0, 8), (PART1, 3, 9, 11)):
        entry = json.loads((out / "parts" / "manifest" / f"{name}.json").read_text())
        assert (entry["chunk"], entry["rows"], entry["first"], entry["last"]) == (int(name[-13:-8]), rows, first, last)
        assert entry["sha256"] == _parts.file_sha256(out / "parts" / name)
    assert _folder.is_jaxik_folder(out)


@pytest.mark.parametrize("damage, why", [
    (lambda p: os.truncate(p / PART1, 1000), "truncated or replaced: 1000 bytes"),
    (lambda p: (p / PART1).write_bytes(b""), "empty file"),
    # a copied part (another size) and one copied with its manifest entry
    (lambda p: shutil.copyfile(p / PART0, p / PART1), r"truncated or replaced: \d+ bytes, the manifest recorded \d+"),
    (lambda p: (shutil.copyfile(p / PART0, p / PART1),
                shutil.copyfile(p / "manifest" / f"{PART0}.json", p / "manifest" / f"{PART1}.json")),
     "manifest entry does not match the plan"),
])
def test_a_damaged_part_is_recomputed_with_a_warning(reference, copy, damage, why):
    damage(copy / "parts")
    (copy / "runs.parquet").unlink()
    with pytest.warns(R.PartWarning, match=rf"1 part\(s\) failed verification.*{PART1} \({why}"):
        res = jaxik.run_sweep(copy / "sweep.toml", copy, resume=True, **QUICK)
    assert res.stats["computed_chunks"] == 1  # only the damaged part
    assert (copy / "runs.parquet").read_bytes() == reference[1]
    pd.testing.assert_frame_equal(pd.read_parquet(copy / "runs.parquet"), pd.read_parquet(reference[0] / "runs.parquet"))


def test_the_cli_warns_in_one_line_naming_the_part(copy, cli, monkeypatch, capsys):
    os.truncate(copy / "parts" / PART0, 10)
    rc, err = _main(cli, monkeypatch, capsys, copy / "sweep.toml", "--resume", copy)
    assert rc == 0
    lines = [line for line in err.splitlines() if "warning" in line]
    assert len(lines) == 1 and lines[0].startswith("run_sweep.py: warning: ") and PART0 in lines[0]


def test_a_second_writer_is_refused_and_nothing_changes(copy, cli, monkeypatch, capsys):
    # The first writer: another process holding the folder's lock with jaxik's own code.
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import importlib.util, sys
        spec = importlib.util.spec_from_file_location("f", {str(ROOT / "jaxik" / "runs" / "_folder.py")!r})
        f = sys.modules["f"] = importlib.util.module_from_spec(spec); spec.loader.exec_module(f)
        with f.lock_folder({str(copy)!r}):
            print("locked", flush=True)
            sys.stdin.read()
    """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = snapshot(copy)
        for args in (("--resume", copy), ("--out", copy, "--force")):
            rc, err = _main(cli, monkeypatch, capsys, copy / "sweep.toml", *args)
            assert rc == 2, err
            assert err.count("\n") == 1 and f"another jaxik run (pid {holder.pid}) is writing this folder" in err
        with pytest.raises(_folder.LockedError):
            jaxik.run_sweep(copy / "sweep.toml", copy, resume=True, **QUICK)
        assert snapshot(copy) == before
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)


def test_kill_9_during_the_merge_then_resume_gives_the_uninterrupted_result(reference, copy):
    (copy / "runs.parquet").unlink()
    # The run dies by SIGKILL while the merge has written the first part of the table.
    script = textwrap.dedent(f"""
        import os, signal
        import jaxik
        from jaxik.runs import _parts
        add = _parts.RowCheck.add
        calls = []
        def dying_add(self, *a):
            calls.append(1)
            if len(calls) == 2:
                os.kill(os.getpid(), signal.SIGKILL)
            return add(self, *a)
        _parts.RowCheck.add = dying_add
        jaxik.run_sweep({str(copy / "sweep.toml")!r}, {str(copy)!r}, resume=True, outputs=(),
                        paper=False)
    """)
    p = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
    assert (copy / "runs.parquet.tmp").is_file() and not (copy / "runs.parquet").exists()
    # The kernel released the dead run's lock: resume at once.
    res = jaxik.run_sweep(copy / "sweep.toml", copy, resume=True, **QUICK)
    assert res.stats["computed_chunks"] == 0
    assert (copy / "runs.parquet").read_bytes() == reference[1]
    assert not (copy / "runs.parquet.tmp").exists()


def test_force_on_a_foreign_folder_is_refused_byte_identical(tmp_path, sweep_file, cli, monkeypatch, capsys):
    mine = tmp_path / "mine"
    (mine / "parts").mkdir(parents=True)
    (mine / "report.md").write_text("# my own report\n")
    (mine / "sweep.toml").write_text("my notes\n")
    (mine / "parts" / PART0).write_bytes(b"not jaxik's")
    before = snapshot(mine)
    rc, err = _main(cli, monkeypatch, capsys, sweep_file, "--out", mine, "--force")
    assert rc == 2 and err.count("\n") == 1
    assert f"--force {mine}: the folder was not written by jaxik (no .jaxik-run marker)" in err
    with pytest.raises(_folder.FolderError, match="not written by jaxik"):
        jaxik.run_sweep(sweep_file, mine, force=True, **QUICK)
    assert snapshot(mine) == before and not (mine / _folder.LOCK).exists()


def test_force_replaces_a_jaxik_folder_and_only_its_own_outputs(reference, copy):
    (copy / "notes.txt").write_text("kept\n")
    (copy / "parts" / "stray.parquet").write_bytes(b"x")
    res = jaxik.run_sweep(copy / "sweep.toml", copy, force=True, **QUICK)
    assert res.stats["computed_chunks"] == 2
    assert (copy / "runs.parquet").read_bytes() == reference[1]
    assert (copy / "notes.txt").read_text() == "kept\n" and not (copy / "parts" / "stray.parquet").exists()


@pytest.mark.parametrize("edit, why", [
    (lambda d: (d / "meta.json").write_text("{not json"), "meta.json cannot be read: not valid JSON"),
    (lambda d: (d / "meta.json").write_text("[1, 2]"), "meta.json holds no sweep fingerprint"),
    (lambda d: (d / "meta.json").unlink(), "no meta.json"),
    (lambda d: (d / "meta.json").write_text(json.dumps({"fingerprint": "0123456789abcdef"})),
     "written by a different sweep (fingerprint 0123456789abcdef"),
    (lambda d: shutil.rmtree(d / "parts"), "no parts/ folder"),
    (lambda d: (d / _folder.MARKER).unlink(), "no .jaxik-run marker"),
])
def test_resume_refuses_a_broken_or_foreign_folder(copy, cli, monkeypatch, capsys, edit, why):
    edit(copy)
    before = snapshot(copy)
    rc, err = _main(cli, monkeypatch, capsys, copy / "sweep.toml", "--resume", copy)
    assert rc == 2 and err.count("\n") == 1 and why in err, err
    assert snapshot(copy) == before


def test_the_merge_refuses_duplicate_rows_before_writing(copy):
    """A part whose ids verify but whose setting column repeats another part's rows."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    sweep = jaxik.load_sweep(copy / "sweep.toml")
    parts = copy / "parts"
    t = pq.read_table(parts / PART1)
    t = t.set_column(t.schema.get_field_index("setting"), "setting", pa.array([0] * len(t), t.schema.field("setting").type))
    pq.write_table(t, parts / PART1)
    _parts.record_part(parts, _parts.expected_parts(["seed_like"], 12, 9)[1])  # the manifest agrees
    before = (copy / "runs.parquet").read_bytes()
    with pytest.raises(R.RunError, match=r"runs table: row \(family 'seed_like', setting 0, trajectory \d\) appears "
                                         r"more than once; runs.parquet was not written"):
        R.merge(copy, sweep)
    assert (copy / "runs.parquet").read_bytes() == before and not (copy / "runs.parquet.tmp").exists()


@pytest.mark.parametrize("name", ["../../evil", "/tmp/jaxik-evil", "a/b/c", "new\\nline", "x" * 300, "..", ".hidden"])
def test_a_hostile_name_without_out_never_writes_outside_runs(tmp_path, cli, monkeypatch, capsys, name):
    work = tmp_path / "a" / "b" / "work"
    work.mkdir(parents=True)
    f = work / "s.toml"
    f.write_text(SWEEP.replace('name = "faults"', f'name = "{name}"'))
    monkeypatch.chdir(work)
    rc, err = _main(cli, monkeypatch, capsys, f)
    assert rc == 2 and err.count("\n") == 1 and f"{f}: name = " in err, err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a", "b", "s.toml", "work"]
    assert not Path("/tmp/jaxik-evil").exists()


def test_a_safe_name_without_out_lands_in_runs(tmp_path, sweep_file, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = jaxik.run_sweep(sweep_file, **QUICK)
    assert res.out.parent == (tmp_path / "runs").resolve() and res.out.name.startswith("faults-")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]


def test_size_is_refused_before_the_folder_exists(tmp_path, sweep_file, cli, monkeypatch, capsys):
    rc, err = _main(cli, monkeypatch, capsys, sweep_file, "--out", tmp_path / "big", "--max-rows", 11)
    assert rc == 2 and "too large for --max-rows 11: 12 rows (3 settings) × 40 steps" in err
    assert not (tmp_path / "big").exists()
    res = jaxik.run_sweep(sweep_file, tmp_path / "fits", max_rows=12, **QUICK)  # just inside the limit
    assert len(res.runs) == 12


def test_resume_dir_alone_completes_a_moved_folder_from_its_own_sweep(reference, tmp_path, cli, monkeypatch,
                                                                      capsys):
    # A folder written with an override (--trajectories), moved away from its sweep file:
    # --resume DIR alone reads DIR/sweep.toml and the overrides meta.json recorded.
    first = tmp_path / "first"
    res = jaxik.run_sweep(jaxik.load_sweep(reference[0] / "sweep.toml", {"trajectories": 3}), first, **QUICK)
    assert len(res.runs) == 9
    whole = (first / "runs.parquet").read_bytes()
    moved = tmp_path / "elsewhere" / "moved"
    moved.parent.mkdir()
    shutil.move(first, moved)
    (moved / "runs.parquet").unlink()
    (moved / "parts" / PART0).unlink()  # an interrupted run: one part missing
    rc, err = _main(cli, monkeypatch, capsys, "--resume", moved)
    assert rc == 0, err
    assert (moved / "runs.parquet").read_bytes() == whole
    # A different sweep file beside it is refused, naming both files and the key that differs.
    other = tmp_path / "other.toml"
    other.write_text(SWEEP.replace("seed = 3", "seed = 4"))
    rc, err = _main(cli, monkeypatch, capsys, other, "--resume", moved)
    assert rc == 2 and err.count("\n") == 1
    assert f"{moved / 'sweep.toml'} is not {other}" in err and "seed differs: 3 in the folder, 4 here" in err


# ---------------------------------------------------------------- issue 17: links, full disks, next steps
def tree(folder: Path) -> dict:
    """Every entry under ``folder`` without following a link: a link by its target, a file by its bytes."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for n in dirs + files:
            p = Path(root) / n
            rel = str(p.relative_to(folder))
            out[rel] = ("link", os.readlink(p)) if p.is_symlink() else \
                ("dir",) if p.is_dir() else (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
    return out


@pytest.fixture
def victim(tmp_path):
    """A user's folder outside the run folder, which no planted link may let jaxik change."""
    v = tmp_path / "victim"
    v.mkdir()
    (v / "precious.txt").write_text("the user's file\n")
    (v / "seed_like-00000.parquet").write_bytes(b"the user's bytes")
    return v


def _plant(copy: Path, victim: Path, where: str) -> Path:
    if where in ("figures", "parts"):  # a folder jaxik writes and clears
        shutil.rmtree(copy / where, ignore_errors=True)
        (copy / where).symlink_to(victim, target_is_directory=True)
        return copy / where
    link = copy / where
    link.unlink(missing_ok=True)
    link.symlink_to(victim / "precious.txt")
    return link


@pytest.mark.parametrize("where", ["figures", "parts", _folder.LOCK, "summary.csv", "parts/manifest/x.json"])
@pytest.mark.parametrize("mode", ["force", "resume"])
def test_a_planted_link_is_refused_before_anything_changes(copy, victim, where, mode):
    link = _plant(copy, victim, where)
    before, theirs = tree(copy), tree(victim)
    with pytest.raises(_folder.FolderError) as e:
        jaxik.run_sweep(copy / "sweep.toml", copy, **{mode: True}, **QUICK)
    assert str(e.value).startswith(f"{link}: is a symbolic link") and "\n" not in str(e.value)
    assert tree(copy) == before and tree(victim) == theirs  # a refused --force changes nothing


def test_a_folder_holding_only_a_lock_link_is_not_empty(tmp_path, sweep_file, victim, cli, monkeypatch, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / _folder.LOCK).symlink_to(victim / "precious.txt")
    rc, err = _main(cli, monkeypatch, capsys, sweep_file, "--out", out)
    assert rc == 2 and err.count("\n") == 1 and f"{out / _folder.LOCK}: is a symbolic link" in err
    assert (victim / "precious.txt").read_text() == "the user's file\n" and sorted(os.listdir(out)) == [_folder.LOCK]
    with pytest.raises(_folder.FolderError, match="is a symbolic link"):  # never opened through, even unchecked
        with _folder.lock_folder(out):
            pass
    with pytest.raises(_folder.FolderError, match="is a symbolic link"):
        _folder.write_file(out / _folder.LOCK, "x")
    assert (victim / "precious.txt").read_text() == "the user's file\n"


def test_a_folder_with_only_the_marker_and_lock_says_start_it_again(tmp_path, sweep_file, cli, monkeypatch, capsys):
    out = tmp_path / "died"  # what a run leaves when it dies right after claiming its folder
    with _folder.lock_folder(out):
        _folder.write_marker(out)
    rc, err = _main(cli, monkeypatch, capsys, sweep_file, "--out", out)
    assert rc == 2 and "pass --force to start this jaxik run again" in err and "--resume" not in err, err
    rc, err = _main(cli, monkeypatch, capsys, "--resume", out)  # without the sweep file: the folder's own
    assert rc == 2 and f"start it again with --out {out} --force" in err, err
    rc, err = _main(cli, monkeypatch, capsys, sweep_file, "--resume", out)
    assert rc == 2 and f"start it again with --out {out} --force" in err, err
    rc, err = _main(cli, monkeypatch, capsys, sweep_file, "--out", out, "--force")  # the advice works
    assert rc == 0, err


def test_the_default_folder_through_a_link_into_sys_names_no_flag(tmp_path, sweep_file, cli, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").symlink_to("/sys", target_is_directory=True)
    rc, err = _main(cli, monkeypatch, capsys, sweep_file)
    assert rc == 2 and err.count("\n") == 1 and "inside /sys" in err and "the default output folder" in err
    assert "--out" not in err, err


def _no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_at_the_lock_is_one_line_and_resume_completes(reference, copy, monkeypatch):
    (copy / "runs.parquet").unlink()
    monkeypatch.setattr(os, "pwrite", _no_space)
    with pytest.raises(_folder.FolderError) as e:
        jaxik.run_sweep(copy / "sweep.toml", copy, resume=True, **QUICK)
    msg = str(e.value)
    assert msg.startswith(f"{copy / _folder.LOCK}: cannot write the lock file (No space left on device)")
    assert f"--resume {copy} completes the run" in msg and "\n" not in msg
    monkeypatch.undo()
    res = jaxik.run_sweep(copy / "sweep.toml", copy, resume=True, **QUICK)
    assert res.stats["computed_chunks"] == 0 and (copy / "runs.parquet").read_bytes() == reference[1]


class _Figures:
    """An output writing one figure as the report does (jaxik.runs._folder.write_file)."""

    name, files, stage = "figures", (), "figures/"

    def start(self, products):
        pass

    def write(self, products):
        (products.out / "figures").mkdir(exist_ok=True)
        _folder.write_file(products.out / "figures" / "f.png", b"\x89PNG")
        return {}


def test_a_full_disk_while_writing_figures_is_one_line_and_resume_completes(reference, copy, monkeypatch):
    (copy / "runs.parquet").unlink()
    write_all = _folder._write_all
    monkeypatch.setattr(_folder, "_write_all", lambda fd, raw, sync: _no_space() if raw == b"\x89PNG" else
                        write_all(fd, raw, sync))
    with pytest.raises(R.RunError) as e:
        jaxik.run_sweep(copy / "sweep.toml", copy, resume=True, outputs=[_Figures()], paper=False)
    msg = str(e.value)
    assert msg.startswith(f"{copy / 'figures' / 'f.png'}: No space left on device") and "\n" not in msg
    assert f"free space, then --resume {copy} completes the run" in msg
    monkeypatch.undo()
    res = jaxik.run_sweep(copy / "sweep.toml", copy, resume=True, outputs=[_Figures()], paper=False)
    assert res.stats["computed_chunks"] == 0 and (copy / "runs.parquet").read_bytes() == reference[1]
    assert (copy / "figures" / "f.png").read_bytes() == b"\x89PNG"


def test_an_unknown_xla_flag_is_one_line_before_anything_starts(tmp_path, sweep_file, cli, monkeypatch, capsys):
    monkeypatch.setenv("XLA_FLAGS", "--xla_jaxik_no_such_flag=1")
    rc, err = _main(cli, monkeypatch, capsys, sweep_file, "--out", tmp_path / "x")
    assert rc == 2 and err.count("\n") == 1 and err.startswith("run_sweep.py: error: XLA_FLAGS = "), err
    assert "environment variable XLA_FLAGS" in err and not (tmp_path / "x").exists()


def test_the_cli_tables_print_user_text_inert(copy):
    from jaxik.runs import _cli

    res = jaxik.run_sweep(copy / "sweep.toml", copy, resume=True, **QUICK)
    res.summary["label"] = "evil\x1b]0;pwned\x07\nsecond line"  # a Sweep built without the parser's checks
    text = _cli.summary_text(res)
    assert "\x1b" not in text and "\x07" not in text and "evil\\x1b]0;pwned\\x07\\nsecond line" in text
    assert sum("second line" in line for line in text.splitlines()) == 2 * len(res.summary)  # one line per row
