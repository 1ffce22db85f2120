"""Drawing a batch's paths from ``(seed, trajectory id)`` and timing its rows.

One jitted draw program per (family, dtype), :data:`DRAW_TILE` ids a call, serves the
batch kernel, the replays and the report, so a path is the same numbers wherever it is
drawn; :func:`last_step` is the one definition of a row's duration (docs/method.md, "Duration").
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int

from jaxik.core._compile import once, path_options
from jaxik.core._params import Settings
from jaxik.core._run_keys import check_dt_in_dtype, check_run_value, hold_seconds
from jaxik.core._trajectory import Trajectory
from jaxik.core._validate import check_uint32, resolve_dtype
from jaxik.paths._families import File, resolve_family
from jaxik.paths._geometry import Path, end_time, sample
from jaxik.paths._table import PathTable, build_table

# Ids per call of the draw program (the kernel's tile: one call draws one tile's rows).
DRAW_TILE = 256
# A call of sample_paths or row_steps with at most SMALL_BATCH ids runs on a multiple of
# SAMPLE_BUCKET of them (the last id repeated): the recording's replays (1 to 2·worst rows),
# inspect's and the regret paths' (1 row) then share one program per step count instead of
# compiling one per count (~0.3 s each). A row's numbers do not depend on the batch it is
# sampled in (measured: 1, 3, 10 and 16 ids against 40, every family, both dtypes, bit for
# bit; tests/test_batch.py).
SAMPLE_BUCKET = 16
SMALL_BATCH = 64


def _bucketed(ids: np.ndarray, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``ids`` and their ``speed`` (one per id) padded to a multiple of :data:`SAMPLE_BUCKET`
    with copies of the last, if there are at most :data:`SMALL_BATCH` ids (a larger batch
    keeps its own shape, which its sampling outweighs); the caller keeps the first
    ``ids.size`` rows."""
    if not 0 < ids.size <= SMALL_BATCH or ids.size % SAMPLE_BUCKET == 0:
        return ids, speed
    pad = -ids.size % SAMPLE_BUCKET
    return np.concatenate([ids, np.repeat(ids[-1:], pad)]), np.concatenate([speed, np.repeat(speed[-1:], pad)])


def check_time(steps, dt, dtype_name: str | None = None) -> None:
    """``steps`` (T) and ``dt`` checked by the run-level keys' declarations (``ValueError``);
    with ``dtype_name``, ``dt`` as the run computes it too (:func:`jaxik.core._run_keys.check_dt_in_dtype`)."""
    check_run_value("steps", "steps", steps)
    check_run_value("dt", "dt", dt)
    if dtype_name is not None:
        check_dt_in_dtype("dt", dt, dtype_name, steps)


def last_step(path: Path, speed, steps: int, dt, hold, table: PathTable | None = None) -> Int[Array, ""]:
    """The index of a row's last step: ``t_end = min((steps-1)·dt, L/v + hold)``, as
    ``floor(·/dt)`` (``hold = inf``: every row runs all ``steps``; a file row's ``L/v`` is
    its own duration, :func:`jaxik.paths.end_time`). One definition, used by the kernel and
    by :func:`row_steps` (docs/method.md, "Duration")."""
    dtype = path.orientation.a0.dtype
    dt = jnp.asarray(dt, dtype)
    k = jnp.floor((end_time(path, speed, table) + jnp.asarray(hold, dtype)) / dt)
    # Compared in floating point, cast only when below steps - 1 (inf and huge values never
    # reach the int32 cast).
    return jnp.where(k >= steps - 1, steps - 1, jnp.maximum(k, 0).astype(jnp.int32)).astype(jnp.int32)


def sample_paths(family, seed: int, ids, steps: int, dt: float, speed=Settings.tool_speed, dtype=None) -> Trajectory:
    """Materialise paths ``ids`` of a batch as a :class:`Trajectory` with a leading batch axis.

    ``sample(sample_family(family, seed, ids, dtype), steps, dt, speed)``: the same paths
    as :func:`run_batch` with the same ``family`` and ``seed``, sampled at ``steps`` times
    ``k·dt`` at tool ``speed`` (a scalar or one per id): ``simulate`` on ``traj[i]``
    reproduces row ``ids[i]``'s metrics with full history. The arguments follow the two
    stages: ``(family, seed, ids)`` of :func:`sample_family`, then ``(steps, dt, speed)``
    of :func:`jaxik.sample`, and ``dtype``.
    """
    dtype_name = resolve_dtype(dtype)
    check_time(steps, dt, dtype_name)
    ids = np.atleast_1d(check_uint32("ids", ids))
    run, speed = _bucketed(ids, np.broadcast_to(np.asarray(speed, dtype_name), ids.shape))
    with jax.enable_x64(dtype_name == "float64"):
        paths = sample_family(family, seed, run, dtype_name)
        traj = sample(paths, steps, dt, speed, family_table(resolve_family(family), steps, dt, dtype_name))
        if run.size == ids.size:
            return traj
        # Cut on the host (an eager slice of a device array compiles once per length).
        return jax.tree.map(lambda x: jax.device_put(np.asarray(x)[: ids.size]), traj)


@functools.lru_cache(maxsize=8)
def family_table(fam, steps: int, dt: float, dtype_name: str) -> PathTable | None:
    """The shared table a family's paths are evaluated on in a run of ``steps`` steps of
    ``dt`` (host arrays of ``dtype_name``, built once per run): the ``file`` family's
    resampled files (:func:`jaxik.paths._table.build_table`), None for the generated
    families, whose paths are their own few numbers."""
    if not isinstance(fam, File):
        return None
    return build_table(fam.loaded, float(dt), int(steps), float(fam.time_scale[0]), np.dtype(dtype_name))


