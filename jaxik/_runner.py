"""Running a sweep into an output folder: chunk parts, merge, summary, recording, report.

The data flows one way: sweep file → settings → batch kernel (chunks written as they
finish under ``parts/``) → ``runs.parquet`` → summary, recording and report. A folder's
``sweep.toml`` and ``meta.json`` record what it holds, so ``resume`` finishes only the
missing chunks and refuses a folder written by a different sweep.

The folder's guarantees are :mod:`jaxik._folder`'s: everything (sweep, options, size,
path) is validated before the folder is created; process 0 holds the folder's exclusive
lock for the whole run; ``--force`` replaces only a folder holding jaxik's marker; every
part is recorded in the manifest once written and verified on resume (a part that fails
is recomputed, with a :class:`PartWarning` naming it); the merged table is checked to hold
exactly one row per (family, setting, trajectory) before it replaces ``runs.parquet``.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import os
import platform
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np
import pandas as pd

from . import _folder
from ._folder import FolderError, PartSpec
from ._sweep import Sweep

PARTS = _folder.PARTS
# What a run writes into its folder besides parts/: --force removes exactly these (and
# parts/), never anything else a jaxik folder may hold.
OUTPUTS = ("runs.parquet", "runs.parquet.tmp", "summary.csv", "summary.parquet", "recording.rrd", "report.html",
           "report.md", "sweep.toml", "meta.json", "meta.tmp")


class RunError(RuntimeError):
    """A run that cannot proceed (bad output folder, mismatched resume...); exit code 2."""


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
    from ._batch import make_plan

    return make_plan(sweep.trajectories, len(sweep.settings), sweep.chunk_size)


def tasks(sweep: Sweep) -> list[Task]:
    plan = sweep_plan(sweep)
    return [Task(f, c) for f in range(len(sweep.families)) for c in range(plan.n_chunks)]


def part_specs(sweep: Sweep) -> list[PartSpec]:
    """What every part of the plan must hold, in task order (:func:`tasks`)."""
    plan = sweep_plan(sweep)
    return _folder.expected_parts([f.name for f in sweep.families], plan.n_rows, plan.chunk_size)


def check_resume_folder(out: FsPath, sweep: Sweep) -> None:
    """That ``out`` holds this sweep's ``meta.json`` and a ``parts/`` folder (``RunError``)."""
    meta = out / "meta.json"
    try:
        recorded = json.loads(meta.read_text())
    except FileNotFoundError:
        raise RunError(f"--resume {out}: no meta.json, not a complete jaxik run folder; nothing was changed") from None
    except (OSError, ValueError) as e:
        why = e.strerror if isinstance(e, OSError) else f"not valid JSON ({str(e).splitlines()[0]})"
        raise RunError(f"--resume {out}: meta.json cannot be read: {why}; nothing was changed") from None
    fp = recorded.get("fingerprint") if isinstance(recorded, dict) else None
    if not isinstance(fp, str):
        raise RunError(f"--resume {out}: meta.json holds no sweep fingerprint (not written by jaxik, or damaged); "
                       "nothing was changed")
    if fp != sweep.fingerprint():
        raise RunError(f"--resume {out}: the folder was written by a different sweep "
                       f"(fingerprint {fp}, this sweep {sweep.fingerprint()}); nothing was changed")
    if not (out / PARTS).is_dir():
        raise RunError(f"--resume {out}: no {PARTS}/ folder, so there is nothing to resume; start a new run with "
                       f"--out (or --force {out}); nothing was changed")


def preflight(sweep: Sweep, out, *, resume: bool = False, force: bool = False, max_rows: int | None = None) -> FsPath:
    """Every check a run makes before it creates or changes anything: the size of the plan
    (:func:`jaxik._folder.check_size`, ``--max-rows``), the settings (built once, so values
    that pass validation cannot fail after the folder is set up), the output path and what
    may be done with it (:func:`jaxik._folder.check_out`, ``check_reuse``) and, on resume,
    the folder's ``meta.json`` and ``parts/``. Returns the absolute folder. Raises
    :class:`jaxik._folder.FolderError` or :class:`RunError`."""
    est = _folder.estimate(sweep.trajectories, len(sweep.settings), sweep.steps, sweep.dtype,
                           n_families=len(sweep.families))
    _folder.check_size(est, max_rows=max_rows, n_trajectories=sweep.trajectories)
    sweep.build_settings()
    out = _folder.check_out(out, "--resume" if resume else "--out")
    _folder.check_reuse(out, force=force, resume=resume)
    if resume:
        check_resume_folder(out, sweep)
    return out


def _clear_outputs(out: FsPath) -> None:
    """Remove a previous run's own outputs (the folder holds jaxik's marker)."""
    import shutil

    for name in OUTPUTS:
        (out / name).unlink(missing_ok=True)
    if (out / PARTS).is_dir():
        shutil.rmtree(out / PARTS)
    figures = out / "figures"
    if figures.is_dir():
        for p in figures.glob("*"):
            if p.is_file():
                p.unlink()


