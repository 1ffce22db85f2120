"""The run-level keys of a sweep (and the batch engine's run arguments), declared once.

:class:`RunKeys` is a schema dataclass like the parameter classes: its declarations give
the defaults, ranges and docs of docs/settings.md, the checks of a sweep file's top level
and of its overrides (:func:`jaxik.load_sweep`, ``run_sweep.py --trajectories/--seed/--dtype``)
and of :func:`jaxik.run_batch`'s arguments (``n_paths`` is ``trajectories``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from jaxik.core._schema import Range, above, check_value, closed, param, specs

# The kernel counts steps in int32, and trajectory ids are int32.
MAX_STEPS = 2**31 - 1
MAX_IDS = 2**31 - 1


@dataclass(frozen=True)
class RunKeys:
    """The run-level keys of a sweep file (its top level), one declaration each: the
    defaults, ranges and docs of docs/settings.md, the checks of :func:`parse_sweep` and
    of its ``overrides``, and ``run_sweep.py``'s override flags are all derived from them."""

    name: str = param("", kind="text", doc="the sweep's name, the folder runs/<name>-<timestamp> (default: the "
                      "file's stem; one safe path component)")
    description: str = param("", kind="text", doc="free text describing the sweep")
    seed: int = param(0, kind="int", range=Range(0, 2**32, hi_open=True),
                      doc="PRNG seed of the path families and the random axes")
    trajectories: int = param(256, kind="int", range=closed(1, MAX_IDS),
                              doc="trajectories per setting and family (ids are int32)")
    dt: float = param(0.01, range=above(0.0), unit="s", doc="time step")
    duration: float = param(30.0, range=above(0.0), unit="s",
                            doc="the longest run: steps = round(duration / dt) + 1 (or give steps)")
    steps: int = param(3001, kind="int", range=closed(2, MAX_STEPS),
                       doc="time steps T of the longest run, instead of duration (default: from duration)")
    # Seconds a run goes on after its path's end (issue 12 item 3): the tool holds still at
    # the last pose, long enough to see the arm settle, short enough that per-run figures
    # and time-based rates are not dominated by standing still.
    hold: float = param(1.0, range=Range(0.0, None, finite=False), unit="s",
                        doc="a run ends hold s after its path's end, at the latest at duration (inf: every "
                            "run lasts duration)")
    dtype: str = param("float32", kind="choice", choices=("float32", "float64"), doc="floating-point precision")
    chunk_size: int = param(4096, kind="int", range=closed(1, None),
                            doc="rows per chunk (one part file; rows do not depend on it)")
    worst: int = param(5, kind="int", range=closed(0, None),
                       doc="trajectories re-simulated with full histories into the recording")


RUN_SPECS = {s.key: s for s in specs(RunKeys)}
# Run-level keys a [[group]] may give for its own settings (issue 18 item 3: the oracle on a
# subset of the paths): the run-level declaration with the group's meaning, so its range and
# check are that one declaration's; a group's value is at most the run-level value
# (jaxik.runs._sweep checks it and cuts it to a --trajectories override).
GROUP_SPECS = {"trajectories": replace(
    RUN_SPECS["trajectories"], default="the run-level value",
    doc="this group's settings run trajectories 0..n-1 of each family (the ids every group shares, so rows "
        "pair by family and trajectory); at most the run-level trajectories; a --trajectories override below "
        "it cuts it there")}
# The run-level keys that run_sweep.py overrides with a flag of the same name (--trajectories, ...).
OVERRIDE_KEYS = ("trajectories", "seed", "dtype")


def check_run_value(name: str, key: str, value):
    """``value`` checked against the declaration of run-level key ``key`` (``ValueError``
    naming ``name``, the library argument or sweep key, and the value); returns it normalised.
    The same declaration checks a sweep file's key, its override flag and the batch engine's
    argument: ``check_run_value("n_paths", "trajectories", n)``."""
    return check_value(name, RUN_SPECS[key], value)


def hold_seconds(hold) -> float:
    """The run-level ``hold`` checked; None is inf (every row runs all steps)."""
    return math.inf if hold is None else check_run_value("hold", "hold", hold)


def check_dt_in_dtype(name: str, dt, dtype_name: str, steps: int | None = None) -> float:
    """``dt`` as a run of dtype ``dtype_name`` computes with it (``ValueError`` naming ``name``).

    The declarations check ``dt`` as a number (> 0); the kernel uses it rounded to the
    run's dtype, where it must still be a normal positive number: ``1e-300`` is 0 in
    float32 (every speed ``Δq/dt`` is then NaN or inf, and rows come back "clean" with
    NaN metrics), a subnormal step loses its digits, and ``1e300`` is inf. With ``steps``
    the run's times ``k·dt`` (k < steps) must be finite and distinct in that dtype too.
    Returns ``dt`` rounded to the dtype (as a Python float).
    """
    info = np.finfo(dtype_name)
    with np.errstate(over="ignore", under="ignore"):
        d = float(np.asarray(dt, dtype_name))
        last = None if steps is None else float(np.asarray(steps - 1, dtype_name) * np.asarray(d, dtype_name))
    other = " or dtype = \"float64\"" if dtype_name == "float32" else ""
    if not math.isfinite(d):
        raise ValueError(f"{name} = {dt!r}: beyond {dtype_name} (it rounds to {d!r}); use a smaller dt{other}")
    if not d >= float(info.tiny):
        raise ValueError(f"{name} = {dt!r}: rounds to {d!r} in {dtype_name}, below its smallest normal number "
                         f"{float(info.tiny):.4g}: every speed |dq|/dt would be inf or NaN; use a larger dt{other}")
    if steps is not None:
        if last is None or not math.isfinite(last):
            raise ValueError(f"{name} = {dt!r} with steps = {steps}: the run's last time (steps - 1)·dt overflows "
                             f"{dtype_name}; use a smaller dt or fewer steps")
        exact = 2 ** (info.nmant + 1)  # the largest step index k whose k·dt are all distinct
        if steps - 1 > exact:
            raise ValueError(f"steps = {steps}: in {dtype_name} the times k·dt of steps beyond 2**{info.nmant + 1} "
                             f"= {exact:,} are no longer distinct; use fewer steps{other}")
    return d
