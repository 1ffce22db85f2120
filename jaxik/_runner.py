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
    from ._batch import assemble, run_chunk, stack_settings
    from ._table import settings_columns

    table = stack_settings(sweep.build_settings())
    plan = sweep_plan(sweep)
    sframe = pd.DataFrame(settings_columns(table))
    labels = np.array([s.get("label", "") for s in sweep.settings], dtype=object)
    parts = out / PARTS
    pending = [t for t in todo if not (parts / t.part_name(sweep)).is_file()]
    rows_done = 0
    t0 = time.perf_counter()
    for t in pending:
        fam = sweep.families[t.family_index]
        cols = run_chunk(fam, plan, t.chunk, table, seed=sweep.seed, steps=sweep.steps, dt=sweep.dt,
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
SUMMARY_COLUMNS = ("family", "setting", "label", "trajectory", "jumps", "base_direction_changes")


def load_runs(out: FsPath) -> pd.DataFrame:
    """The columns of ``runs.parquet`` that the end of a run needs."""
    import pyarrow.parquet as pq

    from ._stats import RATES, REALS
    from ._table import SETTING_COLUMNS

    names = set(pq.read_schema(out / "runs.parquet").names)
    want = [*SUMMARY_COLUMNS, *SETTING_COLUMNS, *RATES, *REALS]
    return pd.read_parquet(out / "runs.parquet", columns=[c for c in dict.fromkeys(want) if c in names])


def summarize_runs(out: FsPath, runs: pd.DataFrame) -> pd.DataFrame:
    from ._stats import summarize

    summary = summarize(runs, by=("family", "setting"))
    labels = runs.groupby("setting")["label"].first()
    summary.insert(2, "label", labels.reindex(summary["setting"]).to_numpy())
    summary.to_csv(out / "summary.csv", index=False)
    summary.to_parquet(out / "summary.parquet", index=False)
    return summary


def reference_settings(sweep: Sweep):
    """The (fixed, relay) settings used to re-simulate trajectories for the recording:
    the first relay setting (the fixed base if the sweep has none) and the first fixed
    setting (else the relay's own settings with the generator off)."""
    import dataclasses

    built = sweep.build_settings()
    relay = next((i for i, s in enumerate(sweep.settings) if s.get("method", "relay") == "relay"), None)
    fixed = next((i for i, s in enumerate(sweep.settings) if s.get("method", "relay") == "fixed"), None)
    r = built[relay] if relay is not None else None
    f = built[fixed] if fixed is not None else dataclasses.replace(r, gen=dataclasses.replace(r.gen, enabled=False))
    if r is None:
        r = dataclasses.replace(f, gen=dataclasses.replace(f.gen, enabled=True))
    return (fixed, f), (relay, r)


def worst_rows(runs: pd.DataFrame, setting: int | None, k: int) -> pd.DataFrame:
    """The report's criterion for "worst": not clean first, then the largest contour error."""
    rows = runs if setting is None else runs[runs["setting"] == setting]
    order = rows.assign(_ok=rows["clean"].astype(int)).sort_values(["_ok", "contour_max"], ascending=[True, False])
    return order.head(k)


def record(out: FsPath, sweep: Sweep, runs: pd.DataFrame, summary: pd.DataFrame, findings_md: str | None,
           paper_runs=None) -> FsPath:
    """Re-simulate the worst trajectories and the seed's scenario, and write recording.rrd."""
    from . import rerun_log
    from ._batch import sample_paths
    from ._simulate import simulate

    (fixed_i, fixed), (relay_i, relay) = reference_settings(sweep)
    trajs = []
    pairs = []
    for rank, row in enumerate(worst_rows(runs, relay_i, sweep.worst).itertuples()):
        fam = next(f for f in sweep.families if f.name == row.family)
        base = f"worst/{rank + 1}-{row.family}-{row.trajectory}"
        for method, st in (("fixed", fixed), ("relay", relay)):
            traj = sample_paths(fam, sweep.seed, [row.trajectory], sweep.steps, sweep.dt,
                                speed=float(np.asarray(st.tool_speed)), dtype=sweep.dtype)[0]
            run = simulate(traj, st.arm, st.gen, st.drive, st.metric)
            label = f"{row.family} #{row.trajectory} ({method}), worst rank {rank + 1}"
            trajs.append((f"{base}/{method}", run, traj, st.arm, float(np.asarray(st.gen.J_th)), label))
        pairs.append((f"{base}/fixed", f"{base}/relay", f"worst {rank + 1}: {row.family} #{row.trajectory}"))
    if paper_runs is not None:
        (traj, fr, rr_), arm, J_th = paper_runs
        trajs.append(("seed/fixed", fr, traj, arm, J_th, "seed's scenario, fixed base (fig. 6)"))
        trajs.append(("seed/relay", rr_, traj, arm, J_th, "seed's scenario, relay generator (fig. 8)"))
        pairs.insert(0, ("seed/fixed", "seed/relay", "seed's scenario: fixed vs relay (figs. 6 and 8)"))
    return rerun_log.write_recording(out / "recording.rrd", summary=summary, runs=runs, trajectories=trajs,
                                     findings_md=findings_md, pairs=pairs,
                                     recording_name=f"jaxik sweep {sweep.name}")


def paper_scenario(sweep: Sweep):
    """The seed's scenario with the sweep's reference settings: (traj, fixed run, relay run), arm, J_th."""
    from ._paper import paper_path
    from ._simulate import simulate

    (_, fixed), (_, relay) = reference_settings(sweep)
    import jax

    with jax.enable_x64(sweep.dtype == "float64"):
        traj = paper_path(dt=sweep.dt)
        fr = simulate(traj, fixed.arm, fixed.gen, fixed.drive, fixed.metric)
        rr_ = simulate(traj, relay.arm, relay.gen, relay.drive, relay.metric)
    return (traj, fr, rr_), relay.arm, float(np.asarray(relay.gen.J_th))
