"""The seed's scenario re-run under a sweep's representative settings (figs. 6 and 8)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pandas as pd

from jaxik.batch._table import settings_from_row
from jaxik.core._params import Settings
from jaxik.engine._simulate import simulate
from jaxik.paths._geometry import sample
from jaxik.paths._paper import paper_path_spec, paper_steps
from jaxik.stats._select import reference_pair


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
