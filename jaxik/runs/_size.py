"""A run's size from its plan (rows, memory, time), and the refusal of a run too large.

Plain integer arithmetic on the plan, before anything is allocated; a refusal is a
:class:`SizeError` (a :class:`jaxik.runs._folder.FolderError`) saying the estimate and
the limit.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from jaxik.runs._folder import FolderError


class SizeError(FolderError):
    """The run's plan is too large for the limit (free memory or ``--max-rows``)."""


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


@dataclass(frozen=True)
class Estimate:
    """A run's size from its plan, before anything is allocated."""

    rows: int  # (family, setting, trajectory) rows
    settings: int
    steps: int
    dtype: str
    memory_bytes: int  # peak, at the end of the run when the table is loaded
    seconds: float  # compute time at STEPS_PER_S

    def describe(self) -> str:
        return (f"{self.rows:,} rows ({self.settings:,} settings) × {self.steps:,} steps, {self.dtype}: "
                f"~{_bytes(self.memory_bytes)} of memory, ~{_duration(self.seconds)} at "
                f"{STEPS_PER_S.get(self.dtype, STEPS_PER_S['float64']) / 1e6:.2f} M steps/s")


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
             n_families: int = 1) -> Estimate:
    """Rows, memory and time of a run from its plan (plain integer arithmetic, no arrays)."""
    rows = int(n_trajectories) * int(n_settings) * int(n_families)
    memory = BASE_BYTES + rows * ROW_BYTES + int(n_settings) * SETTING_BYTES
    rate = STEPS_PER_S.get(dtype, STEPS_PER_S["float64"])
    return Estimate(rows, int(n_settings), int(steps), dtype, memory, rows * int(steps) / rate)


def available_memory() -> int | None:
    """Bytes of memory available to a new run (``MemAvailable``), or ``None`` if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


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