def prepare_folder(out: FsPath, sweep: Sweep, mode: str) -> list[int]:
    """Set up the claimed (locked) folder for ``mode`` (``"new"``, ``"replace"``,
    ``"resume"``) and return the indices of the tasks still to compute.

    On resume every part is verified against the manifest (:func:`jaxik._folder.verify_parts`);
    a part that fails is removed with its entry and recomputed, and a
    :class:`PartWarning` names it and says why. A missing part is simply computed.
    """
    parts = out / PARTS
    specs = part_specs(sweep)
    if mode == "resume":
        check_resume_folder(out, sweep)  # again, under the lock
        for p in parts.glob("*.tmp"):  # a part being written when the run died
            p.unlink()
        _, bad = _folder.verify_parts(parts, specs)
        failed = [(spec, why) for spec, why in bad if why != "missing"]
        for spec, why in failed:
            _folder.forget_part(parts, spec)
        if failed:
            names = "; ".join(f"{spec.name} ({why})" for spec, why in failed)
            warnings.warn(f"{out}: {len(failed)} part(s) failed verification and are recomputed: {names}",
                          PartWarning, stacklevel=2)
        bad_names = {spec.name for spec, _ in bad}
        return [i for i, spec in enumerate(specs) if spec.name in bad_names]
    if mode == "replace":
        _clear_outputs(out)
    parts.mkdir(parents=True, exist_ok=True)
    (out / "sweep.toml").write_text(sweep.source)
    write_meta(out, sweep, {})
    return list(range(len(specs)))


def write_meta(out: FsPath, sweep: Sweep, extra: dict) -> dict:
    meta_path = out / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    meta.update({
        "sweep": sweep.name, "sweep_file": sweep.path, "fingerprint": sweep.fingerprint(),
        "seed": sweep.seed, "dtype": sweep.dtype, "trajectories": sweep.trajectories,
        "settings": len(sweep.settings), "families": [f.name for f in sweep.families],
        "steps": sweep.steps, "dt": sweep.dt, "chunk_size": sweep.chunk_size, "hold": sweep.hold,
    })
    meta.update(extra)
    tmp = meta_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(meta, indent=2, default=str))
    tmp.replace(meta_path)
    return meta


# ---------------------------------------------------------------- how a run ran (meta.json)
class _CompileClock:
    """Seconds JAX spent tracing, lowering and compiling (its ``/jax/core/compile/*``
    duration events), summed from the first :func:`compile_seconds` call on; one
    listener per process."""

    total = 0.0
    installed = False

    @classmethod
    def install(cls) -> None:
        if not cls.installed:
            import jax

            def listen(event, duration, **_):
                if event.startswith("/jax/core/compile/"):
                    cls.total += duration

            jax.monitoring.register_event_duration_secs_listener(listen)
            cls.installed = True


def compile_seconds() -> float:
    """JAX compile time of this process so far (s), from the first call on."""
    _CompileClock.install()
    return _CompileClock.total


def peak_rss_mb() -> float:
    """This process's peak resident memory (MB; ``ru_maxrss`` is in KiB on Linux)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def git_dirty() -> bool | None:
    """Does the package's checkout have uncommitted changes to tracked files (``None``: not a checkout)?"""
    try:
        res = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=FsPath(__file__).parent,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(res.stdout.strip()) if res.returncode == 0 else None


def output_sizes(out: FsPath) -> dict:
    """Bytes of each output file (figures summed) of a finished run."""
    names = ("runs.parquet", "summary.csv", "summary.parquet", "report.md", "report.html", "recording.rrd")
    sizes = {n: (out / n).stat().st_size for n in names if (out / n).is_file()}
    figs = out / "figures"
    if figs.is_dir():
        sizes["figures"] = sum(p.stat().st_size for p in figs.iterdir() if p.is_file())
    return sizes


