"""Rows of a sweep re-run with full histories (the recording's worst-K pairs, ``inspect``).

A row of the runs table is trajectory ``i`` of its family drawn from ``(seed, i)``, run
for its own duration (path time + ``hold``, :func:`jaxik.row_steps`) under its setting.
:func:`replay_rows` samples that path for exactly those steps in the sweep's dtype and
runs :func:`jaxik.simulate` on it: the same per-sample step and metrics as the batch
kernel (:mod:`jaxik.engine._step`), so the replay's metrics are the row's. In float64 every
metric column equals the row's (tests/test_inspect.py, every row of a small sweep). In
float32 a pre-sampled trajectory and the kernel's in-loop path evaluation agree only to
rounding, so real-valued columns may differ in their last digits (and a relay decision
at an exact tie could flip); the integer, boolean and stop columns are the ones to
compare there, and ``inspect`` lists every difference column by column.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxik.core import _registry
from jaxik.core._params import Settings
from jaxik.core._trajectory import Trajectory
from jaxik.core._validate import resolve_dtype
from jaxik.engine._simulate import Run, simulate
from jaxik.methods._plan import plan_init
from jaxik.paths._draw import row_steps, sample_paths
from jaxik.paths._families import resolve_family


class Replay(NamedTuple):
    """One replayed row: the desired poses and the run with full histories."""

    traj: Trajectory
    run: Run


def replay_rows(family, seed: int, ids: Sequence[int], settings: Sequence[Settings], *, steps: int, dt: float,
                dtype: str, hold: float | None = None) -> list[Replay]:
    """Rows ``(trajectory ids[i], settings[i])`` of ``family`` with full histories.

    Args:
        family: a family object (``Sweep.families[j]``) or name.
        seed: the sweep's seed.
        ids: trajectory ids, one per row.
        settings: one :class:`jaxik.Settings` per row (any per-sample method).
        steps, dt, dtype, hold: the sweep's (``hold``: the run-level key; None: every
            row runs all ``steps``, as :func:`jaxik.run_batch` with ``hold=None``).

    Returns one :class:`Replay` per row, in order; ``run.metrics`` are that row's metrics.
    """
    fam = resolve_family(family)
    dtype_name = resolve_dtype(dtype)
    ids, settings = list(ids), list(settings)
    if len(ids) != len(settings):
        raise ValueError(f"replay_rows: {len(ids)} ids but {len(settings)} settings")
    for s in settings:
        if not _registry.get(s.method).is_step:
            raise ValueError(f"method {s.method!r} is a whole-path solver: its rows have no per-step history")
    out: list[Replay] = []
    if not ids:
        return out
    with jax.enable_x64(dtype_name == "float64"):
        # All rows drawn and sampled at once (one program each), for all steps, then each
        # run for its own n on one compiled simulate per method.
        speeds = np.asarray([float(np.asarray(st.tool_speed)) for st in settings])
        n_all = row_steps(fam, seed, ids, steps, dt, speeds, hold, dtype_name)
        full = sample_paths(fam, seed, ids, steps, dt, speed=speeds, dtype=dtype_name)
        host = jax.tree.map(np.asarray, full)
        for j, st in enumerate(settings):
            row = jax.tree.map(lambda x: x[j], host)
            n = int(n_all[j])
            run = simulate(row, st, steps=n)
            out.append(Replay(jax.tree.map(lambda x: x[: max(n, 2)], row), run))
    return out


def plan_run(traj: Trajectory, settings: Settings, plan) -> Run:
    """A q7 plan (e.g. :attr:`jaxik.oracle`'s ``q7``) followed along ``traj`` with full
    histories: the oracle's plan follower (:func:`jaxik.methods._plan.plan_update`) through
    :func:`jaxik.simulate`, i.e. the shared step and metrics every method is scored by."""
    dtype = np.asarray(traj.r).dtype
    st = dataclasses.replace(settings, method="oracle", params=None)
    return simulate(traj, st, state0=plan_init(jnp.asarray(plan, dtype), dtype))