def sample_family(family, seed: int, ids, dtype=None) -> Path:
    """The batched :class:`Path` of paths ``ids`` of ``family`` (a name or a family
    object) for ``seed``: ``family.sample(key_i, dtype)`` with ``key_i`` of ``(seed, i)``
    (``jaxik.paths.path_keys``), on the draw program that the batch kernel's rows use."""
    fam = resolve_family(family)
    dtype_name = resolve_dtype(dtype)
    # ids and seed enter the PRNG as uint32: a value outside [0, 2**32) would silently
    # wrap into another trajectory's key.
    ids = np.atleast_1d(check_uint32("ids", ids))
    drawn = _draw(fam, check_run_value("seed", "seed", seed), ids, dtype_name)
    with jax.enable_x64(dtype_name == "float64"):
        return jax.tree.map(jax.device_put, drawn)


def _draw(fam, seed: int, ids: np.ndarray, dtype_name: str) -> Path:
    """Paths ``ids`` of ``fam`` as host arrays: drawn in tiles of DRAW_TILE ids (the last one
    padded) on one jitted program per (family, dtype), which the kernels, the replays and
    the report's paths all use, so a path is the same numbers wherever it is drawn (and
    one compile serves them all; an eager vmap compiled each op of a draw anew)."""
    ids = np.asarray(ids).astype(np.uint32)
    size = max(1, math.ceil(ids.size / DRAW_TILE)) * DRAW_TILE
    padded = np.concatenate([ids, np.full(size - ids.size, ids[-1] if ids.size else 0, np.uint32)])
    with jax.enable_x64(dtype_name == "float64"):
        draw = compile_draw(fam, dtype_name)
        tiles = [draw(np.uint32(seed), padded[lo:lo + DRAW_TILE]) for lo in range(0, size, DRAW_TILE)]
        return jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[: ids.size], *tiles)


def _traced_draw(fam, dtype_name: str):
    """The draw program of one tile traced once per family and dtype (``jax.stages.Traced``):
    its compile and the drawn paths' shapes (:func:`drawn_shapes`) both start from it."""
    def trace():
        with jax.enable_x64(dtype_name == "float64"):
            return _family_sampler(fam, dtype_name).trace(np.uint32(0), np.zeros(DRAW_TILE, np.uint32))
    return once(("traced draw", fam, dtype_name), trace)


def compile_draw(fam, dtype_name: str):
    """The draw program of ``(fam, dtype_name)``, compiled once in this process whichever
    thread asks first (:func:`jaxik.core._compile.once`: the batch engine compiles it ahead,
    beside the kernels); call it under ``jax.enable_x64`` for float64."""
    def build():
        traced = _traced_draw(fam, dtype_name)
        with jax.enable_x64(dtype_name == "float64"):
            traced.lower().compile()
    once(("draw", fam, dtype_name), build)
    return _family_sampler(fam, dtype_name)


def drawn_shapes(fam, dtype_name: str, n: int):
    """The shapes and dtypes of ``n`` drawn paths of ``(fam, dtype_name)`` (``jax.ShapeDtypeStruct``
    leaves, each with the leading axis ``n``): what a kernel is compiled for before its
    paths are drawn, from the one traced draw program."""
    tile = _traced_draw(fam, dtype_name).out_info
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct((n, *x.shape[1:]), x.dtype), tile)


@functools.lru_cache(maxsize=32)
def _family_sampler(fam, dtype_name: str):
    dtype = jnp.dtype(dtype_name)

    def draw(seed, ids):
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(ids)
        if isinstance(fam, File):  # it cycles over its files by id
            return jax.vmap(lambda k, i: fam.sample(k, dtype, index=i))(keys, ids)
        return jax.vmap(lambda k: fam.sample(k, dtype))(keys)

    return jax.jit(draw, compiler_options=path_options(dtype_name, jax.devices()[:1]))


@functools.lru_cache(maxsize=32)
def _last_steps(steps: int, dt: float):
    return jax.jit(jax.vmap(lambda p, v, h, tab: last_step(p, v, steps, dt, h, tab), in_axes=(0, 0, None, None)))


def row_steps(family, seed: int, ids, steps: int, dt: float, speed=Settings.tool_speed, hold=None,
              dtype=None) -> np.ndarray:
    """How many steps rows ``ids`` of a batch ran (:func:`last_step` + 1), for the same
    arguments as :func:`run_batch` (``speed``: the rows' ``tool_speed``, a scalar or one
    per id). ``simulate(sample_paths(family, seed, ids, steps, dt, speed)[i][:n[i]], st)``
    with ``n = row_steps(...)`` reproduces row ``ids[i]``."""
    dtype_name = resolve_dtype(dtype)
    check_time(steps, dt, dtype_name)
    hold = hold_seconds(hold)
    ids = np.atleast_1d(np.asarray(ids))
    run, speed = _bucketed(ids, np.broadcast_to(np.asarray(speed, dtype_name), ids.shape))
    with jax.enable_x64(dtype_name == "float64"):
        paths = sample_family(family, seed, run, dtype_name)
        # hold traced, as in the kernel (a folded constant could round differently).
        table = family_table(resolve_family(family), steps, dt, dtype_name)
        k = _last_steps(int(steps), float(dt))(paths, speed, np.asarray(hold, dtype_name), table)
        return np.broadcast_to(np.asarray(k)[: ids.size], ids.shape) + 1
