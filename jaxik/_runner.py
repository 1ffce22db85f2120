"""Running a sweep into an output folder: chunk parts, merge, summary, recording, report.

The data flows one way: sweep file → settings → batch kernel (chunks written as they
finish under ``parts/``) → ``runs.parquet`` → summary, recording and report. A folder's
``sweep.toml`` and ``meta.json`` record what it holds, so ``resume`` finishes only the
missing chunks and refuses a folder written by a different sweep.
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np
import pandas as pd

from ._sweep import Sweep

PARTS = "parts"


class RunError(RuntimeError):
    """A run that cannot proceed (bad output folder, mismatched resume...); exit code 2."""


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


def prepare_folder(out: FsPath, sweep: Sweep, *, force: bool, resume: bool) -> None:
    """Create (or check, on resume) the output folder and record the sweep in it."""
    meta = out / "meta.json"
    if resume:
        if not out.is_dir():
            raise RunError(f"--resume {out}: no such folder")
        if not meta.is_file():
            raise RunError(f"--resume {out}: no meta.json, not a jaxik run folder")
        recorded = json.loads(meta.read_text()).get("fingerprint")
        if recorded != sweep.fingerprint():
            raise RunError(f"--resume {out}: the folder was written by a different sweep "
                           f"(fingerprint {recorded}, this sweep {sweep.fingerprint()}); nothing was changed")
        return
    if out.exists() and any(out.iterdir()):
        if not force:
            raise RunError(f"output folder {out} exists; pass --force to overwrite it or --resume {out} to complete it")
        if meta.is_file():
            # Only a previous run's own outputs are removed.
            for name in ("runs.parquet", "summary.csv", "summary.parquet", "recording.rrd", "report.html", "report.md"):
                (out / name).unlink(missing_ok=True)
            for p in (out / PARTS).glob("*.parquet") if (out / PARTS).is_dir() else ():
                p.unlink()
    (out / PARTS).mkdir(parents=True, exist_ok=True)
    (out / "sweep.toml").write_text(sweep.source)
    write_meta(out, sweep, {})


def write_meta(out: FsPath, sweep: Sweep, extra: dict) -> dict:
    meta_path = out / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    meta.update({
        "sweep": sweep.name, "sweep_file": sweep.path, "fingerprint": sweep.fingerprint(),
        "seed": sweep.seed, "dtype": sweep.dtype, "trajectories": sweep.trajectories,
        "settings": len(sweep.settings), "families": [f.name for f in sweep.families],
        "steps": sweep.steps, "dt": sweep.dt, "chunk_size": sweep.chunk_size,
    })
    meta.update(extra)
    tmp = meta_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(meta, indent=2, default=str))
    tmp.replace(meta_path)
    return meta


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
    pending = [t for t in todo if not (parts / t.part_name(sweep)).is_file()]
    rows_done = 0
    t0 = time.perf_counter()
    for t in pending:
        fam = sweep.families[t.family_index]
        cols = run_chunk(fam, plan, t.chunk, groups, seed=sweep.seed, steps=sweep.steps, dt=sweep.dt,
                         dtype_name=sweep.dtype)
        df = assemble(cols, sframe, fam.name, sweep.seed)
        df.insert(5, "label", labels[df["setting"].to_numpy()])
        tmp = parts / (t.part_name(sweep) + ".tmp")
        df.to_parquet(tmp, index=False)
        tmp.replace(parts / t.part_name(sweep))  # a part exists only once complete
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
    """Stream every part (in task order) into ``runs.parquet``, one part in memory at a time."""
    import pyarrow.parquet as pq

    missing = missing_parts(out, sweep)
    if missing:
        raise RunError(f"{out}: {len(missing)} chunk(s) missing, e.g. {missing[0].part_name(sweep)}; "
                       f"complete them with --resume {out}")
    tmp = out / "runs.parquet.tmp"
    writer = None
    try:
        for t in tasks(sweep):
            table = pq.read_table(out / PARTS / t.part_name(sweep))
            if writer is None:
                writer = pq.ParquetWriter(tmp, table.schema)
            writer.write_table(table.cast(writer.schema))
    finally:
        if writer is not None:
            writer.close()
    tmp.replace(out / "runs.parquet")


# The columns that the summary, the recording's overview and the choice of the worst
# trajectories read: loading only these keeps the end of a large sweep small.
SUMMARY_COLUMNS = ("family", "setting", "label", "trajectory", "jumps", "base_direction_changes",
                   "smooth", "drivable")


def load_runs(out: FsPath) -> pd.DataFrame:
    """The columns of ``runs.parquet`` that the end of a run needs."""
    import pyarrow.parquet as pq

    from ._stats import RATES, REALS
    from ._table import setting_columns

    names = set(pq.read_schema(out / "runs.parquet").names)
    want = [*SUMMARY_COLUMNS, *setting_columns(), *RATES, *REALS]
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
    sweep's dtype (:func:`jaxik._replay.replay_rows`: the batch kernel's computation, so
    each run's metrics are the row's): ``(entries, replays)``, the entries for
    :func:`jaxik.rerun_log.write_recording` and the :class:`jaxik._replay.Replay` of each."""
    from ._replay import replay_rows

    fam = next(f for f in sweep.families if f.name == family)
    reps = replay_rows(fam, sweep.seed, list(trajectories), list(settings), steps=sweep.steps, dt=sweep.dt,
                       dtype=sweep.dtype)
    entries = [dict(prefix=p, run=r.run, traj=r.traj, arm=st.arm, J_th=float(np.asarray(st.gen.J_th)), label=lab,
                    method=st.method, limits=drive_limits(st))
               for p, r, st, lab in zip(prefixes, reps, settings, labels)]
    return entries, reps


