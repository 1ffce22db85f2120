"""Running a sweep into an output folder: chunk parts, merge, summary, recording, report.

The data flows one way: sweep file → settings → batch kernel (chunks written as they
finish under ``parts/``) → ``runs.parquet`` → summary, recording and report. A folder's
``sweep.toml`` and ``meta.json`` record what it holds, so ``resume`` finishes only the
missing chunks and refuses a folder written by a different sweep.

The folder's guarantees are :mod:`jaxik.runs._folder`'s, :mod:`jaxik.runs._parts`' and
:mod:`jaxik.runs._size`'s: everything (sweep, options, size, path) is validated before the
folder is created; process 0 holds the folder's exclusive lock for the whole run;
``--force`` replaces only a folder holding jaxik's marker; every part is recorded in the
manifest once written and verified on resume (a part that fails is recomputed, with a
:class:`PartWarning` naming it); the merged table is checked to hold exactly one row per
(family, setting, trajectory) before it replaces ``runs.parquet``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import shutil
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from jaxik.batch._batch import assemble, chunk_columns, compile_chunks, group_settings, make_plan
from jaxik.batch._table import setting_columns, settings_frame
from jaxik.core import _registry
from jaxik.runs import _distributed as dist
from jaxik.runs import _folder, _parts, _size
from jaxik.runs._folder import FolderError
from jaxik.runs._parts import PartSpec
from jaxik.runs._outputs import FOLDER_FILES, Output, Products
from jaxik.runs._provenance import compile_seconds, environment, git_dirty, output_sizes, peak_rss_mb, write_meta
from jaxik.runs._resume import RunError, check_resume_folder, folder_sweep  # noqa: F401  (re-exported)
from jaxik.runs._sweep import Sweep, load_sweep
from jaxik.stats._stats import RATES, REALS, SPREADS, summarize

PARTS = _folder.PARTS


class PartWarning(UserWarning):
    """A part of a resumed run failed its verification and is recomputed."""


@dataclass(frozen=True)
class Task:
    """One chunk of one family: the unit of work written as one part file."""

    family_index: int
    chunk: int

    def part_name(self, sweep: Sweep) -> str:
        return f"{sweep.families[self.family_index].name}-{self.chunk:05d}.parquet"


def sweep_plan(sweep: Sweep):
    """The sweep's rows and chunks (:class:`jaxik.batch.BatchPlan`), per family: each
    setting's rows are its group's trajectories (:meth:`Sweep.setting_counts`)."""
    return make_plan(sweep.trajectories, len(sweep.settings), sweep.chunk_size,
                     None if sweep.uniform else sweep.setting_counts())


def tasks(sweep: Sweep) -> list[Task]:
    plan = sweep_plan(sweep)
    return [Task(f, c) for f in range(len(sweep.families)) for c in range(plan.n_chunks)]


def part_specs(sweep: Sweep) -> list[PartSpec]:
    """What every part of the plan must hold, in task order (:func:`tasks`)."""
    plan = sweep_plan(sweep)
    return _parts.expected_parts([f.name for f in sweep.families], plan.n_rows, plan.chunk_size)


def preflight(sweep: Sweep, out, *, resume: bool = False, force: bool = False, max_rows: int | None = None) -> FsPath:
    """Every check a run makes before it creates or changes anything: the size of the plan
    (:func:`jaxik.runs._size.check_size`, ``--max-rows``), the settings (built once, so values
    that pass validation cannot fail after the folder is set up), the output path and what
    may be done with it (:func:`jaxik.runs._folder.check_out`, ``check_reuse``) and, on resume,
    the folder's ``meta.json`` and ``parts/``. Returns the absolute folder. Raises
    :class:`jaxik.runs._folder.FolderError` or :class:`RunError`."""
    _size.check_plan(sweep, max_rows=max_rows)  # rows first, then (settings built) the solvers' grids
    out = _folder.check_out(out, "--resume" if resume else "--out")
    _folder.check_reuse(out, force=force, resume=resume)
    if resume:
        check_resume_folder(out, sweep)
    return out


def _clear_outputs(out: FsPath) -> None:
    """Remove a previous run's own outputs (the folder holds jaxik's marker). Every name is
    checked first (:func:`jaxik.runs._folder.check_no_links`): a link is refused before
    anything is removed, so a refused ``--force`` changes nothing."""
    _folder.check_no_links(out)
    for name in FOLDER_FILES:
        (out / name).unlink(missing_ok=True)
    for folder in (PARTS, _folder.INPUTS):
        if (out / folder).is_dir():
            shutil.rmtree(out / folder)
    figures = out / "figures"
    if figures.is_dir():
        for p in figures.iterdir():
            if p.is_file():  # no link is left here (checked above)
                p.unlink()


def prepare_folder(out: FsPath, sweep: Sweep, mode: str) -> list[int]:
    """Set up the claimed (locked) folder for ``mode`` (``"new"``, ``"replace"``,
    ``"resume"``) and return the indices of the tasks still to compute.

    On resume every part is verified against the manifest (:func:`jaxik.runs._parts.verify_parts`);
    a part that fails is removed with its entry and recomputed, and a
    :class:`PartWarning` names it and says why. A missing part is simply computed.
    """
    parts = out / PARTS
    specs = part_specs(sweep)
    if mode == "resume":
        check_resume_folder(out, sweep)  # again, under the lock
        for p in parts.glob("*.tmp"):  # a part being written when the run died
            p.unlink()
        _, bad = _parts.verify_parts(parts, specs)
        failed = [(spec, why) for spec, why in bad if why != "missing"]
        for spec, why in failed:
            _parts.forget_part(parts, spec)
        if failed:
            names = "; ".join(f"{spec.name} ({why})" for spec, why in failed)
            warnings.warn(f"{out}: {len(failed)} part(s) failed verification and are recomputed: {names}",
                          PartWarning, stacklevel=2)
        bad_names = {spec.name for spec, _ in bad}
        return [i for i, spec in enumerate(specs) if spec.name in bad_names]
    if mode == "replace":
        _clear_outputs(out)
    parts.mkdir(parents=True, exist_ok=True)
    _folder.write_file(out / "sweep.toml", sweep.source)
    _folder.write_inputs(out, [(pf.name, pf.raw) for fam in sweep.families for pf in getattr(fam, "loaded", ())])
    write_meta(out, sweep, {})
    return list(range(len(specs)))


def compute(out: FsPath, sweep: Sweep, todo: list[Task], progress=None) -> dict:
    """Compute the tasks not yet on disk, writing one part file per chunk as it finishes."""
    built = sweep.build_settings()
    groups = group_settings(built, sweep.dtype)
    plan = sweep_plan(sweep)
    sframe = settings_frame(built)
    labels = np.array([s.get("label", "") for s in sweep.settings], dtype=object)
    parts = out / PARTS
    specs = {spec.name: spec for spec in part_specs(sweep)}
    pending = [t for t in todo if not (parts / t.part_name(sweep)).is_file()]
    rows_done = 0
    t0 = time.perf_counter()
    for f, fam in enumerate(sweep.families):
        compile_chunks(fam, plan, [t.chunk for t in pending if t.family_index == f], groups, steps=sweep.steps,
                       dt=sweep.dt, dtype_name=sweep.dtype)
    for t in pending:
        fam = sweep.families[t.family_index]
        cols = chunk_columns(fam, plan, t.chunk, groups, seed=sweep.seed, steps=sweep.steps, dt=sweep.dt,
                         dtype_name=sweep.dtype, hold=sweep.hold)
        df = assemble(cols, sframe, fam.name, sweep.seed)
        df.insert(5, "label", labels[df["setting"].to_numpy()])
        tmp = parts / (t.part_name(sweep) + ".tmp")
        df.to_parquet(tmp, index=False)
        tmp.replace(parts / t.part_name(sweep))  # a part exists only once complete
        _parts.record_part(parts, specs[t.part_name(sweep)])  # then its manifest entry
        rows_done += len(df)
        if progress is not None:
            progress(len(df) * sweep.steps)
    wall = time.perf_counter() - t0
    return {"computed_chunks": len(pending), "skipped_chunks": len(todo) - len(pending),
            "compute_s": wall, "rows_computed": rows_done,
            "steps_per_s": rows_done * sweep.steps / wall if wall > 0 and rows_done else None}


def merge(out: FsPath, sweep: Sweep) -> None:
    """Stream every part (in task order) into ``runs.parquet``, one part in memory at a time.

    Every part is verified first (processes > 0 wrote theirs), and the rows are counted
    as they stream by (:class:`jaxik.runs._parts.RowCheck`): the table replaces
    ``runs.parquet`` only if it holds exactly one row per (family, setting, trajectory).
    """
    _, bad = _parts.verify_parts(out / PARTS, part_specs(sweep))
    if bad:
        spec, why = bad[0]
        raise RunError(f"{out}: {len(bad)} part(s) cannot be merged, e.g. {spec.name} ({why}); "
                       f"complete them with --resume {out}")
    check = _parts.RowCheck([f.name for f in sweep.families], len(sweep.settings), sweep.trajectories,
                            counts=sweep.setting_counts())
    tmp = out / "runs.parquet.tmp"
    writer = None
    try:
        for t in tasks(sweep):
            table = pq.read_table(out / PARTS / t.part_name(sweep))
            check.add(*(table.column(k).to_numpy(zero_copy_only=False) for k in ("family", "setting", "trajectory")))
            if writer is None:  # the table carries its sweep's fingerprint (python -m reports checks it)
                meta = {**(table.schema.metadata or {}), _folder.FINGERPRINT_KEY: sweep.fingerprint().encode()}
                writer = pq.ParquetWriter(tmp, table.schema.with_metadata(meta))
            writer.write_table(table.cast(writer.schema))
        if writer is not None:
            writer.close()
            writer = None
        check.finish()
    except FolderError as e:
        if writer is not None:
            writer.close()
        tmp.unlink(missing_ok=True)
        raise RunError(f"{out}: {e}; runs.parquet was not written") from None
    finally:
        if writer is not None:
            writer.close()
    tmp.replace(out / "runs.parquet")


# The columns that the summary, the recording's overview and the choice of the worst
# trajectories read: loading only these keeps the end of a large sweep small.
SUMMARY_COLUMNS = ("family", "setting", "label", "trajectory", "jumps", "base_direction_changes",
                   "max_q7dot", *(f"max_qdot_q{i}" for i in range(1, 7)), "smooth", "drivable")


def load_runs(out: FsPath) -> pd.DataFrame:
    """The columns of ``runs.parquet`` that the end of a run needs."""
    names = set(pq.read_schema(out / "runs.parquet").names)
    # The methods' own metric columns too (the oracle's feasible / J_star choose the
    # recording's regret paths).
    extra = [c for m in _registry.registered() for c in m.metrics]
    want = [*SUMMARY_COLUMNS, *setting_columns(), *RATES, *REALS, *SPREADS, *extra]
    return pd.read_parquet(out / "runs.parquet", columns=[c for c in dict.fromkeys(want) if c in names])


def summarize_runs(out: FsPath, runs: pd.DataFrame) -> pd.DataFrame:
    summary = summarize(runs, by=("family", "setting"))
    labels = runs.groupby("setting")["label"].first()
    summary.insert(2, "label", labels.reindex(summary["setting"]).to_numpy())
    summary.to_csv(out / "summary.csv", index=False)
    summary.to_parquet(out / "summary.parquet", index=False)
    return summary


# ---------------------------------------------------------------- the library entry point
@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the output folder and, on process 0, the products
    (``outputs``: each output's result by its name)."""

    out: FsPath
    sweep: Sweep
    process_id: int
    stats: dict
    runs: pd.DataFrame | None = None
    summary: pd.DataFrame | None = None
    outputs: dict = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def report(self) -> dict | None:
        """The report's result (``reports.build_report``'s dict), if a report was written."""
        return self.outputs.get("report")

    @property
    def files(self) -> list[FsPath]:
        return [self.out / n for n in FOLDER_FILES if not n.endswith("tmp") and (self.out / n).exists()]


