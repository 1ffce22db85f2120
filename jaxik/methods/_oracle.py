"""The feasibility oracle as a method: its parameters, the :func:`oracle` API and the registry entry.

Can ANY base motion follow a path cleanly, and at what best peak J? The definition and
the kernel (grid, forward DP, plan recovery, batches) are :mod:`jaxik.methods._oracle_dp`'s;
a recovered plan is replayed through the plan follower (:mod:`jaxik.methods._plan`). Here:
:class:`OracleParams` (the sweep key ``oracle_refine``), :func:`oracle` on one trajectory
(:class:`OracleResult`: the summary and a plan achieving ``J_star``), and :data:`ORACLE`,
whose rows in the batch engine are :func:`_solve_rows` (the common metric columns follow
from the grid's theorem, the oracle's own columns are :data:`ORACLE_COLUMNS`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxik.core._params import Settings
from jaxik.core._program import STOP_DEAD_END, STOP_NONE, STOP_UNREACHABLE, Pose
from jaxik.core._registry import Method
from jaxik.core._schema import closed, param
from jaxik.core._trajectory import Trajectory
from jaxik.engine import _metrics as metrics
from jaxik.engine._simulate import check_one_setting, check_type
from jaxik.methods._oracle_cells import ROWS, _slots
from jaxik.methods._oracle_dp import (BLOCK_REACH, BLOCKING, DEFAULT_BLOCK, half_width, oracle_batch,
                                      oracle_trajectory)
from jaxik.methods._plan import PlanState, plan_init, plan_update
from jaxik.paths._geometry import Path

__all__ = ["BLOCKING", "DEFAULT_BLOCK", "ORACLE", "ORACLE_COLUMNS", "OracleParams", "OracleResult", "oracle"]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class OracleParams:
    """The oracle's own parameters (static: they set the grid's shape)."""

    # The sweep key is ``oracle_refine`` (a method's keys may not shadow other keys, and
    # "refine" alone would not say whose grid it refines).
    oracle_refine: int = param(1, kind="int", range=closed(1, 16), static=True,
                               doc="grid refinement m: cells of h/m, moves of up to m cells per step")

    def __post_init__(self):
        if not isinstance(self.oracle_refine, (int, np.integer)) or isinstance(self.oracle_refine, bool) \
                or not 1 <= int(self.oracle_refine) <= 16:
            raise ValueError(f"OracleParams.oracle_refine must be an integer in [1, 16], got {self.oracle_refine!r}")

    @property
    def refine(self) -> int:
        return int(self.oracle_refine)


class OracleResult(NamedTuple):
    """:func:`oracle` on one trajectory: the summary and a plan achieving ``J_star``."""

    feasible: bool
    progress: float
    J_star: float
    q7: np.ndarray  # (T,) a clean plan of minimal peak J; NaN after the last clean step
    blocking: str  # BLOCKING name ("none" where feasible)
    blocking_step: int
    cells_evaluated: int
    drive_feasible: bool = False  # feasible within the drives' rate limits too (jaxik.methods._oracle_dp)
    drive_progress: float = 0.0
    drive_J_star: float = float("inf")


def oracle(traj: Trajectory, settings: Settings | None = None, *, refine: int | None = None,
           block: int = DEFAULT_BLOCK) -> OracleResult:
    """The feasibility oracle on one trajectory (``dt`` from ``traj``).

    Uses ``settings.arm`` (lengths, joint and q7 limits), ``settings.gen.q7_dot`` and
    ``.indicators`` and ``settings.metric.jump_speed``; ``refine`` is
    :attr:`OracleParams.oracle_refine` (default: ``settings.params``' where the setting's
    method is ``oracle``, else 1). Returns feasibility, progress, ``J_star`` and a plan
    ``q7`` (T,) achieving ``J_star`` (the best prefix if infeasible, NaN after it), and
    the same three at the drive-limited level (``drive_feasible``, ``drive_progress``,
    ``drive_J_star``: every transition also within ``settings.drive``'s rate limits; no plan).
    """
    settings = Settings() if settings is None else settings
    check_type("traj", traj, Trajectory)
    check_type("settings", settings, Settings)
    check_one_setting("settings", settings, Settings())
    if refine is None:
        refine = settings.params.refine if isinstance(settings.params, OracleParams) else 1
    OracleParams(oracle_refine=refine)
    if not isinstance(block, (int, np.integer)) or block < 1:
        raise ValueError(f"block must be a positive integer, got {block!r}")
    if jnp.ndim(traj.t) != 1:
        raise ValueError(f"oracle takes one trajectory: traj.t must be 1-D, got shape {jnp.shape(traj.t)}")
    t = np.asarray(traj.t)
    half = half_width(settings.gen.q7_dot, settings.arm.q7_max, t[1] - t[0], int(refine))
    block = int(min(block, 2 * half + 1))
    summary, plan = oracle_trajectory(traj, settings, half=half, refine=int(refine), block=block)
    s = jax.tree.map(np.asarray, summary)
    return OracleResult(
        feasible=bool(s.feasible), progress=float(s.progress), J_star=float(s.J_star),
        q7=np.asarray(plan), blocking=BLOCKING[int(s.blocking)], blocking_step=int(s.blocking_step),
        cells_evaluated=int(s.cells_evaluated), drive_feasible=bool(s.drive_feasible),
        drive_progress=float(s.drive_progress), drive_J_star=float(s.drive_J_star),
    )


# ---------------------------------------------------------------- the registry entry
# Columns the oracle adds to the runs table (NaN / None on rows of other methods).
ORACLE_COLUMNS = ("feasible", "oracle_progress", "J_star", "blocking", "blocking_step", "drive_feasible",
                  "drive_progress", "drive_J_star")


def _prepare(table: Settings, dt: float) -> dict:
    """Static arguments of :func:`_solve_rows` from a group's concrete settings table."""
    refine = table.params.refine
    return {"half": half_width(np.asarray(table.gen.q7_dot), np.asarray(table.arm.q7_max), dt, refine)}


def _grid_cells(table: Settings, dt: float) -> int:
    """Slots per step of each row of a group: the width of the kernel's buffer
    (:func:`jaxik.methods._oracle_cells._slots`: the grid's cells, the guard slots and room
    for a block at the last cell; every row of the group runs on the widest)."""
    try:
        with np.errstate(over="ignore"):
            half = _prepare(table, dt)["half"]
    except OverflowError:  # q7_max / h beyond any float: a grid no machine holds (the estimate refuses it)
        return 2**62
    return _slots(int(half), int(table.params.refine), DEFAULT_BLOCK)


# What an oracle row holds in a metric it does not know, by the field's dtype kind.
UNKNOWN = {"f": jnp.nan, "i": -1, "b": False}


def _metrics_rows(known: dict, rows: int, dtype) -> metrics.Metrics:
    """``rows`` rows of :class:`jaxik.engine._metrics.Metrics`: the ``known`` values (per row,
    or one value for all), :data:`UNKNOWN` in every other field; each field in the engine's
    own shape and dtype (:func:`jaxik.engine._metrics.layout`), so no list of fields here."""
    def field(name, spec):
        v = jnp.asarray(known.get(name, UNKNOWN[spec.dtype.kind]), spec.dtype)
        return jnp.broadcast_to(v.reshape(v.shape + (1,) * len(spec.shape)), (rows, *spec.shape))

    layout = metrics.layout(dtype)
    unknown = set(known) - set(layout._fields)
    if unknown:
        raise ValueError(f"not fields of Metrics: {sorted(unknown)}")
    return metrics.Metrics(*(field(n, s) for n, s in zip(layout._fields, layout)))


def _solve_rows(paths: Path, settings: Settings, steps: int, dt, *, half: int, shared=None):
    """The batch engine's oracle rows: :func:`oracle_batch`, then the common metric columns.

    The common columns of an oracle row are defined by the theorem of the grid, not by a
    replay (a replay needs the plan, i.e. back-pointers, which a batch never stores):
    ``completed = clean = feasible`` (a feasible path has a plan that is clean at every
    step, and the oracle's run is that plan); ``stop_reason`` is "none" where feasible,
    else "unreachable" if the blocking constraint is reach, else "dead end" (no clean
    continuation exists) at ``stop_step = blocking_step``; ``progress`` is
    ``oracle_progress``; ``n_emitted`` the clean prefix's steps; no jump and no limit
    violation (``jumps``, ``limit_steps``, ``limit_entries`` 0: the plan has none by
    construction). Everything that depends on which optimal plan is taken is
    :data:`UNKNOWN` by the field's dtype (:func:`_metrics_rows`): NaN (float columns:
    max_J_*, base travel, contour error, ...) or -1 (count columns: reversals, base
    direction changes and switches); ``smooth`` and ``drivable`` are not assessed
    (``ORACLE.levels``) and hold False (bool columns have no NaN; the summary's rates of
    them are NaN, printed "–"): read the oracle's rows only through ``feasible``,
    ``clean`` and ``J_star``, or replay the plan (``jaxik.simulate``).
    """
    refine = settings.params.refine
    summ = oracle_batch(paths, settings, steps, dt, half=half, refine=refine, shared=shared)
    dtype = paths.orientation.a0.dtype
    f = summ.feasible
    dtv = jnp.asarray(dt, dtype)
    stop_reason = jnp.where(f, STOP_NONE, jnp.where(summ.blocking == BLOCK_REACH, STOP_UNREACHABLE, STOP_DEAD_END))
    known = {
        "completed": f, "clean": f, "stop_reason": stop_reason,
        "stop_step": jnp.where(f, -1, summ.blocking_step),
        "stop_time": jnp.where(f, (steps - 1) * dtv, summ.blocking_step.astype(dtype) * dtv),
        "progress": summ.progress, "n_emitted": summ.last_step + 1,
        "jumps": 0, "limit_steps": 0, "limit_entries": 0,
    }
    m = _metrics_rows(known, f.shape[0], dtype)
    # In the runs table: feasible 1.0 / 0.0 and blocking_step a float (-1 where feasible),
    # NaN on rows of other methods (jaxik.core._registry: extra columns are floats or text).
    extras = {"feasible": f, "oracle_progress": summ.progress, "J_star": summ.J_star,
              "blocking": summ.blocking, "blocking_step": summ.blocking_step,
              "drive_feasible": summ.drive_feasible, "drive_progress": summ.drive_progress,
              "drive_J_star": summ.drive_J_star}
    return m, extras


def _columns(extras: dict) -> dict:
    out = dict(extras)
    if "blocking" in out:
        out["blocking"] = np.asarray(BLOCKING, dtype=object)[np.asarray(out["blocking"])]
    return out


def _replay_init(traj: Trajectory, settings: Settings) -> PlanState:
    """Solve one trajectory and start the plan follower on its plan (``jaxik.simulate``)."""
    res = oracle(traj, settings)
    return plan_init(res.q7, jnp.asarray(traj.r).dtype)


def _replay_update(state: PlanState, pose: Pose, settings: Settings, dt):
    return plan_update(state, pose, settings, dt)


ORACLE = Method(
    "oracle",
    "The feasibility oracle: a min-max DP over the q7 grid (jaxik.methods._oracle); can any base motion "
    "follow the path cleanly, and at what least peak J (J_star)?",
    params=OracleParams, solve=_solve_rows, prepare=_prepare, update=_replay_update,
    replay_init=_replay_init, metrics=ORACLE_COLUMNS, columns=_columns, text=("blocking",), grid=_grid_cells,
    grid_numbers=ROWS, levels=("completed", "clean"))
