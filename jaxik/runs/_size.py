"""A run's size from its plan (rows, memory, time), and the refusal of a run too large.

Plain integer arithmetic on the plan, before anything is allocated; a refusal is a
:class:`SizeError` (a :class:`jaxik.runs._folder.FolderError`) saying the estimate and
the limit. A whole-path solver's rows cost what its grid holds (:attr:`Method.grid
<jaxik.core._registry.Method>`: the oracle's ``2·q7_max / (q7_dot·dt/refine)`` cells per
step), counted in the time and the memory of :func:`check_plan`; a grid that makes its
part of the time far larger than the rest is warned about (:class:`SizeWarning`).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

from jaxik.batch._batch import stack_settings
from jaxik.core import _registry
from jaxik.core._host import available_memory
from jaxik.runs._folder import FolderError


class SizeError(FolderError):
    """The run's plan is too large for the limit (free memory or ``--max-rows``)."""


class SizeWarning(UserWarning):
    """A solver's grid makes its part of the run far longer than the rest (the run goes on)."""


# Measured by benchmarks/bench_scaling.py (README, "Performance"): a run peaks near
# 370-600 MB while computing chunks of 4096 rows, and loading the table at the end adds
# ~0.7 KB per row (460 MB at 10^5 rows, 1.1 GB at 10^6). A setting costs a Python dict
# and ~45 stacked numbers: SETTING_BYTES is measured by tests/test_folder.py.
BASE_BYTES = 600 * 2**20
ROW_BYTES = 1024
SETTING_BYTES = 4096
# Trajectory-steps per second on the 2-core development CPU (README, "Performance").
STEPS_PER_S = {"float32": 2.66e6, "float64": 0.71e6}
# Trajectory ids and setting indices enter the kernel as int32.
MAX_IDS = 2**31 - 1
# A solver's grid: cells per second (float32, 2 host devices of the 2-core development CPU
# under load, 2026-12-17: the oracle at 2 003 cells per step 5.0e6/s, at 3e5 cells 3.8e6/s,
# dead paths up to 2e7/s); the bytes of a cell per device in flight are the method's
# (Method.grid_numbers numbers of the run's dtype).
GRID_CELLS_PER_S = 4e6
# Warned about: a grid whose part of the time is over GRID_WARN_S and over GRID_WARN_FACTOR
# times the step methods' (sweeps/methods.toml's oracle is ~150 times its other rows).
GRID_WARN_S = 30.0
GRID_WARN_FACTOR = 1000.0


@dataclass(frozen=True)
class Estimate:
    """A run's size from its plan, before anything is allocated."""

    rows: int  # (family, setting, trajectory) rows
    settings: int
    steps: int
    dtype: str
    memory_bytes: int  # peak, at the end of the run when the table is loaded
    seconds: float  # compute time at STEPS_PER_S (and the grids' at GRID_CELLS_PER_S)
    grid_seconds: float = 0.0  # of which the solvers' grids
    grid_cells: int = 0  # the widest grid's cells per step of a row

    def describe(self) -> str:
        grid = (f", of which ~{_duration(self.grid_seconds)} on a solver's grid of {self.grid_cells:,} cells per "
                f"step at {GRID_CELLS_PER_S / 1e6:.2g} M cells/s") if self.grid_cells else ""
        return (f"{self.rows:,} rows ({self.settings:,} settings) × {self.steps:,} steps, {self.dtype}: "
                f"~{_bytes(self.memory_bytes)} of memory, ~{_duration(self.seconds)} at "
                f"{STEPS_PER_S.get(self.dtype, STEPS_PER_S['float64']) / 1e6:.2f} M steps/s{grid}")


def _bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if n < 1024 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PB"