def run_sweep(sweep, out=None, *, resume: bool = False, force: bool = False, overrides: dict | None = None,
              outputs: Sequence[Output] = (), paper: bool = True, progress=None, group=None,
              max_rows: int | None = None, stage=None) -> SweepResult:
    """Run a sweep into an output folder: parts, ``runs.parquet``, the summary, ``meta.json``
    and the given ``outputs`` (what ``run_sweep.py`` does with the report and the recording).

    Args:
        sweep: a sweep file's path or a :class:`jaxik.sweeps.Sweep`; None with ``resume``:
            the folder's own ``sweep.toml`` (:func:`folder_sweep`).
        out: the output folder (default ``runs/<name>-<timestamp>``, which never
            resolves outside ``runs/``); with ``resume``, the folder to complete (same
            sweep: its fingerprint is checked, every part verified).
        force: replace a previous jaxik run in ``out`` (a folder holding jaxik's marker
            only; any other non-empty folder is refused and left as it was).
        overrides: run-level keys replacing the file's (``trajectories``, ``seed``, ``dtype``).
        outputs: what to write after the summary, in this order
            (:class:`jaxik.runs._outputs.Output`): e.g. ``[reports.REPORT,
            jaxik.outputs.RECORDING]``, as ``run_sweep.py`` writes them (``reports.OUTPUTS``).
        paper: let the outputs show the seed's scenario (:func:`jaxik.sweeps.paper_scenario`).
        progress: called as ``progress(trajectory_steps_done, total)`` after each chunk.
        group: a multi-process :class:`jaxik.runs._distributed.Group` (from
            ``jaxik.runs._distributed.start``); default: this process alone.
        max_rows: refuse a plan of more rows than this (default: what the machine's
            available memory allows, :func:`jaxik.runs._size.check_size`).
        stage: called as ``stage(text)`` before each output is written (process 0), so
            a caller can show what the run is doing after the last chunk.

    Everything is validated (:func:`preflight`) before the folder is created; process 0
    then holds the folder's exclusive lock until the run ends. Returns a
    :class:`SweepResult`. Raises :class:`jaxik.sweeps.SweepError` (bad sweep),
    :class:`jaxik.runs._folder.FolderError` (bad folder or size; ``LockedError`` when another
    run writes the folder), :class:`RunError` (bad resume) or
    ``jaxik.runs._distributed.DistributedError``; :class:`PartWarning` names parts recomputed
    on resume.
    """
    if resume and force:
        raise RunError("resume and force exclude each other")
    if max_rows is not None and (isinstance(max_rows, bool) or not isinstance(max_rows, int) or max_rows < 1):
        raise RunError(f"max_rows = {max_rows!r}: must be a positive integer")
    outputs = tuple(outputs)
    for o in outputs:
        if not all(hasattr(o, a) for a in ("name", "files", "stage", "start", "write")):
            raise RunError(f"outputs: {o!r} is not an output (name, files, stage, start, write)")
    if sweep is None:
        if not resume or out is None:
            raise RunError("sweep: give a sweep file or a Sweep (or resume=True with the folder: out)")
        sweep = folder_sweep(FsPath(out), overrides)
    elif not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep, overrides)
    elif overrides:
        raise RunError("overrides apply to a sweep file; pass them to jaxik.load_sweep for a Sweep")
    if out is None:
        if resume:
            raise RunError("resume needs the folder to complete (out)")
        out = default_out(sweep)
    own_group = group is None
    multi = not own_group and group.multi
    if not multi:  # several processes: process 0 checks once all have shown the same sweep
        out = preflight(sweep, out, resume=resume, force=force, max_rows=max_rows)
    out = FsPath(out)
    group = dist.start() if own_group else group
    try:
        return _run(sweep, out, group, resume=resume, force=force, outputs=outputs, paper=paper,
                    progress=progress, max_rows=max_rows, checked=not multi, stage=stage)
    except BaseException as e:
        group.abort(str(e) if not isinstance(e, KeyboardInterrupt) else "interrupted")
        raise
    finally:
        if own_group:
            group.close()


