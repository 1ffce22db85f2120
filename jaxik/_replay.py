"""Rows of a sweep re-run with full histories, computed the way the batch kernel computes them.

``jaxik.simulate`` takes a pre-sampled :class:`Trajectory`; the batch kernel
(:func:`jaxik._batch._pair_run`) draws each path from ``(seed, trajectory id)`` inside
its jitted program and evaluates the pose at every step from the path's compact
parameters. In float32 the two agree only to rounding (the fixed base's peak joint
speeds differ in the 5th digit, and a relay decision at a tie can flip), so a replay
through ``simulate`` is not the row the runs table describes. :func:`replay_rows` runs
the same per-sample step (:func:`jaxik._step.step`) with the same path draw, pose
evaluation, time ``k·dt``, start state and end-of-run ``finish`` as the kernel, and keeps
every step's output. Its metrics equal the row's in ``runs.parquet`` in float64
(tests/test_inspect.py checks every metric column of every row of a small sweep). In
float32 XLA may compile the loop for the padded rows differently from the batch's: the
integer, boolean and stop columns were equal in every row checked, the real ones to
rounding (every row of a sweep with full 8-row device tiles was exact; in 36 sampled rows
of the default sweep 21 differed in one or two real columns, by <= 9e-5 relative; with 1
row per call instead of 8, 15 of 16 rows of the small sweep differed). One compile per
(method, steps, dt, dtype, number of rows), and of the path draw per family.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _methods, _step
from ._families import path_keys
from ._params import Settings, cast_floats
from ._paths import arc_length_at, evaluate
from ._simulate import Run
from ._trajectory import Trajectory


LANES = 8


class Replay(NamedTuple):
    """One replayed row: the desired poses, the run with full histories, the method's extra metrics."""

    traj: Trajectory
    run: Run
    extras: dict


@functools.lru_cache(maxsize=32)
def _sampler(family, dtype_name: str):
    # Its own program, shared by every method's kernel (one compile per family).
    dtype = jnp.dtype(dtype_name)
    return jax.jit(lambda keys: jax.vmap(lambda k: family.sample(k, dtype))(keys))


@functools.lru_cache(maxsize=32)
def _kernel(method: _methods.Method, steps: int, dt: float, dtype_name: str):
    dtype = jnp.dtype(dtype_name)

    def run(paths, settings: Settings):
        # As _batch._pair_run, per row, plus the histories.
        settings = cast_floats(settings, dtype)
        dt_ = jnp.asarray(dt, dtype)
        B = paths.orientation.angle.shape[0]
        carry0 = jax.vmap(lambda _: _step.init(dtype, method=method.name))(jnp.arange(B))
        last0 = jnp.full((B, 6), jnp.nan, dtype)

        def one(carry, last_q, path, st, k, t):
            s = arc_length_at(path, t, st.tool_speed)
            pose = evaluate(path, s)
            carry, out, smp = _step.step(carry, pose, s, t, k, st, dt_)
            last_q = jnp.where(out.emitted, out.q, last_q)
            return carry, last_q, (last_q, out, smp, pose, s)

        def body(c, k):
            carry, last_q = c
            t = k.astype(dtype) * dt_
            carry, last_q, hist = jax.vmap(one, in_axes=(0, 0, 0, 0, None, None))(carry, last_q, paths, settings, k, t)
            return (carry, last_q), (hist, t)

        (carry, _), (hist, t) = jax.lax.scan(body, (carry0, last0), jnp.arange(steps, dtype=jnp.int32))
        t_end = jnp.asarray(steps - 1, dtype) * dt_
        s_end = jax.vmap(lambda p, v: arc_length_at(p, t_end, v))(paths, settings.tool_speed)
        m = jax.vmap(lambda c, se, st: _step.finish(c, se, t_end, dt_, st))(carry, s_end, settings)
        extras = jax.vmap(lambda c: _step.extras(c, method.name))(carry)
        hist = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), hist)  # (T, B, ...) -> (B, T, ...)
        return hist, t, m, extras

    return jax.jit(run)


def _run_of(hist, t, metrics, b: int) -> tuple[Trajectory | None, Run]:
    last_q, out, smp, pose, s = (None if x is None else jax.tree.map(lambda y: np.asarray(y[b]), x) for x in hist)
    m = jax.tree.map(lambda x: np.asarray(x[b]), metrics)
    # q7 after a stop holds its last emitted value, as in jaxik.simulate.
    last_k = max(int(m.n_emitted) - 1, 0)
    q7 = np.where(out.stopped & ~out.emitted, out.q7[last_k], out.q7)
    t = np.asarray(t)
    run = Run(
        t=t, q=last_q, q7=q7, J=out.J, J_total=out.J_total, J_plus=out.J_plus, J_minus=out.J_minus,
        direction=out.direction, reachable=out.reachable, emitted=out.emitted, stopped=out.stopped,
        stop_reason_at=out.stop_reason, q_act=smp.q_act, r_act=smp.r_act, contour_error=smp.contour_error,
        orientation_error=smp.orientation_error, jump=smp.jump, reversal=smp.reversal, violation=smp.violation,
        limit_entry=smp.limit_entry, metrics=m,
    )
    return (None if pose is None else Trajectory(t=t, r=pose.r, a=pose.a, b=pose.b, s=s)), run