def record(out: FsPath, sweep: Sweep, runs: pd.DataFrame, summary: pd.DataFrame, findings_md: str | None,
           paper_runs=None) -> FsPath:
    """Re-run the worst trajectories (fixed base and relay, :func:`replay_entries`) and take
    the seed's scenario, and write recording.rrd."""
    from . import rerun_log

    (fixed_i, fixed), (relay_i, relay) = reference_settings(sweep, summary)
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


def paper_scenario(summary: pd.DataFrame, *, dt: float, dtype: str, family: str | None = None):
    """The seed's scenario (``jaxik.paper_path``) at the sweep's ``dt``, dtype and each
    setting's tool speed, under the representative fixed and relay settings of
    ``family`` (default: ``"paper"`` if the sweep has it, else the first family):
    ``((traj, fixed run, relay run), arm, J_th)``. ``python -m reports`` and
    ``jaxik.run_sweep`` both call it."""
    import dataclasses

    import jax

    from ._paper import paper_path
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
        for st in (fixed, relay):
            traj = paper_path(dt=dt, speed=float(np.asarray(st.tool_speed)), dtype=dtype)
            runs.append((traj, simulate(traj, st)))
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
              group=None) -> SweepResult:
    """Run a sweep into an output folder: parts, ``runs.parquet``, summary, report,
    recording and ``meta.json`` (what ``run_sweep.py`` does).

    Args:
        sweep: a sweep file's path or a :class:`jaxik.sweeps.Sweep`.
        out: the output folder (default ``runs/<name>-<timestamp>``); with ``resume``,
            the folder to complete (same sweep: its fingerprint is checked).
        force: overwrite a previous run's outputs in ``out``.
        overrides: run-level keys replacing the file's (``trajectories``, ``seed``, ``dtype``).
        recording, report: write ``recording.rrd`` / ``report.html`` + ``report.md``.
        paper: re-simulate the seed's scenario (:func:`paper_scenario`) into both.
        progress: called as ``progress(trajectory_steps_done, total)`` after each chunk.
        group: a multi-process :class:`jaxik._distributed.Group` (from
            ``jaxik._distributed.start``); default: this process alone.

    Returns a :class:`SweepResult`. Raises :class:`jaxik.sweeps.SweepError` (bad sweep),
    :class:`RunError` (bad folder) or ``jaxik._distributed.DistributedError``.
    """
    import datetime as _dt

    from . import _distributed as dist
    from ._sweep import load_sweep

    if resume and force:
        raise RunError("resume and force exclude each other")
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep, overrides)
    elif overrides:
        raise RunError("overrides apply to a sweep file; pass them to jaxik.load_sweep for a Sweep")
    if out is None:
        if resume:
            raise RunError("resume needs the folder to complete (out)")
        out = FsPath("runs") / f"{sweep.name}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    out = FsPath(out)
    own_group = group is None
    group = dist.start() if own_group else group
    try:
        return _run(sweep, out, group, resume=resume, force=force, recording=recording, report=report,
                    paper=paper, progress=progress)
    except BaseException as e:
        group.abort(str(e) if not isinstance(e, KeyboardInterrupt) else "interrupted")
        raise
    finally:
        if own_group:
            group.close()


