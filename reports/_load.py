"""Reading and checking a runs table (``runs.parquet``, one row per (trajectory, setting)).

The columns are the contract of :mod:`jaxik.table` plus the identifiers written by the
batch engine (``family``, ``setting``, ``trajectory``, ``seed``). Only the columns the
report uses are required; the identifiers are derived when absent so that any table
built from :func:`jaxik.table.settings_columns` and :func:`jaxik.table.metrics_columns`
can be reported on.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

import jaxik
from jaxik.runs._folder import FINGERPRINT_KEY
from jaxik.stats import RATES, REALS
from jaxik.stats._yardstick import solver_names
from jaxik.table import INDICATORS, JOINTS6, JOINTS7, setting_columns

STOP_REASONS = jaxik.STOP_REASONS

RUNS_FILE = "runs.parquet"

BOOL_COLUMNS = tuple(RATES)
REAL_COLUMNS = tuple(REALS) + ("base_direction_changes", "base_moving_fraction")
REQUIRED = (
    ("method", "stop_reason")
    + BOOL_COLUMNS
    + REAL_COLUMNS
    + tuple(f"jumps_{j}" for j in JOINTS6)
    + tuple(f"limit_steps_{j}" for j in JOINTS7)
    + tuple(f"time_above_{j}" for j in INDICATORS)
)


def methods(frame: pd.DataFrame | None = None) -> tuple[str, ...]:
    """The registered methods (:mod:`jaxik.methods`), in registry order; with ``frame``,
    only those present in its ``method`` column."""
    names = jaxik.methods.names()
    if frame is None:
        return names
    present = set(frame["method"])
    return tuple(m for m in names if m in present)


class ReportError(ValueError):
    """A runs table that cannot be reported on (missing, unreadable or malformed)."""


def runs_path(run_dir) -> Path:
    """``run_dir/runs.parquet``; ``run_dir`` may also name the parquet file itself."""
    p = Path(run_dir)
    if p.suffix == ".parquet" and not p.is_dir():
        return p
    return p / RUNS_FILE


def load_runs(run_dir) -> pd.DataFrame:
    """Read and check the runs table of ``run_dir``; raises :class:`ReportError`."""
    path = runs_path(run_dir)
    if not path.parent.is_dir():
        raise ReportError(f"{path.parent}: no such directory")
    if not path.is_file():
        raise ReportError(f"{path}: no runs table here (expected the runs.parquet written by run_sweep.py)")
    try:
        runs = pd.read_parquet(path)
        recorded = (pq.read_schema(path).metadata or {}).get(FINGERPRINT_KEY)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises many types for a bad file
        raise ReportError(f"{path}: cannot be read as a parquet table ({type(exc).__name__}: {exc})") from None
    runs = check_runs(runs, str(path))
    check_folder(runs, path, recorded.decode("ascii", "replace") if recorded else None)
    return runs


def check_folder(runs: pd.DataFrame, path: Path, fingerprint: str | None = None) -> None:
    """That the runs table ``path`` belongs to its folder's ``meta.json`` (a sweep folder's;
    a folder without one is not checked): the same sweep fingerprint (``runs.parquet``
    records it in its schema metadata), and the rows, families and seed ``meta.json``
    records. A table copied in from another sweep would make the report disagree with
    ``meta.json`` and ``summary.csv``: refused (:class:`ReportError`)."""
    meta_path = path.parent / "meta.json"
    if not meta_path.exists():
        return
    if not meta_path.is_file():  # a FIFO would block the read
        raise ReportError(f"{meta_path}: not a regular file; the runs table is checked against it")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else f"not valid JSON ({str(exc).splitlines()[0]})"
        raise ReportError(f"{meta_path}: cannot be read: {why}; the runs table is checked against it") from None
    if not isinstance(meta, dict):
        raise ReportError(f"{meta_path}: not a JSON object; the runs table is checked against it")
    theirs = meta.get("fingerprint")
    if fingerprint is not None and isinstance(theirs, str) and fingerprint != theirs:
        raise ReportError(f"{path}: written by another sweep (fingerprint {fingerprint}) than the one {meta_path} "
                          f"records ({theirs}); the report would disagree with the folder")
    count = lambda k: meta.get(k) if isinstance(meta.get(k), int) and not isinstance(meta.get(k), bool) else None  # noqa: E731
    fams = meta.get("families")
    rows = count("rows")
    per = meta.get("setting_trajectories")  # the groups' own counts, where they differ
    if rows is None and isinstance(per, list) and all(isinstance(n, int) for n in per) and isinstance(fams, list):
        rows = sum(per) * len(fams)
    elif rows is None and count("trajectories") is not None and count("settings") is not None and isinstance(fams, list):
        rows = count("trajectories") * count("settings") * len(fams)
    if rows is not None and rows != len(runs):
        raise ReportError(f"{path}: {len(runs):,} rows, but {meta_path} records {rows:,}; the table belongs to "
                          "another run (or was changed after it)")
    if isinstance(fams, list) and "family" in runs and set(runs["family"]) != {str(f) for f in fams}:
        raise ReportError(f"{path}: families {sorted(set(runs['family']))}, but {meta_path} records {fams}; the table "
                          "belongs to another run")
    seed = count("seed")
    if seed is not None and "seed" in runs and not (pd.to_numeric(runs["seed"], errors="coerce") == seed).all():
        raise ReportError(f"{path}: its seed column is not the seed {seed} that {meta_path} records; the table "
                          "belongs to another run")


def solver_methods() -> tuple[str, ...]:
    """The registered whole-path solvers (``oracle``): their rows are yardsticks, not runs
    of a resolver, and the report compares the others against them (reports._compare)."""
    return solver_names()


def check_runs(runs: pd.DataFrame, where: str = "runs table") -> pd.DataFrame:
    """Validate the columns the report needs and add the identifiers if absent."""
    if len(runs) == 0:
        raise ReportError(f"{where}: the table has no rows")
    missing = [c for c in REQUIRED if c not in runs.columns]
    if missing:
        shown = ", ".join(missing[:12]) + (f" and {len(missing) - 12} more" if len(missing) > 12 else "")
        raise ReportError(f"{where}: missing column(s) {shown} (see jaxik.table for the runs-table columns)")
    runs = runs.copy()
    bad_methods = sorted(set(runs["method"].astype(str)) - set(methods()))
    if bad_methods:
        raise ReportError(f"{where}: column 'method' holds {bad_methods}; expected one of {list(methods())}")
    for col in BOOL_COLUMNS:
        v = runs[col]
        if v.dtype != bool:
            num = pd.to_numeric(v, errors="coerce")
            if num.isna().any() or not num.isin([0, 1]).all():
                raise ReportError(f"{where}: column {col!r} must be boolean (True/False), got values such as {v.iloc[0]!r}")
            runs[col] = num.astype(bool)
    numeric = [c for c in REQUIRED if c not in BOOL_COLUMNS and c not in ("method", "stop_reason")]
    # A whole-path solver's rows (the oracle) hold NaN where a column depends on which
    # optimal plan is taken (jaxik.methods._oracle._solve_rows): only step methods must be finite.
    stepped = ~runs["method"].astype(str).isin(solver_methods())
    for col in numeric:
        num = pd.to_numeric(runs[col], errors="coerce")
        if num[stepped].isna().any():
            raise ReportError(f"{where}: column {col!r} must be numeric and finite; "
                              f"{int(num[stepped].isna().sum())} row(s) are not numbers")
        runs[col] = num
    codes = pd.to_numeric(runs["stop_reason"], errors="coerce")
    if codes.notna().all():  # integer codes instead of names
        if not codes.isin(range(len(STOP_REASONS))).all():
            raise ReportError(f"{where}: column 'stop_reason' holds codes outside 0..{len(STOP_REASONS) - 1}")
        runs["stop_reason"] = np.asarray(STOP_REASONS, dtype=object)[codes.astype(int)]
    runs["stop_reason"] = runs["stop_reason"].astype(str)
    if "family" not in runs.columns:
        runs["family"] = "all"
    runs["family"] = runs["family"].astype(str)
    if "setting" not in runs.columns:
        # One setting = one combination of the setting columns (within a family).
        keys = ["family"] + [c for c in setting_columns() if c in runs.columns]
        runs["setting"] = runs.groupby(keys, sort=True, dropna=False).ngroup()
    runs["setting"] = pd.to_numeric(runs["setting"], errors="coerce")
    if runs["setting"].isna().any():
        raise ReportError(f"{where}: column 'setting' must hold integer setting indices")
    runs["setting"] = runs["setting"].astype(np.int64)
    per = runs.groupby(["family", "setting"])["method"].nunique()
    if (per > 1).any():
        fam, s = per[per > 1].index[0]
        raise ReportError(f"{where}: setting {s} of family {fam!r} mixes methods; each setting has one method")
    return runs