def environment() -> dict:
    import jax

    from importlib.metadata import PackageNotFoundError, version

    def v(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=FsPath(__file__).parent, capture_output=True,
                                text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {
        "versions": {n: v(n) for n in ("jaxik", "jax", "jaxlib", "numpy", "pandas", "pyarrow", "rerun-sdk", "matplotlib")},
        "python": sys.version.split()[0], "platform": platform.platform(),
        "backend": jax.default_backend(), "devices": [str(d) for d in jax.local_devices()],
        "process_count": jax.process_count(), "git_commit": commit,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def compute(out: FsPath, sweep: Sweep, todo: list[Task], progress=None) -> dict:
    """Compute the tasks not yet on disk, writing one part file per chunk as it finishes."""
    from ._batch import assemble, group_settings, run_chunk
    from ._table import settings_frame

    built = sweep.build_settings()
    groups = group_settings(built)
    plan = sweep_plan(sweep)
    sframe = settings_frame(built)
    labels = np.array([s.get("label", "") for s in sweep.settings], dtype=object)
    parts = out / PARTS
    specs = {spec.name: spec for spec in part_specs(sweep)}
    pending = [t for t in todo if not (parts / t.part_name(sweep)).is_file()]
    rows_done = 0
    t0 = time.perf_counter()
    for t in pending:
        fam = sweep.families[t.family_index]
        cols = run_chunk(fam, plan, t.chunk, groups, seed=sweep.seed, steps=sweep.steps, dt=sweep.dt,
                         dtype_name=sweep.dtype, hold=sweep.hold)
        df = assemble(cols, sframe, fam.name, sweep.seed)
        df.insert(5, "label", labels[df["setting"].to_numpy()])
        tmp = parts / (t.part_name(sweep) + ".tmp")
        df.to_parquet(tmp, index=False)
        tmp.replace(parts / t.part_name(sweep))  # a part exists only once complete
        _folder.record_part(parts, specs[t.part_name(sweep)])  # then its manifest entry
        rows_done += len(df)
        if progress is not None:
            progress(len(df) * sweep.steps)
    wall = time.perf_counter() - t0
    return {"computed_chunks": len(pending), "skipped_chunks": len(todo) - len(pending),
            "compute_s": wall, "rows_computed": rows_done,
            "steps_per_s": rows_done * sweep.steps / wall if wall > 0 and rows_done else None}


def missing_parts(out: FsPath, sweep: Sweep) -> list[Task]:
    return [t for t in tasks(sweep) if not (out / PARTS / t.part_name(sweep)).is_file()]


def merge(out: FsPath, sweep: Sweep) -> None:
    """Stream every part (in task order) into ``runs.parquet``, one part in memory at a time.

    Every part is verified first (processes > 0 wrote theirs), and the rows are counted
    as they stream by (:class:`jaxik._folder.RowCheck`): the table replaces
    ``runs.parquet`` only if it holds exactly one row per (family, setting, trajectory).
    """
    import pyarrow.parquet as pq

    _, bad = _folder.verify_parts(out / PARTS, part_specs(sweep))
    if bad:
        spec, why = bad[0]
        raise RunError(f"{out}: {len(bad)} part(s) cannot be merged, e.g. {spec.name} ({why}); "
                       f"complete them with --resume {out}")
    check = _folder.RowCheck([f.name for f in sweep.families], len(sweep.settings), sweep.trajectories)
    tmp = out / "runs.parquet.tmp"
    writer = None
    try:
        for t in tasks(sweep):
            table = pq.read_table(out / PARTS / t.part_name(sweep))
            check.add(*(table.column(k).to_numpy(zero_copy_only=False) for k in ("family", "setting", "trajectory")))
            if writer is None:
                writer = pq.ParquetWriter(tmp, table.schema)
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
    import pyarrow.parquet as pq

    from . import _methods
    from ._stats import RATES, REALS, SPREADS
    from ._table import setting_columns

    names = set(pq.read_schema(out / "runs.parquet").names)
    # The methods' own metric columns too (the oracle's feasible / J_star choose the
    # recording's regret paths).
    extra = [c for m in _methods.registered() for c in m.metrics]
    want = [*SUMMARY_COLUMNS, *setting_columns(), *RATES, *REALS, *SPREADS, *extra]
    return pd.read_parquet(out / "runs.parquet", columns=[c for c in dict.fromkeys(want) if c in names])


def summarize_runs(out: FsPath, runs: pd.DataFrame) -> pd.DataFrame:
    from ._stats import summarize

    summary = summarize(runs, by=("family", "setting"))
    labels = runs.groupby("setting")["label"].first()
    summary.insert(2, "label", labels.reindex(summary["setting"]).to_numpy())
    summary.to_csv(out / "summary.csv", index=False)
    summary.to_parquet(out / "summary.parquet", index=False)
    return summary


def reference_settings(sweep: Sweep, summary: pd.DataFrame, family: str | None = None):
    """The ``(index, Settings)`` of the fixed base and the relay that the recording
    re-simulates: :func:`jaxik.stats.reference_pair` of the summary (the same choice as
    the report's); a missing method is the other's settings with that method."""
    import dataclasses

    from ._select import reference_pair

    fixed_row, relay_row = reference_pair(summary, family)
    built = sweep.build_settings()
    fi = None if fixed_row is None else int(fixed_row["setting"])
    ri = None if relay_row is None else int(relay_row["setting"])
    if fi is None and ri is None:  # no fixed and no relay setting (other methods only)
        f, r = dataclasses.replace(built[0], method="fixed"), dataclasses.replace(built[0], method="relay")
    else:
        f = built[fi] if fi is not None else dataclasses.replace(built[ri], method="fixed")
        r = built[ri] if ri is not None else dataclasses.replace(built[fi], method="relay")
    return (fi, f), (ri, r)


def worst_rows(runs: pd.DataFrame, setting: int | None, k: int) -> pd.DataFrame:
    """The report's criterion for "worst": not clean first, then the largest contour error."""
    rows = runs if setting is None else runs[runs["setting"] == setting]
    order = rows.assign(_ok=rows["clean"].astype(int)).sort_values(["_ok", "contour_max"], ascending=[True, False])
    return order.head(k)


def drive_limits(st) -> dict:
    """The drive limits of a setting, as rows of a run's summary document in the recording."""
    omega = np.ravel(np.asarray(st.drive.omega_max, np.float64))
    return {"drive limit ω_max, rad/s (q1..q6)": " ".join(f"{w:g}" for w in np.broadcast_to(omega, 6)),
            "drive limit v7_max, m/s": f"{float(np.asarray(st.drive.v7_max)):g}"}


def replay_entries(sweep: Sweep, family: str, trajectories, settings, prefixes, labels):
    """Rows ``(trajectories[i], settings[i])`` of ``family`` re-run with full histories in the
    sweep's dtype (:func:`jaxik._replay.replay_rows`: each row's own duration through
    :func:`jaxik.simulate`, so each run's metrics are the row's): ``(entries, replays)``, the entries for
    :func:`jaxik.rerun_log.write_recording` and the :class:`jaxik._replay.Replay` of each."""
    from ._replay import replay_rows

    fam = next(f for f in sweep.families if f.name == family)
    reps = replay_rows(fam, sweep.seed, list(trajectories), list(settings), steps=sweep.steps, dt=sweep.dt,
                       dtype=sweep.dtype, hold=sweep.hold)
    entries = [dict(prefix=p, run=r.run, traj=r.traj, arm=st.arm, J_th=float(np.asarray(st.gen.J_th)), label=lab,
                    method=st.method, limits=drive_limits(st))
               for p, r, st, lab in zip(prefixes, reps, settings, labels)]
    return entries, reps


def record(out: FsPath, sweep: Sweep, runs: pd.DataFrame, summary: pd.DataFrame, findings_md: str | None,
           paper_runs=None, replays=None) -> FsPath:
    """Re-run the worst trajectories (fixed base and relay, :func:`recording_replays`, unless
    given as ``replays``) and take the seed's scenario, and write recording.rrd."""
    from . import rerun_log

    trajs, pairs = recording_replays(sweep, runs, summary) if replays is None else replays
    trajs, pairs = list(trajs), list(pairs)
    (_, fixed), (_, relay) = reference_settings(sweep, summary)
    if paper_runs is not None:
        (traj, fr, rr_), arm, J_th = paper_runs
        trajs.append(dict(prefix="seed/fixed", run=fr, traj=traj, arm=arm, J_th=J_th, method="fixed",
                          label="seed's scenario, fixed base (fig. 6)", limits=drive_limits(fixed)))
        trajs.append(dict(prefix="seed/relay", run=rr_, traj=traj, arm=arm, J_th=J_th, method="relay",
                          label="seed's scenario, relay generator (fig. 8)", limits=drive_limits(relay)))
        pairs.insert(0, ("seed/fixed", "seed/relay", "seed's scenario: fixed vs relay (figs. 6 and 8)"))
    return rerun_log.write_recording(out / "recording.rrd", summary=summary, runs=runs, trajectories=trajs,
                                     findings_md=findings_md, pairs=pairs,
                                     recording_name=f"jaxik sweep {sweep.name}")


def recording_replays(sweep: Sweep, runs: pd.DataFrame, summary: pd.DataFrame) -> tuple[list, list]:
    """The recording's re-runs with full histories: the worst trajectories under the
    fixed base and the relay (:func:`replay_entries`) and, with an oracle, the
    worst-regret paths. Returns ``(entries, pairs)`` for :func:`record`."""
    from . import rerun_log

    (_, fixed), (relay_i, relay) = reference_settings(sweep, summary)
    trajs = []
    pairs = []
    worst = worst_rows(runs, relay_i, sweep.worst).reset_index(drop=True)
    base = [f"worst/{k + 1}-{row.family}-{row.trajectory}" for k, row in enumerate(worst.itertuples())]
    by_prefix = {}
    for family, rows in worst.groupby("family", sort=False):  # one replay call per family
        ids, b = rows["trajectory"].tolist(), [base[k] for k in rows.index]
        entries, _ = replay_entries(
            sweep, family, ids * 2, [fixed] * len(ids) + [relay] * len(ids),
            [f"{x}/{m}" for m in ("fixed", "relay") for x in b],
            [f"{family} #{i} ({m}), worst rank {k + 1}" for m in ("fixed", "relay") for k, i in zip(rows.index, ids)])
        by_prefix.update((e["prefix"], e) for e in entries)
    for k, (row, b) in enumerate(zip(worst.itertuples(), base)):
        trajs += [by_prefix[f"{b}/fixed"], by_prefix[f"{b}/relay"]]
        pairs.append((f"{b}/fixed", f"{b}/relay", f"worst {k + 1}: {row.family} #{row.trajectory}"))
    # Issue 9: the worst-regret paths (oracle-feasible, relay not clean), oracle plan beside relay.
    oracles = [s for s in sweep.build_settings() if s.method == "oracle"]
    if oracles:
        import jax

        from ._batch import sample_paths
        from ._replay import replay_rows
        from ._simulate import simulate

        def replay(family, i, st):
            fam = next(f for f in sweep.families if f.name == family)
            if st.method != "oracle":  # the row's own duration, as every replayed row
                r = replay_rows(fam, sweep.seed, [i], [st], steps=sweep.steps, dt=sweep.dt, dtype=sweep.dtype,
                                hold=sweep.hold)[0]
                return r.traj, r.run
            with jax.enable_x64(sweep.dtype == "float64"):  # a whole-path solver covers all steps
                traj = sample_paths(fam, sweep.seed, [i], sweep.steps, sweep.dt,
                                    speed=float(np.asarray(st.tool_speed)), dtype=sweep.dtype)[0]
                return traj, simulate(traj, st)

        extra, extra_pairs = rerun_log.regret_entries(rerun_log.regret_rows(runs, relay_i, sweep.worst), relay,
                                                      oracles[0], replay)
        trajs += extra
        pairs += extra_pairs
    return trajs, pairs


def paper_scenario(summary: pd.DataFrame, *, dt: float, dtype: str, family: str | None = None,
                   steps: int | None = None):
    """The seed's scenario (``jaxik.paper_path``) at the sweep's ``dt``, dtype and each
    setting's tool speed, under the representative fixed and relay settings of
    ``family`` (default: ``"paper"`` if the sweep has it, else the first family):
    ``((traj, fixed run, relay run), arm, J_th)``. ``python -m reports`` and
    ``jaxik.run_sweep`` both call it.

    ``steps`` (the sweep's): the path is sampled on at least that many points and run
    for its own length (``simulate(..., steps=n)``), so it shares the compiled program of
    the recording's replays instead of compiling one of its own per method; the runs and
    the returned trajectory are the path's own ``n`` steps either way."""
    import dataclasses

    import jax

    from ._paper import paper_path_spec, paper_steps
    from ._paths import sample
    from ._params import Settings
    from ._select import reference_pair
    from ._simulate import simulate
    from ._table import settings_from_row

    if family is None:
        family = "paper" if "paper" in set(summary["family"]) else (summary["family"].iloc[0] if len(summary) else None)
    fixed_row, relay_row = reference_pair(summary, family) if family is not None else (None, None)
    fixed = settings_from_row(fixed_row) if fixed_row is not None else None
    relay = settings_from_row(relay_row) if relay_row is not None else None
    if fixed is None:
        fixed = dataclasses.replace(relay if relay is not None else Settings(), method="fixed")
    if relay is None:
        relay = dataclasses.replace(fixed, method="relay")
    runs = []
    with jax.enable_x64(dtype == "float64"):
        sampled = {}
        for st in (fixed, relay):
            speed = float(np.asarray(st.tool_speed))
            if speed not in sampled:
                n = paper_steps(dt, speed)
                full = sample(paper_path_spec(dtype), max(n, int(steps or n)), dt, speed)
                cut = full if full.t.shape[0] == n else jax.tree.map(lambda x: jax.device_put(np.asarray(x)[:n]), full)
                sampled[speed] = n, full, cut
            n, full, traj = sampled[speed]
            runs.append((traj, simulate(full, st, steps=n)))
    (traj, fr), (_, rr_) = runs
    return (traj, fr, rr_), relay.arm, float(np.asarray(relay.gen.J_th))


# ---------------------------------------------------------------- the library entry point
@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the output folder and, on process 0, the products."""

    out: FsPath
    sweep: Sweep
    process_id: int
    stats: dict
    runs: pd.DataFrame | None = None
    summary: pd.DataFrame | None = None
    report: dict | None = None
    wall_s: float = 0.0

    @property
    def files(self) -> list[FsPath]:
        names = ("runs.parquet", "summary.csv", "summary.parquet", "recording.rrd", "report.html", "report.md",
                 "sweep.toml", "meta.json")
        return [self.out / n for n in names if (self.out / n).exists()]


def run_sweep(sweep, out=None, *, resume: bool = False, force: bool = False, overrides: dict | None = None,
              recording: bool = True, report: bool = True, paper: bool = True, progress=None,
              group=None, max_rows: int | None = None, stage=None) -> SweepResult:
    """Run a sweep into an output folder: parts, ``runs.parquet``, summary, report,
    recording and ``meta.json`` (what ``run_sweep.py`` does).

    Args:
        sweep: a sweep file's path or a :class:`jaxik.sweeps.Sweep`.
        out: the output folder (default ``runs/<name>-<timestamp>``, which never
            resolves outside ``runs/``); with ``resume``, the folder to complete (same
            sweep: its fingerprint is checked, every part verified).
        force: replace a previous jaxik run in ``out`` (a folder holding jaxik's marker
            only; any other non-empty folder is refused and left as it was).
        overrides: run-level keys replacing the file's (``trajectories``, ``seed``, ``dtype``).
        recording, report: write ``recording.rrd`` / ``report.html`` + ``report.md``.
        paper: re-simulate the seed's scenario (:func:`paper_scenario`) into both.
        progress: called as ``progress(trajectory_steps_done, total)`` after each chunk.
        group: a multi-process :class:`jaxik._distributed.Group` (from
            ``jaxik._distributed.start``); default: this process alone.
        max_rows: refuse a plan of more rows than this (default: what the machine's
            available memory allows, :func:`jaxik._folder.check_size`).
        stage: called as ``stage(text)`` before each output is written (process 0), so
            a caller can show what the run is doing after the last chunk.

    Everything is validated (:func:`preflight`) before the folder is created; process 0
    then holds the folder's exclusive lock until the run ends. Returns a
    :class:`SweepResult`. Raises :class:`jaxik.sweeps.SweepError` (bad sweep),
    :class:`jaxik._folder.FolderError` (bad folder or size; ``LockedError`` when another
    run writes the folder), :class:`RunError` (bad resume) or
    ``jaxik._distributed.DistributedError``; :class:`PartWarning` names parts recomputed
    on resume.
    """
    from . import _distributed as dist
    from ._sweep import load_sweep

    if resume and force:
        raise RunError("resume and force exclude each other")
    if max_rows is not None and (isinstance(max_rows, bool) or not isinstance(max_rows, int) or max_rows < 1):
        raise RunError(f"max_rows = {max_rows!r}: must be a positive integer")
    if not isinstance(sweep, Sweep):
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
        return _run(sweep, out, group, resume=resume, force=force, recording=recording, report=report,
                    paper=paper, progress=progress, max_rows=max_rows, checked=not multi, stage=stage)
    except BaseException as e:
        group.abort(str(e) if not isinstance(e, KeyboardInterrupt) else "interrupted")
        raise
    finally:
        if own_group:
            group.close()


def _timed(f, *args, **kwargs):
    """``(f(*args, **kwargs), seconds)``."""
    t0 = time.perf_counter()
    return f(*args, **kwargs), time.perf_counter() - t0


def _run(sweep: Sweep, out: FsPath, group, *, resume, force, recording, report, paper, progress,
         max_rows, checked, stage=None) -> SweepResult:
    """``checked``: :func:`preflight` ran already (one process); else process 0 runs it here."""
    with contextlib.ExitStack() as claim:

        def prepare():  # process 0 only, once every process has shown the same sweep
            if not checked:
                preflight(sweep, out, resume=resume, force=force, max_rows=max_rows)
            # The lock is held from here to the end of the run (the ExitStack closes it).
            mode = claim.enter_context(_folder.claim_folder(out, force=force, resume=resume))
            return prepare_folder(out, sweep, mode)

        return _run_claimed(sweep, out, group, prepare, recording=recording, report=report, paper=paper,
                            progress=progress, stage=stage)


def _run_claimed(sweep: Sweep, out: FsPath, group, prepare, *, recording, report, paper, progress,
                 stage=None) -> SweepResult:
    import datetime as _dt

    t_start = time.perf_counter()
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
    # The re-runs with full histories (the seed's scenario, the recording's worst rows)
    # in a second thread while this one draws the report: they compile and run simulate
    # with the GIL mostly released, so on 2 cores their ~6 s overlap the report's drawing
    # (benchmarks/README.md, "The main job end to end").
    sims = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="jaxik-replays")
    paper_f = (sims.submit(_timed, paper_scenario, summary, dt=sweep.dt, dtype=sweep.dtype, steps=sweep.steps)
               if paper and (report or recording) else None)
    replays_f = sims.submit(_timed, recording_replays, sweep, runs, summary) if recording else None
    sims.shutdown(wait=False)
    rep = None
    if report:
        import reports

        # The same report as `python -m reports DIR` (which re-simulates the seed's scenario
        # unless meta.json says "paper": false), given the summary and the scenario.
        write_meta(out, sweep, {"paper": bool(paper)})
        begin("report.html, report.md and figures/")
        rep = reports.build_report(out, summary=summary, simulate_paper=None if paper else False,
                                   paper_runs=(lambda: paper_f.result()[0][0][1:]) if paper_f else None)
        lap("report_s")
    if recording:
        begin("recording.rrd")
        scenario = None
        if paper_f:
            scenario, cost["paper_scenario_s"] = paper_f.result()
        replays, cost["replays_s"] = replays_f.result()
        rrd = record(out, sweep, runs, summary, rep.get("findings_md") if rep else None, paper_runs=scenario,
                     replays=replays)
        lap("recording_s")
        stats = {**stats, "recording_bytes": rrd.stat().st_size}
    wall = time.perf_counter() - t_start
    # Each output's cost (issue 11 item 3): seconds per stage, the report's own breakdown
    # (its figures, paths and the seed's scenario, which the recording reuses) and sizes.
    outputs = {**cost, "report_parts_s": (rep or {}).get("cost", {}), "bytes": output_sizes(out),
               "peak_rss_mb_after": peaks}
    write_meta(out, sweep, {**environment(), "wall_s": wall, **stats, "rows": len(runs), "paper": bool(paper),
                            "started_at": started_at, "command": list(sys.argv), "git_dirty": git_dirty(),
                            "total_compile_s": compile_seconds() - compile0, "peak_rss_mb": peak_rss_mb(),
                            "outputs": outputs,
                            "completed_at": _dt.datetime.now().isoformat(timespec="seconds")})
    result.runs, result.summary, result.report, result.wall_s = runs, summary, rep, wall
    return result


# ---------------------------------------------------------------- helpers of the CLI
def check_process_args(coordinator, num_processes, process_id, distributed, out) -> None:
    """The multi-process options, checked before JAX starts (``RunError``)."""
    multi = any(v is not None for v in (coordinator, num_processes, process_id))
    if multi:
        if coordinator is None or num_processes is None or process_id is None:
            raise RunError("a multi-process run needs --coordinator, --num-processes and --process-id together")
        if num_processes < 1:
            raise RunError(f"--num-processes {num_processes}: must be >= 1")
        if not 0 <= process_id < num_processes:
            raise RunError(f"--process-id {process_id}: must lie in [0, {num_processes})")
        if ":" not in coordinator:
            raise RunError(f"--coordinator {coordinator!r}: must be HOST:PORT")
    if (multi or distributed) and out is None:
        raise RunError("a multi-process run needs --out DIR (or --resume DIR): the same folder, on a file system "
                       "shared by every process")


# A day: longer than any cluster's start-up, and far inside the runtime's 32-bit
# millisecond timeouts (jaxik._distributed.FOREVER_S).
MAX_CONNECT_TIMEOUT_S = 86400


def check_cli_args(args) -> None:
    """The options of ``run_sweep.py`` that need no sweep (``RunError``)."""
    if args.force and args.resume:
        raise RunError("--force and --resume exclude each other")
    if args.trajectories is not None and args.trajectories < 1:
        raise RunError(f"--trajectories {args.trajectories}: must be >= 1")
    if args.seed is not None and not 0 <= args.seed < 2**32:
        raise RunError(f"--seed {args.seed}: must lie in [0, 2**32)")
    if getattr(args, "max_rows", None) is not None and args.max_rows < 1:
        raise RunError(f"--max-rows {args.max_rows}: must be >= 1")
    if not 0 < args.connect_timeout <= MAX_CONNECT_TIMEOUT_S:
        raise RunError(f"--connect-timeout {args.connect_timeout}: must lie in (0, {MAX_CONNECT_TIMEOUT_S}] seconds")
    check_process_args(args.coordinator, args.num_processes, args.process_id, args.distributed,
                       args.resume or args.out)


class _Bar:
    """A tqdm bar as a ``progress(done, total)`` callable."""

    def __init__(self, desc: str):
        from tqdm import tqdm

        self.bar = tqdm(unit="step", unit_scale=True, dynamic_ncols=True, desc=desc)

    def __call__(self, done: int, total: int) -> None:
        self.bar.total = total
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        self.bar.close()


def progress_bar(sweep: Sweep, group) -> _Bar:
    tag = f" [process {group.process_id}/{group.num_processes}]" if group.num_processes > 1 else ""
    return _Bar(sweep.name + tag)


def default_out(sweep: Sweep, root="runs") -> FsPath:
    """``runs/<name>-<timestamp>``: one folder right under ``root``, whatever the name
    (:func:`jaxik._folder.default_out` refuses a name that would lead elsewhere)."""
    import datetime as _dt

    return _folder.default_out(sweep.name, root, suffix=f"-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}")


# XLA CPU's older fusion pipeline, for float32 sweeps. Measured on the 2-core CPU
# (2026-12-16, relay f32 run_batch 4096 x 3000, 2 host devices, four runs each): first
# call 5.2-6.2 against 6.6-7.1 s, peak memory 390-395 against 609-618 MB, warm 6.9-7.8
# against 7.0-7.5 M trajectory-steps/s, the same rows (the default sweep's 6000 x 122
# columns bit-identical; the suite passes under it). Never for float64: there it computes
# a wrong forward-mode tangent (the gradient resolver's slope, tests/test_gradient.py).
LEGACY_FUSION = "--xla_cpu_use_fusion_emitters=false"


def fast_compile_flags(sweep: Sweep, flags: str) -> str:
    """``XLA_FLAGS`` for ``sweep``: ``flags`` plus XLA CPU's legacy fusion for a float32
    sweep, unless ``flags`` already names ``xla_cpu_use_fusion_emitters`` (the user's
    choice wins)."""
    if "xla_cpu_use_fusion_emitters" in flags or sweep.dtype != "float32":
        return flags
    return f"{flags} {LEGACY_FUSION}".strip()


def use_fast_compile(sweep: Sweep) -> bool:
    """Set :func:`fast_compile_flags` in ``XLA_FLAGS`` before JAX starts its backends (the
    CLI's choice; meta.json records the flags). Returns whether it changed them."""
    from jax._src import xla_bridge

    flags = os.environ.get("XLA_FLAGS", "")
    new = fast_compile_flags(sweep, flags)
    if new == flags or xla_bridge.backends_are_initialized():
        return False
    os.environ["XLA_FLAGS"] = new
    return True


def use_compile_cache(cache: str | None) -> None:
    """JAX's persistent compile cache in ``cache`` (default ``~/.cache/jaxik/xla``; ``"off"``: none)."""
    import jax

    cache = cache or str(FsPath.home() / ".cache" / "jaxik" / "xla")
    if cache != "off":
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _ci(r, name: str) -> str:
    """``52.2% [49.1, 55.3]`` from a summary row; the upper bound at k = 0 keeps its decimal."""
    return f"{getattr(r, name + '_rate'):6.1%} [{getattr(r, name + '_lo'):.1%}, {getattr(r, name + '_hi'):.1%}]"


def _table(head, cols) -> list[str]:
    widths = [max(len(h), *(len(c[i]) for c in cols)) for i, h in enumerate(head)]
    line = lambda row: "  ".join(v.ljust(w) for v, w in zip(row, widths)).rstrip()  # noqa: E731
    return [line(head), "  ".join("-" * w for w in widths), *map(line, cols)]


def summary_text(result: SweepResult) -> str:
    """The terminal tables of a finished run (the success levels, strictest first, with
    their 95 % Wilson intervals over n; then joint reversals, peak joint speed against
    its limit and base switches) and the list of files and folders written. The fixed
    base reads no generator parameter: its J_th and q7_dot print as "-"."""
    from ._metrics import LEVELS

    sweep, summary, stats = result.sweep, result.summary, result.stats
    lv = [k for k in reversed(LEVELS) if f"{k}_rate" in summary]
    rows1, rows2 = [], []
    for r in summary.itertuples():
        fixed = r.method == "fixed"
        ident = (r.family, str(r.setting), str(getattr(r, "label", "")), r.method,
                 "-" if fixed else f"{r.J_th:g}", "-" if fixed else f"{r.q7_dot:g}", str(r.n))
        rows1.append((*ident, *(_ci(r, k) for k in lv), f"{r.jump_rate:6.1%}", f"{r.violation_rate:6.1%}"))
        g = lambda c, f="{:.3g}": f.format(getattr(r, c)) if hasattr(r, c) else "-"  # noqa: E731
        rows2.append((r.family, str(r.setting), str(getattr(r, "label", "")),
                      f"{g('reversal_rate_max_mean')} / {g('reversal_rate_max_p95')} / {g('reversal_rate_max_max')}",
                      f"{g('speed_ratio_p95')} / {g('speed_ratio_max')}",
                      "-" if fixed else f"{g('base_switch_rate_mean')} / {g('base_switch_rate_max')}",
                      "-" if fixed else f"{r.base_travel_median:.2f}"))
    head1 = ("family", "set", "label", "method", "J_th", "q7_dot", "n", *(f"{k} [95% CI]" for k in lv), "jump",
             "violation")
    head2 = ("family", "set", "label", "worst joint reversals/s mean / p95 / max", "peak speed/limit p95 / max",
             "base switches/s mean / max", "base travel (m, median)")
    lines = ["", *_table(head1, rows1), "", *_table(head2, rows2)]
    nf = len(sweep.families)
    rate = f"; {stats['steps_per_s'] / 1e6:.2f} M trajectory-steps/s" if stats.get("steps_per_s") else ""
    folders = [result.out / d for d in ("figures", PARTS) if (result.out / d).is_dir()]
    lines += ["", f"{len(result.runs)} rows ({sweep.trajectories} trajectories x {len(sweep.settings)} settings x "
              f"{nf} famil{'y' if nf == 1 else 'ies'}), {sweep.steps} steps each, in {result.wall_s:.1f} s{rate}",
              f"written to {result.out}/:", *(f"  {p}" for p in result.files),
              *(f"  {p}/ ({sum(1 for _ in p.iterdir())} files)" for p in folders)]
    return "\n".join(lines)