def _run(sweep: Sweep, out: FsPath, group, *, resume, force, recording, report, paper, progress) -> SweepResult:
    import datetime as _dt

    t_start = time.perf_counter()
    all_tasks = tasks(sweep)

    def prepare():  # process 0 only, once every process has shown the same sweep
        prepare_folder(out, sweep, force=force, resume=resume)
        return [i for i, t in enumerate(all_tasks) if not (out / PARTS / t.part_name(sweep)).is_file()]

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
    group.done()
    result = SweepResult(out=out, sweep=sweep, process_id=group.process_id, stats=stats)
    if group.process_id != 0:
        return result
    group.wait_all(timeout_s=None)

    merge(out, sweep)
    runs = load_runs(out)
    summary = summarize_runs(out, runs)  # computed once, passed on
    rep = None
    if report:
        import reports

        # The same call as `python -m reports DIR` (the folder has meta.json: the seed's
        # scenario is re-simulated), given the summary computed above.
        rep = reports.build_report(out, summary=summary, simulate_paper=None if paper else False)
    if recording:
        scenario = None
        if paper:
            scenario = (rep or {}).get("paper") or paper_scenario(summary, dt=sweep.dt, dtype=sweep.dtype)
        t_rec = time.perf_counter()
        rrd = record(out, sweep, runs, summary, rep.get("findings_md") if rep else None, paper_runs=scenario)
        stats = {**stats, "recording_s": time.perf_counter() - t_rec, "recording_bytes": rrd.stat().st_size}
    wall = time.perf_counter() - t_start
    write_meta(out, sweep, {**environment(), "wall_s": wall, **stats, "rows": len(runs),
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


def check_cli_args(args) -> None:
    """The options of ``run_sweep.py`` that need no sweep (``RunError``)."""
    if args.force and args.resume:
        raise RunError("--force and --resume exclude each other")
    if args.trajectories is not None and args.trajectories < 1:
        raise RunError(f"--trajectories {args.trajectories}: must be >= 1")
    if args.seed is not None and args.seed < 0:
        raise RunError(f"--seed {args.seed}: must be >= 0")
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


def default_out(sweep: Sweep) -> FsPath:
    import datetime as _dt

    return FsPath("runs") / f"{sweep.name}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"


def use_compile_cache(cache: str | None) -> None:
    """JAX's persistent compile cache in ``cache`` (default ``~/.cache/jaxik/xla``; ``"off"``: none)."""
    import jax

    cache = cache or str(FsPath.home() / ".cache" / "jaxik" / "xla")
    if cache != "off":
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def summary_text(result: SweepResult) -> str:
    """The terminal table of a finished run and the list of files written."""
    sweep, summary, stats = result.sweep, result.summary, result.stats
    cols = []
    for r in summary.itertuples():
        cols.append((
            r.family, str(r.setting), str(getattr(r, "label", "")), r.method,
            f"{r.J_th:g}", f"{r.q7_dot:g}",
            f"{r.clean_rate:6.1%} [{r.clean_lo:.1%}, {r.clean_hi:.1%}]",
            f"{r.jump_rate:6.1%}", f"{r.violation_rate:6.1%}", f"{r.base_travel_median:.2f}",
        ))
    head = ("family", "set", "label", "method", "J_th", "q7_dot", "clean completion [95% CI]", "jump", "violation",
            "base travel (m, median)")
    widths = [max(len(h), *(len(c[i]) for c in cols)) for i, h in enumerate(head)]
    line = lambda row: "  ".join(v.ljust(w) for v, w in zip(row, widths))  # noqa: E731
    lines = ["", line(head), "  ".join("-" * w for w in widths), *map(line, cols)]
    nf = len(sweep.families)
    rate = f"; {stats['steps_per_s'] / 1e6:.2f} M trajectory-steps/s" if stats.get("steps_per_s") else ""
    lines += ["", f"{len(result.runs)} rows ({sweep.trajectories} trajectories x {len(sweep.settings)} settings x "
              f"{nf} famil{'y' if nf == 1 else 'ies'}), {sweep.steps} steps each, in {result.wall_s:.1f} s{rate}",
              f"written to {result.out}/:", *(f"  {p}" for p in result.files)]
    return "\n".join(lines)
