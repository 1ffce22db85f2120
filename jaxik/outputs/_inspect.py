"""Inspect any row of a run folder: re-run it with full histories into its own recording.

``python -m jaxik.inspect DIR --trajectory 813 --setting 3`` (or ``python run_sweep.py
inspect DIR ...``) reads the folder's ``sweep.toml`` and ``meta.json`` (the seed, dtype
and trajectory count the run used; its fingerprint must match), re-runs row
(family, trajectory, setting) with :func:`jaxik.batch._replay.replay_rows` — the batch
kernel's computation, in the sweep's dtype — and writes a ``.rrd`` with the same views as
the worst-K replays of ``recording.rrd``: the row's method beside the fixed base on the
same path (the pair view) and, where :func:`jaxik.oracle` exists, the oracle's plan
replayed beside it. It then compares every metric column of the replay with the row in
``runs.parquet`` and prints the comparison: the replay equals the row in float64; in
float32 its integer, boolean and stop columns do and its real ones agree to rounding
(see jaxik/batch/_replay.py; tests/test_inspect.py).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from jaxik.core._text import md_cell, md_text
from jaxik.runs import _folder
from jaxik.runs._sweep import SweepError, load_sweep
from jaxik.batch._table import metrics_columns
from jaxik.core import _registry as _methods
from jaxik.outputs._recording import drive_limits, replay_entries
from jaxik.outputs._rerun_write import write_recording
from jaxik.methods import _oracle
from jaxik.batch._replay import plan_run


class InspectError(ValueError):
    """A row or folder that cannot be inspected; the CLI prints it and exits 2."""


@dataclass
class Inspection:
    """What :func:`inspect_row` did."""

    path: Path  # the .rrd written
    row: pd.Series  # the row of runs.parquet
    replayed: dict  # metric column -> the replay's value
    differences: dict  # metric column -> (row's value, replay's value), where they differ
    oracle: dict | None  # feasible, J_star, blocking, progress of the oracle, if computed


def _load(folder: Path):
    if not folder.is_dir():
        raise InspectError(f"{folder}: no such folder")
    if not (folder / "sweep.toml").is_file():
        raise InspectError(f"{folder}: no sweep.toml, not a jaxik run folder")
    if not (folder / "runs.parquet").is_file():
        raise InspectError(f"{folder}: no runs.parquet (an unfinished run? complete it with --resume {folder})")
    meta = {}
    if (folder / "meta.json").is_file():
        try:
            meta = json.loads((folder / "meta.json").read_text())
        except (OSError, ValueError) as e:
            why = e.strerror if isinstance(e, OSError) else f"not valid JSON ({str(e).splitlines()[0]})"
            raise InspectError(f"{folder}/meta.json: cannot be read: {why}; the folder was damaged after the run") \
                from None
        if not isinstance(meta, dict):
            raise InspectError(f"{folder}/meta.json: not a JSON object ({type(meta).__name__}); the folder was damaged "
                               "after the run")
    over = {k: meta[k] for k in ("seed", "dtype", "trajectories") if k in meta}
    try:
        sweep = load_sweep(folder / "sweep.toml", over)
    except SweepError as e:
        raise InspectError(f"{folder}/sweep.toml: {e}") from None
    if "fingerprint" in meta and meta["fingerprint"] != sweep.fingerprint():
        raise InspectError(f"{folder}: sweep.toml and meta.json disagree (fingerprint {sweep.fingerprint()} vs "
                           f"{meta['fingerprint']}); the folder was changed after the run")
    return sweep


def _same(a, b, rtol: float = 0.0, atol: float = 0.0) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return str(a) == str(b)
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind == "f" or b.dtype.kind == "f":
        a, b = a.astype(np.float64), b.astype(np.float64)
        return bool(a == b or (np.isnan(a) and np.isnan(b)) or abs(a - b) <= atol + rtol * max(abs(a), abs(b)))
    return bool(a == b)


def compare(row: pd.Series, metrics, extras: dict | None = None, rtol: float = 0.0,
            atol: float = 0.0) -> tuple[dict, dict]:
    """Every metric column of a replay (``jaxik.table.metrics_columns`` of its metrics,
    plus the method's extra metrics) against ``row``: ``(replayed, differences)``; real
    columns within ``atol + rtol·|x|`` count as equal, every other column must be equal."""


    cols = {k: v[0] for k, v in metrics_columns(jax.tree.map(lambda x: np.asarray(x)[None], metrics)).items()}
    cols.update(extras or {})
    replayed = {k: (v.item() if hasattr(v, "item") else v) for k, v in cols.items() if k in row.index}
    diff = {k: (row[k], v) for k, v in replayed.items() if not _same(row[k], v, rtol, atol)}
    return replayed, diff


def inspect_row(folder, trajectory: int, setting: int, *, family: str | None = None, out=None,
                oracle: bool = True, fixed: bool = True) -> Inspection:
    """Re-run one row of a run folder into its own recording.

    Args:
        folder: a finished run folder (``sweep.toml``, ``meta.json``, ``runs.parquet``).
        trajectory, setting: the row's ids (columns ``trajectory`` and ``setting``).
        family: the row's family (needed only when the sweep has several).
        out: the ``.rrd`` to write (default ``DIR/inspect/<family>-<trajectory>-s<setting>.rrd``).
        oracle: also run :func:`jaxik.oracle` on the path and replay its plan beside the row.
        fixed: also show the fixed base on the same path (skipped when the row is fixed).

    Raises :class:`InspectError` for a bad folder or a row it does not hold.
    """
    folder = Path(folder)
    sweep = _load(folder)
    names = [f.name for f in sweep.families]
    if family is None:
        if len(names) > 1:
            raise InspectError(f"the sweep has families {names}: name one with --family")
        family = names[0]
    if family not in names:
        raise InspectError(f"--family {family!r}: the sweep's families are {names}")
    for key, value, n in (("--setting", setting, len(sweep.settings)), ("--trajectory", trajectory, None)):
        of = ""
        if n is None:  # the setting's own trajectories (its group's `trajectories`, ids 0..n-1)
            n = sweep.setting_counts()[int(setting)]
            of = f" (setting {setting} ran {n} of the {sweep.trajectories} trajectories)" if n < sweep.trajectories else ""
        if not isinstance(value, (int, np.integer)) or not 0 <= value < n:
            raise InspectError(f"{key} {value!r}: must be an integer in [0, {n}){of}")
    out = _out_path(folder, out, f"{family}-{trajectory}-s{setting}.rrd")  # checked before the replay
    try:
        table = pq.read_table(folder / "runs.parquet",
                              filters=[("family", "=", family), ("trajectory", "=", int(trajectory)),
                                       ("setting", "=", int(setting))]).to_pandas()
    except (OSError, ValueError, pa.ArrowException) as e:  # a truncated or foreign file
        raise InspectError(f"{folder}/runs.parquet: cannot be read as a parquet table ({type(e).__name__}: "
                           f"{str(e).splitlines()[0] if str(e) else e!r})") from None
    if len(table) != 1:
        raise InspectError(f"{folder}/runs.parquet holds {len(table)} rows for family {family!r}, trajectory "
                           f"{trajectory}, setting {setting}")
    row = table.iloc[0]
    st = sweep.build_settings()[int(setting)]
    if not _methods.get(st.method).is_step:
        raise InspectError(f"setting {setting} uses method {st.method!r}, a whole-path solver: its rows have no "
                           "per-step history to replay")
    label = str(row.get("label", "") or st.method)
    tag = f"{family} #{trajectory}, setting {setting} ({label})"
    base = f"inspect/{family}-{trajectory}/s{setting}"
    settings, prefixes, labels = [st], [f"{base}/{st.method}"], [tag]
    if fixed and st.method != "fixed":
        settings.append(dataclasses.replace(st, method="fixed", params=None))  # a method's own parameters stay its own
        prefixes.append(f"{base}/fixed")
        labels.append(f"{family} #{trajectory}, the fixed base with setting {setting}'s arm and drives")
    entries, reps = replay_entries(sweep, family, [int(trajectory)] * len(settings), settings, prefixes, labels)
    # float64: real columns to 1e-12 (the replay samples the path before the loop, the
    # kernel evaluates it inside: the last ulp may differ); float32: every difference shown.
    tol = 1e-12 if sweep.dtype == "float64" else 0.0
    replayed, diff = compare(row, reps[0].run.metrics, rtol=tol, atol=tol)

    pairs = [(prefixes[1], prefixes[0], f"{tag} vs the fixed base")] if len(prefixes) > 1 else []
    summary_md = _summary_md(tag, folder, sweep, row, replayed, diff)
    orc = None
    if oracle:
        orc_entry, orc = _oracle_entry(reps[0].traj, st, base, tag)
        if orc_entry is not None:
            orc_entry["limits"] = drive_limits(st)
            entries.append(orc_entry)
            pairs.append((prefixes[0], orc_entry["prefix"], f"{tag} vs the oracle's plan"))
            summary_md += _oracle_md(orc)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_recording(out, trajectories=entries, pairs=pairs, findings_md=summary_md,
                        recording_name=f"jaxik inspect {sweep.name}: {tag}")
    except OSError as e:  # a full disk
        raise InspectError(f"{e.filename or out}: cannot be written ({e.strerror or e})") from None
    return Inspection(path=out, row=row, replayed=replayed, differences=diff, oracle=orc)


def _out_path(folder: Path, out, default: str) -> Path:
    """The ``.rrd`` to write, checked before anything is computed: ``out``
    (:func:`jaxik.runs._folder.check_out_file`) or ``DIR/inspect/<default>``, never through
    a link inside the run folder."""
    try:
        if out is None:
            _folder.check_no_links(folder, files=(), folders=("inspect",))
            return _folder.check_out_file(folder / "inspect" / default, "the default --out")
        return _folder.check_out_file(out, "--out")
    except _folder.FolderError as e:
        raise InspectError(str(e)) from None


def _oracle_entry(traj, st, base: str, tag: str):
    """The oracle's plan on the row's path, replayed as a run."""
    dtype = np.asarray(traj.r).dtype
    with jax.enable_x64(dtype == np.float64):
        res = _oracle.oracle(traj, st)
        run = plan_run(traj, st, res.q7)
    info = {"feasible": res.feasible, "J_star": res.J_star, "progress": res.progress, "blocking": res.blocking,
            "blocking_step": res.blocking_step}
    entry = dict(prefix=f"{base}/oracle", run=run, traj=traj, arm=st.arm, J_th=float(np.asarray(st.gen.J_th)),
                 label=f"{tag}: the oracle's plan ({'feasible' if res.feasible else 'infeasible'})", method="plan")
    return entry, info


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.9g}"
    return str(v)


def _summary_md(tag, folder, sweep, row, replayed, diff) -> str:
    lines = [f"# Inspect: {md_text(tag)}", "",
             f"Folder {md_text(folder)}, sweep {md_text(sweep.name)}, seed {sweep.seed}, dtype {sweep.dtype}, "
             f"{sweep.steps} steps of {sweep.dt:g} s.", ""]
    if diff:
        lines += [f"**The replay differs from the row in {len(diff)} of {len(replayed)} metric columns** "
                  "(float32 rounding; see jaxik/_inspect.py):", "", "| column | runs.parquet | replay |", "|---|---|---|"]
        lines += [f"| {k} | {_fmt(a)} | {_fmt(b)} |" for k, (a, b) in diff.items()]
    else:
        lines.append(f"The replay equals the row in all {len(replayed)} metric columns of runs.parquet.")
    keys = ["completed", "clean", "smooth", "drivable", "stop_reason", "stop_time", "jumps", "contour_max"]
    lines += ["", "| metric | value |", "|---|---|"] + [f"| {k} | {md_cell(_fmt(row[k]))} |" for k in keys
                                                        if k in row.index]
    return "\n".join(lines) + "\n"


def _oracle_md(o: dict) -> str:
    return ("\n## The oracle on this path\n\n"
            f"feasible: **{o['feasible']}**, best peak J: {o['J_star']:.4g}, progress {o['progress']:.3f}, "
            f"blocking constraint: {o['blocking']} (step {o['blocking_step']}).\n")


def format_inspection(ins: Inspection) -> str:
    """The CLI's report of an inspection."""
    n = len(ins.replayed)
    if ins.differences:
        head = f"replay differs from runs.parquet in {len(ins.differences)} of {n} metric columns:"
        body = [f"  {k}: row {_fmt(a)}, replay {_fmt(b)}" for k, (a, b) in ins.differences.items()]
    else:
        head, body = f"replay equals the row of runs.parquet in all {n} metric columns", []
    orc = []
    if ins.oracle is not None:
        o = ins.oracle
        orc = [f"oracle: feasible {o['feasible']}, J* {o['J_star']:.4g}, blocking {o['blocking']}"]
    return "\n".join([head, *body, *orc, f"written: {ins.path}", f"view it: rerun {ins.path}"])


def main(argv=None, prog: str = "python -m jaxik.inspect", name: str | None = None) -> int:
    """The command line: ``prog`` in the usage, ``name`` (default ``prog``) before every
    error (``run_sweep.py inspect`` passes ``name="run_sweep.py"``: its one error style)."""
    name = name or prog
    p = argparse.ArgumentParser(prog=prog,
                                description="Re-run one row of a run folder with full histories into its own "
                                            "Rerun recording, and check it against runs.parquet.")

    def usage_error(message):  # argparse's own errors, in the same one-line style
        p.print_usage(sys.stderr)
        p.exit(2, f"{name}: error: {message}\n")

    p.error = usage_error
    p.add_argument("folder", help="a finished run folder (sweep.toml, meta.json, runs.parquet)")
    p.add_argument("--trajectory", type=int, required=True, metavar="I", help="the row's trajectory id")
    p.add_argument("--setting", type=int, required=True, metavar="S", help="the row's setting index")
    p.add_argument("--family", help="the row's family (when the sweep has several)")
    p.add_argument("--out", metavar="FILE", help="the .rrd to write (default DIR/inspect/<family>-<I>-s<S>.rrd)")
    p.add_argument("--no-oracle", action="store_true", help="skip the oracle's plan")
    p.add_argument("--no-fixed", action="store_true", help="skip the fixed base on the same path")
    args = p.parse_args(argv)
    try:
        ins = inspect_row(args.folder, args.trajectory, args.setting, family=args.family, out=args.out,
                          oracle=not args.no_oracle, fixed=not args.no_fixed)
    except InspectError as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        return 2
    print(format_inspection(ins))
    return 0