def _duration(s: float) -> str:
    for unit, size in (("years", 365 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if s >= size:
            return f"{s / size:.3g} {unit}"
    return f"{s:.3g} s"


def estimate(n_trajectories: int, n_settings: int, steps: int, dtype: str = "float32", *,
             n_families: int = 1, grid_rows: int = 0, grid_cells: int = 0, devices: int | None = None,
             grid_work: int | None = None, counts=None,
             grid_numbers: int = _registry.Method.grid_numbers) -> Estimate:
    """Rows, memory and time of a run from its plan (plain integer arithmetic, no arrays).

    ``counts``: the trajectories of each setting (a group's ``trajectories``; default
    ``n_trajectories`` each). ``grid_rows`` of each family's rows are a solver's, on a grid
    of at most ``grid_cells`` cells per step (``grid_work``: the sum of their cells per
    step, default ``grid_rows · grid_cells``); each of the ``devices`` (default: one per
    core) holds one row's grid at a time, ``grid_numbers`` numbers a cell
    (:attr:`jaxik.core._registry.Method.grid_numbers`)."""
    per_family = int(n_trajectories) * int(n_settings) if counts is None else sum(int(n) for n in counts)
    rows = per_family * int(n_families)
    work = int(n_families) * (int(grid_rows) * int(grid_cells) if grid_work is None else int(grid_work))
    grid_s = work * int(steps) / GRID_CELLS_PER_S
    itemsize = 4 if dtype == "float32" else 8
    devices = devices or os.cpu_count() or 1
    memory = (BASE_BYTES + rows * ROW_BYTES + int(n_settings) * SETTING_BYTES
              + int(grid_cells) * int(grid_numbers) * itemsize * devices)
    rate = STEPS_PER_S.get(dtype, STEPS_PER_S["float64"])
    step_s = (rows - int(n_families) * int(grid_rows)) * int(steps) / rate
    return Estimate(rows, int(n_settings), int(steps), dtype, memory, step_s + grid_s, grid_s, int(grid_cells))


def check_plan(sweep, *, max_rows: int | None = None, memory: int | None = None) -> Estimate:
    """The size checks of a sweep's plan (:func:`check_size`), before anything is computed:
    its rows first (before the settings are built), then, settings built, with the cells
    of the solvers' grids (:attr:`jaxik.core._registry.Method.grid`); a :class:`SizeWarning`
    says when a grid makes its part of the time far larger than the rest."""
    dims = (sweep.trajectories, len(sweep.settings), sweep.steps, sweep.dtype)
    counts = sweep.setting_counts()
    est = estimate(*dims, n_families=len(sweep.families), counts=counts)
    check_size(est, max_rows=max_rows, memory=memory, n_trajectories=sweep.trajectories)
    by_method: dict[str, list] = {}
    for st, n in zip(sweep.build_settings(), counts):
        by_method.setdefault(st.method, []).append((st, n))
    solvers = {m: sts for m, sts in by_method.items() if _registry.get(m).grid is not None}
    if not solvers:
        return est
    # (the solver's rows per family, its grid's cells per step, the method)
    cells = [(sum(n for _, n in sts), int(_registry.get(m).grid(stack_settings([st for st, _ in sts]),
                                                               float(sweep.dt))), m)
             for m, sts in solvers.items()]
    widest = max(c for _, c, _ in cells)
    if widest > MAX_IDS:
        raise SizeError(f"{sweep.path}: a solver's grid of {widest:,} cells per step: at most {MAX_IDS:,} (cell indices "
                        "are int32); make the grid coarser (a larger q7_dot or dt, a smaller q7_max or oracle_refine)")
    numbers = max(_registry.get(m).grid_numbers for _, _, m in cells)
    est = estimate(*dims, n_families=len(sweep.families), grid_rows=sum(n for n, _, _ in cells), grid_cells=widest,
                   grid_work=sum(n * c for n, c, _ in cells), counts=counts, grid_numbers=numbers)
    check_size(est, max_rows=max_rows, memory=memory, n_trajectories=sweep.trajectories)
    rest = est.seconds - est.grid_seconds
    if est.grid_seconds > GRID_WARN_S and est.grid_seconds > GRID_WARN_FACTOR * rest:
        name = max(cells, key=lambda x: x[1])[2]
        warnings.warn(f"{sweep.path}: the {name} settings' grid of {widest:,} cells per step makes them "
                      f"~{_duration(est.grid_seconds)} of the run's estimated ~{_duration(est.seconds)} (at "
                      f"{GRID_CELLS_PER_S / 1e6:.2g} M cells/s); a coarser grid (a larger q7_dot or dt, a smaller "
                      "q7_max or oracle_refine) is far faster", SizeWarning, stacklevel=3)
    return est


def check_size(est: Estimate, *, max_rows: int | None = None, memory: int | None = None,
               n_trajectories: int | None = None) -> Estimate:
    """``est`` if the run fits, else :class:`SizeError` saying the estimate and the limit.

    The limit is ``max_rows`` when given (``--max-rows``, which the user can raise),
    else 80 % of ``memory`` (default: the machine's available memory).
    """
    if n_trajectories is not None and n_trajectories > MAX_IDS:
        raise SizeError(f"trajectories = {n_trajectories:,}: at most {MAX_IDS:,} per setting (ids are int32)")
    if est.settings > MAX_IDS:
        raise SizeError(f"settings: {est.settings:,}: at most {MAX_IDS:,} (indices are int32)")
    if max_rows is not None:
        if est.rows > max_rows:
            raise SizeError(f"the run is too large for --max-rows {max_rows:,}: {est.describe()}; "
                            "raise --max-rows or make the sweep smaller")
        return est
    memory = available_memory() if memory is None else memory
    if memory is not None and est.memory_bytes > 0.8 * memory:
        raise SizeError(f"the run is too large for this machine ({_bytes(memory)} available): {est.describe()}; "
                        "make the sweep smaller, or pass --max-rows to set the limit yourself")
    return est