def _run(sweep: Sweep, out: FsPath, group, *, resume, force, outputs, paper, progress, max_rows, checked,
         stage=None) -> SweepResult:
    """``checked``: :func:`preflight` ran already (one process); else process 0 runs it here."""
    with contextlib.ExitStack() as claim:

        def prepare():  # process 0 only, once every process has shown the same sweep
            if not checked:
                preflight(sweep, out, resume=resume, force=force, max_rows=max_rows)
            # The lock is held from here to the end of the run (the ExitStack closes it).
            mode = claim.enter_context(_folder.claim_folder(out, force=force, resume=resume))
            return prepare_folder(out, sweep, mode)

        try:
            return _run_claimed(sweep, out, group, prepare, outputs=outputs, paper=paper, progress=progress,
                                stage=stage)
        except OSError as e:  # a full disk, a lost mount: one line naming the path and the next step
            if isinstance(e, ConnectionError):  # the processes' runtime, not the folder
                raise
            full = e.errno in (errno.ENOSPC, errno.EDQUOT) or "No space left" in str(e)
            where = e.filename or f"a file in {out}"
            raise RunError(f"{where}: {e.strerror or e}; {_folder.next_step(out, full)}") from None


def _run_claimed(sweep: Sweep, out: FsPath, group, prepare, *, outputs, paper, progress,
                 stage=None) -> SweepResult:
    t_start, cpu_start = time.perf_counter(), time.process_time()
    started_at = _dt.datetime.now().isoformat(timespec="seconds")
    compile0 = compile_seconds()
    all_tasks = tasks(sweep)
    pending = group.agree(sweep.fingerprint(), prepare, out)
    todo = [all_tasks[i] for i in group.share(pending)]
    plan = sweep_plan(sweep)
    total = sum(len(plan.rows(t.chunk)) for t in todo) * sweep.steps
    done = [0]

    def step(n):
        done[0] += n
        if progress is not None:
            progress(done[0], total)

    stats = compute(out, sweep, todo, progress=step)
    # The CPU seconds of every thread beside the wall seconds: on 2 cores, a stage whose
    # CPU is twice its wall cannot go faster by overlapping more.
    stats["compute_cpu_s"] = time.process_time() - cpu_start
    # The compile of the kernels and the paths' draw program, summed over the threads
    # that compile them side by side (so it may exceed compute_s).
    stats["compile_s"] = compile_seconds() - compile0
    group.done()
    result = SweepResult(out=out, sweep=sweep, process_id=group.process_id, stats=stats)
    if group.process_id != 0:
        return result
    group.wait_all(timeout_s=None)

    cost: dict[str, float] = {}
    peaks: dict[str, float] = {"compute": peak_rss_mb()}
    clock = [time.perf_counter()]

    def begin(text):  # what the run does now, for the caller's progress line
        if stage is not None:
            stage(text)

    def lap(name):
        now = time.perf_counter()
        cost[name] = now - clock[0]
        peaks[name.removesuffix("_s")] = peak_rss_mb()  # the process's peak so far: which stage raised it
        clock[0] = now

    begin("runs.parquet (merging the parts)")
    merge(out, sweep)
    runs = load_runs(out)
    lap("runs_parquet_s")
    begin("summary.csv, summary.parquet")
    summary = summarize_runs(out, runs)  # computed once, passed on
    lap("summary_s")
    # `python -m reports DIR` re-simulates the seed's scenario unless meta.json says "paper": false.
    write_meta(out, sweep, {"paper": bool(paper)})
    # Each output starts its background work first (the seed's scenario, the recording's
    # replays: they compile and run simulate with the GIL mostly released, so on 2 cores
    # they overlap the report's drawing; benchmarks/README.md, "The main job end to end").
    products = Products(out=out, sweep=sweep, runs=runs, summary=summary, paper=bool(paper))
    results: dict[str, dict] = {}
    try:
        for o in outputs:
            o.start(products)
        for o in outputs:
            begin(o.stage)
            results[o.name] = o.write(products) or {}
            lap(f"{o.name}_s")
            stats = {**stats, **results[o.name].get("stats", {})}
    finally:
        products.close()
    cost.update(products.cost)
    wall = time.perf_counter() - t_start
    # Each output's cost (issue 11 item 3): seconds per stage, each output's own breakdown
    # (the report's figures, paths and the seed's scenario) and sizes.
    parts = {f"{name}_parts_s": r["cost"] for name, r in results.items() if "cost" in r}
    meta_outputs = {**cost, **parts, "bytes": output_sizes(out), "peak_rss_mb_after": peaks}
    write_meta(out, sweep, {**environment(), "wall_s": wall, "cpu_s": time.process_time() - cpu_start, **stats,
                            "rows": len(runs), "paper": bool(paper),
                            "started_at": started_at, "command": list(sys.argv), "git_dirty": git_dirty(),
                            "total_compile_s": compile_seconds() - compile0, "peak_rss_mb": peak_rss_mb(),
                            "outputs": meta_outputs,
                            "completed_at": _dt.datetime.now().isoformat(timespec="seconds")})
    result.runs, result.summary, result.outputs, result.wall_s = runs, summary, results, wall
    result.stats = stats
    return result


def default_out(sweep: Sweep, root="runs") -> FsPath:
    """``runs/<name>-<timestamp>``: one folder right under ``root``, whatever the name
    (:func:`jaxik.runs._folder.default_out` refuses a name that would lead elsewhere)."""
    return _folder.default_out(sweep.name, root, suffix=f"-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}")