def replay_rows(family, seed: int, ids: Sequence[int], settings: Sequence[Settings], *, steps: int, dt: float,
                dtype: str) -> list[Replay]:
    """Rows ``(trajectory ids[i], settings[i])`` of ``family`` with full histories.

    Args:
        family: a family object (``Sweep.families[j]``) or name.
        seed: the sweep's seed.
        ids: trajectory ids, one per row.
        settings: one :class:`jaxik.Settings` per row (any per-sample method; rows of one
            method share a compiled kernel).
        steps, dt, dtype: the sweep's.

    Returns one :class:`Replay` per row, in order; ``run.metrics`` and ``extras`` are the
    batch kernel's metrics of that row.
    """
    from ._batch import _resolve_dtype, _resolve_family, stack_settings

    fam = _resolve_family(family)
    dtype_name = _resolve_dtype(dtype)
    ids, settings = list(ids), list(settings)
    if len(ids) != len(settings):
        raise ValueError(f"replay_rows: {len(ids)} ids but {len(settings)} settings")
    for s in settings:
        if not _methods.get(s.method).is_step:
            raise ValueError(f"method {s.method!r} is a whole-path solver: its rows have no per-step history")
    out: list[Replay | None] = [None] * len(ids)
    with jax.enable_x64(dtype_name == "float64"):
        for name in dict.fromkeys(s.method for s in settings):
            rows = [i for i, s in enumerate(settings) if s.method == name]
            # Padded (repeating the last row) to a multiple of LANES: every row then runs
            # in the vector lanes of the compiled loops, as the kernel's rows do, and the
            # worst-K replays and a single inspected row share one compiled shape.
            pad = rows + [rows[-1]] * (-len(rows) % LANES)
            table = stack_settings([settings[i] for i in pad])
            keys = path_keys(seed, np.asarray([ids[i] for i in pad]))
            paths = _sampler(fam, dtype_name)(keys)
            kernel = _kernel(_methods.get(name), int(steps), float(dt), dtype_name)
            hist, t, m, extras = kernel(paths, table)
            for b, i in enumerate(rows):
                traj, run = _run_of(hist, t, m, b)
                out[i] = Replay(traj, run, {k: np.asarray(v[b]).item() for k, v in extras.items()})
    return out  # type: ignore[return-value]


@jax.jit
def _plan_run(traj: Trajectory, settings: Settings, plan):
    from . import _metrics as metrics
    from ._generator import Pose
    from ._oracle import plan_init, plan_update

    dtype = traj.r.dtype
    dt = traj.t[1] - traj.t[0]
    s_all = traj.arc_length.astype(dtype)
    settings = cast_floats(settings, dtype)

    def body(c, xs):
        st, ms, last_q = c
        r, a, b, s, t, k = xs
        st, out = plan_update(st, Pose(r, a, b), settings, dt)
        ms, smp = metrics.update(ms, out, r, a, s, k, t, settings.gen.J_th, settings.arm, settings.drive,
                                 settings.metric, dt)
        last_q = jnp.where(out.emitted, out.q, last_q)
        return (st, ms, last_q), (last_q, out, smp)

    xs = (traj.r, traj.a, traj.b, s_all, traj.t, jnp.arange(traj.t.shape[0], dtype=jnp.int32))
    c0 = (plan_init(plan, dtype), metrics.init(dtype), jnp.full(6, jnp.nan, dtype))
    (_, ms, _), hist = jax.lax.scan(body, c0, xs)
    m = metrics.finalize(ms, s_all[-1], traj.t[-1], dt, settings.drive, settings.metric)
    return hist, m


def plan_run(traj: Trajectory, settings: Settings, plan) -> Run:
    """A q7 plan (e.g. :attr:`jaxik.oracle`'s ``q7``) followed along ``traj`` with full
    histories: the follower of :func:`jaxik._oracle.plan_update` and the shared metrics,
    as :func:`jaxik._oracle.replay` scores it."""
    dtype = np.asarray(traj.r).dtype
    cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    traj = Trajectory(t=cast(traj.t), r=cast(traj.r), a=cast(traj.a), b=cast(traj.b),
                      s=None if traj.s is None else cast(traj.s))
    hist, m = _plan_run(traj, settings, cast(plan))
    hist = jax.tree.map(lambda x: np.asarray(x)[None], hist)
    _, run = _run_of((*hist, None, None), np.asarray(traj.t), jax.tree.map(lambda x: np.asarray(x)[None], m), 0)
    return run
