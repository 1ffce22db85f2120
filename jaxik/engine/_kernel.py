"""The batch engine: (trajectory, setting) pairs in one jitted, sharded, time-major loop.

Layout (the one place where batching is applied): the per-sample step of
:mod:`jaxik.engine._step` is ``vmap``-ed over the rows of a tile, and looped over time with the
batch inside the loop (time-major). Each row's path is drawn from ``(seed, trajectory
id)`` as compact parameters (:func:`_draw`: one jitted program, TILE ids at a time, shared
with the replays and the report; once per trajectory of a chunk) and evaluated at every
step inside the kernel, so no ``(T, B, ·)`` array ever exists and memory does not grow
with the number of steps. A ``file`` family's rows are 6 numbers each and read one table the
chunk puts once on each device (:func:`jaxik.paths.family_table`, a replicated argument of the
kernel; docs/paths.md): memory does not grow with the number of trajectories either. Tiles are sharded over the local devices (one CPU device per core, or
the GPUs) with ``shard_map``: rows never interact.

Per tile and step, the relay's two J± probes run only if some row of the tile needs them
(``lax.cond``, :class:`jaxik.core._registry.Stages`); a row ends ``hold`` s after its path
(:func:`last_step`), is frozen after that, and the loop stops when every row of the tile
has ended. None of this changes any row's numbers.

Reproducibility: every kernel call computes exactly :data:`TILE` rows per device,
whatever the chunk size, the number of devices or processes, so every row goes through
the same compiled code on the same shapes and its metrics are bit-identical wherever it
falls (tests/test_distributed.py checks chunk sizes × 1 and 2 devices × 1 and 2
processes, every column). Not across dtypes, jax/XLA versions or flags, platforms (CPU
vs GPU) or CPUs with different vector units, nor for another ``TILE``.

The methods of a chunk run side by side in threads (XLA compiles and runs with the GIL
released), and each kernel compiles from the drawn paths' shapes while the draw program
compiles: on a small sweep the compile times overlap instead of adding up. A run of
several chunks starts every kernel it needs compiling before its first chunk
(:func:`compile_ahead`), and each program compiles once whichever thread asks first.
"""

from __future__ import annotations

import concurrent.futures
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec as P

from jaxik.core._params import Settings, cast_floats
from jaxik.core._registry import Method
from jaxik.engine import _step
from jaxik.core._compile import kernel_compiler_options, once
from jaxik.engine._metrics import Metrics
from jaxik.paths._draw import _draw, compile_draw, drawn_shapes, family_table, last_step
from jaxik.paths._geometry import Path, pose_at
from jaxik.paths._table import PathTable

DEFAULT_UNROLL = 1
# Rows per device in one kernel call, whatever the chunk size and the device count: the
# one compiled shape that makes rows reproducible (see run_chunk). 256 rows = 32 AVX2
# float32 vectors; benchmarks/README.md measures the throughput against larger tiles.
TILE = 256
# The same for whole-path solvers (the oracle), whose cost per row is ~10^3 IK solutions
# per step: a small sweep is not padded up to 256 copies of its last row per device.
SOLVER_TILE = 16


@dataclass(frozen=True)
class MethodGroup:
    """The settings of one method: the method itself, their indices in the whole list and
    their stacked table."""

    method: Method
    index: np.ndarray
    table: Settings


def _pair_run(method: Method, paths: Path, settings: Settings, steps: int, dt, unroll: int, hold=jnp.inf,
              static: tuple = (), shared: PathTable | None = None) -> tuple[Metrics, dict]:
    """Metrics (and the method's extra metrics) of row i = path i under setting i
    (batched pytrees, leading axis B); one method for every row. ``shared``: the family's
    table (the ``file`` family's :class:`PathTable`; None for the generated families), one
    array every row reads (never batched, never copied per row).

    Row i runs steps ``0..k_end_i`` (:func:`last_step`); past its end a row is inactive
    (its carry is frozen: nothing is emitted or counted) and the loop ends when every
    row of the batch has ended. Rows never interact, so neither the early end nor the
    skipped J± probes change any row's numbers. ``static``: a solver's ``prepare``
    keywords, as sorted items (a whole-path solver covers all ``steps``: it ignores ``hold``)."""
    dtype = paths.orientation.a0.dtype
    settings = cast_floats(settings, dtype)
    if not method.is_step:
        return method.solve(paths, settings, steps, dt, shared=shared, **dict(static))
    dt = jnp.asarray(dt, dtype)
    batch = paths.orientation.angle.shape[0]
    carry0 = jax.vmap(lambda _: _step.init(dtype, 0.0, method))(jnp.arange(batch))
    k_end = jnp.broadcast_to(jax.vmap(lambda p, v: last_step(p, v, steps, dt, hold, shared))(
        paths, settings.tool_speed), (batch,))
    locate = jax.vmap(lambda p, k, t, v: pose_at(p, k, t, v, shared), in_axes=(0, None, None, 0))
    split = method.stages
    freeze = jax.vmap(lambda a, new, old: jax.tree.map(lambda x, y: jnp.where(a, x, y), new, old))

    def one_step(carry, k):
        t = k.astype(dtype) * dt
        active = k <= k_end
        s, pose = locate(paths, k, t, settings.tool_speed)
        if method.lookahead is not None:
            # A look-ahead step reads its row's program at later steps: the row's pose as
            # above (the same pose_at, a file row's on the shared table), at step j clipped
            # to the run's last step, as a sampled trajectory is (jaxik.engine._simulate).
            def row(c, p, ps, sk, st):
                def program(j):
                    j = jnp.minimum(j, steps - 1).astype(jnp.int32)
                    return pose_at(p, j, j.astype(dtype) * dt, st.tool_speed, shared)[1]
                return _step.step(c, ps, sk, t, k, st, dt, method, program)
            new, _, _ = jax.vmap(row)(carry, paths, pose, s, settings)
        elif split is None:
            new, _, _ = jax.vmap(_step.step, in_axes=(0, 0, 0, None, None, 0, None, None))(
                carry, pose, s, t, k, settings, dt, method)
        else:
            # The relay's J± probes (two of its three IK solutions) only where some row
            # of this tile can use them (_step.Stages; benchmarks/README.md, skip_probes).
            here = jax.vmap(split.here)(carry.gen, pose, settings)
            need = jax.vmap(split.needs)(carry.gen, here, settings) & active
            inf = jnp.full((batch,), jnp.inf, dtype)
            jp, jm = jax.lax.cond(jnp.any(need), lambda: jax.vmap(split.side)(carry.gen, pose, settings),
                                  lambda: (inf, inf))
            gen_state, out = jax.vmap(split.decide, in_axes=(0, 0, 0, 0, 0, None))(
                carry.gen, here, jp, jm, settings, dt)
            new, _, _ = jax.vmap(_step.advance, in_axes=(0, 0, 0, 0, 0, None, None, 0, None))(
                carry, gen_state, out, pose, s, t, k, settings, dt)
        # Freeze ended rows only in tiles that have some: a select over the whole carry at
        # every step costs ~20 % of a step (0.43 against 0.35 cpu-µs, benchmarks/README.md).
        return jax.lax.cond(jnp.all(active), lambda: new, lambda: freeze(active, new, carry))

    def body(c):
        carry, k = c
        for j in range(unroll):
            carry = one_step(carry, k + j)
        return carry, k + unroll

    k_last = jnp.max(k_end)
    carry, _ = jax.lax.while_loop(lambda c: c[1] <= k_last, body, (carry0, jnp.asarray(0, jnp.int32)))
    t_end = k_end.astype(dtype) * dt
    s_end = jax.vmap(lambda p, k, t, v: pose_at(p, k, t, v, shared)[0])(paths, k_end, t_end, settings.tool_speed)
    m = jax.vmap(lambda c, se, te, st: _step.finish(c, se, te, dt, st))(carry, s_end, t_end, settings)
    return m, jax.vmap(lambda c: _step.extras(c, method))(carry)


@functools.partial(jax.jit, static_argnums=(0, 3, 4, 5))
def pair_metrics(method: Method, paths: Path, settings: Settings, steps: int, dt, unroll: int, hold,
                 shared: PathTable | None = None) -> Metrics:
    """Jitted metrics of explicit (path, setting) rows of one method (:func:`_pair_run`)."""
    return _pair_run(method, paths, settings, steps, dt, unroll, hold, shared=shared)[0]


@functools.lru_cache(maxsize=64)
def _chunk_runner(method: Method, steps: int, dt: float, dtype_name: str, unroll: int,
                  devices: tuple, static: tuple = ()):
    """A jitted function of (paths, the family's shared table, setting indices, settings
    table, hold) for one method (keyed by the registry entry itself, so a re-registered
    name compiles anew), on one fixed shape: ``TILE`` rows per device. The paths come from
    :func:`_draw` (one program for every method, the replays and the report); the shared
    table (None, or the ``file`` family's) is replicated: one copy per device, read by
    every row of every tile."""
    mesh = jax.sharding.Mesh(np.asarray(devices), ("rows",))

    def local(paths, shared, sidx, table, hold):
        settings = jax.tree.map(lambda x: x[sidx], table)
        return _pair_run(method, paths, settings, steps, dt, unroll, hold, static, shared)

    sharded = jax.shard_map(
        local, mesh=mesh, in_specs=(P("rows"), P(), P("rows"), P(), P()), out_specs=P("rows"), check_vma=False
    )
    rows = NamedSharding(mesh, P("rows"))
    return jax.jit(sharded, compiler_options=kernel_compiler_options(method, dtype_name, devices)), rows, len(devices)


def _host_table(table: Settings, dtype_name: str) -> Settings:
    # Host arrays (the table is NumPy): the jitted kernel takes them as they are, where
    # jnp.asarray would compile a conversion per leaf shape.
    return jax.tree.map(lambda x: np.asarray(x, dtype_name) if np.issubdtype(np.asarray(x).dtype, np.floating)
                        else np.asarray(x), table)


def _group_kernel(g: MethodGroup, steps: int, dt: float, dtype_name: str, unroll: int, devices: tuple,
                  tile: int | None):
    """A group's jitted chunk kernel, its rows' sharding and the rows of one call."""
    method = g.method
    static = ()
    if method.prepare is not None:
        static = tuple(sorted(method.prepare(g.table, float(dt)).items()))
    runner, rows_sharding, n_dev = _chunk_runner(method, steps, float(dt), dtype_name, unroll, devices, static)
    # Fixed tiles: every call computes exactly `tile` rows per device, whatever the chunk
    # size and the device count, so every row goes through the same compiled code on the
    # same shapes and computes bit-identically wherever it falls (XLA's vectorised loops
    # and fusions depend on the shape: issue 10 item 10).
    per_call = (tile or (TILE if method.is_step else SOLVER_TILE)) * n_dev
    return runner, rows_sharding, per_call


def compile_kernel(family, g: MethodGroup, *, steps: int, dt: float, dtype_name: str, unroll: int = DEFAULT_UNROLL,
                   devices: Sequence | None = None, tile: int | None = None):
    """Compile group ``g``'s chunk kernel for ``family``'s paths, once in this process
    (:func:`jaxik.core._compile.once`: a thread that needs it while another compiles it
    waits), from the paths' shapes, so it needs no drawn path. Returns what a call of it
    takes besides the rows: ``(runner, rows' sharding, rows per call, host table)``."""
    devices = tuple(jax.local_devices() if devices is None else devices)
    runner, rows_sharding, per_call = _group_kernel(g, int(steps), float(dt), dtype_name, unroll, devices, tile)
    with jax.enable_x64(dtype_name == "float64"):
        table = _host_table(g.table, dtype_name)
        shared = family_table(family, int(steps), float(dt), dtype_name)
        if shared is not None:
            replicated = NamedSharding(jax.sharding.Mesh(np.asarray(devices), ("rows",)), P())
            shared = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=replicated), shared)
        paths = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=rows_sharding),
                             drawn_shapes(family, dtype_name, per_call))
        sidx = jax.ShapeDtypeStruct((per_call,), np.int32, sharding=rows_sharding)
        hold = np.asarray(np.inf, dtype_name)
        # One compile per program: the kernel, the paths' family and the group's table shapes.
        key = ("chunk kernel", runner, family, per_call,
               tuple((x.shape, x.dtype.str) for x in jax.tree.leaves(table)), jax.tree.structure(table))
        once(key, lambda: runner.lower(paths, shared, sidx, table, hold).compile())
    return runner, rows_sharding, per_call, table


def compile_ahead(family, groups: Sequence[MethodGroup], *, steps: int, dt: float, dtype_name: str,
                  unroll: int = DEFAULT_UNROLL, devices: Sequence | None = None,
                  tile: int | None = None) -> list[concurrent.futures.Future]:
    """Start compiling ``family``'s draw program and ``groups``' kernels side by side in
    background threads (XLA compiles with the GIL released, one core each) and return at
    once, with their futures: a run calls it for every group of its chunks before the
    first, so that a later chunk's kernels compile while the first chunk runs instead of
    after it; :func:`run_chunk` waits for a kernel being compiled here rather than
    compiling it again. A failed compile is raised by the ``run_chunk`` that needs it."""
    pool = concurrent.futures.ThreadPoolExecutor(len(groups) + 1, thread_name_prefix="jaxik-compile")
    futures = [pool.submit(compile_draw, family, dtype_name)]
    futures += [pool.submit(compile_kernel, family, g, steps=steps, dt=dt, dtype_name=dtype_name, unroll=unroll,
                            devices=devices, tile=tile) for g in groups]
    pool.shutdown(wait=False)
    return futures


def run_chunk(
    family, trajectory: np.ndarray, setting: np.ndarray, groups: Sequence[MethodGroup], *, seed: int, steps: int,
    dt: float, dtype_name: str, unroll: int = DEFAULT_UNROLL, devices: Sequence | None = None,
    hold: float = math.inf, tile: int | None = None,
) -> list[tuple[np.ndarray, Metrics, dict] | None]:
    """Compute the rows ``(trajectory[i], setting[i])`` (a setting index into the whole list
    the groups index; the plan's rows, :class:`jaxik.batch.BatchPlan`); returns, per group,
    ``(positions in the rows, Metrics, extras)`` as host arrays (None for a group with no row here).

    The rows of each method go through that method's kernel only, ``tile`` rows per
    device at a time (default :data:`TILE`, :data:`SOLVER_TILE` for whole-path solvers).
    ``hold`` (s, checked by the caller): each row ends ``hold`` s after its path's end, at
    the latest at step ``steps - 1`` (inf: every row runs ``steps``).
    """
    devices = tuple(jax.local_devices() if devices is None else devices)
    trajectory, setting = np.asarray(trajectory), np.asarray(setting)
    n_total = sum(len(g.index) for g in groups)
    # Each trajectory of the chunk drawn once (its settings share it), on the one draw
    # program; the kernels take the drawn paths.
    traj_ids, where = np.unique(trajectory, return_inverse=True)
    pool = concurrent.futures.ThreadPoolExecutor(len(groups) + 1)
    drawing = pool.submit(_draw, family, seed, traj_ids, dtype_name)
    # The family's shared table (the file family's; built on the host once per run), put on
    # each device once for the chunk: every tile of every method reads that one copy.
    shared = family_table(family, int(steps), float(dt), dtype_name)
    if shared is not None:
        with jax.enable_x64(dtype_name == "float64"):
            shared = jax.device_put(shared, NamedSharding(jax.sharding.Mesh(np.asarray(devices), ("rows",)), P()))

    def one_group(g):
        local = np.full(n_total, -1)
        local[g.index] = np.arange(len(g.index))
        mine = np.flatnonzero(local[setting] >= 0)
        if mine.size == 0:
            return None
        # Compiled from the paths' shapes while the draw runs (or found compiled ahead).
        runner, rows_sharding, per_call, table = compile_kernel(family, g, steps=steps, dt=dt, dtype_name=dtype_name,
                                                                unroll=unroll, devices=devices, tile=tile)
        r = trajectory[mine]
        size = math.ceil(r.size / per_call) * per_call
        pos = np.concatenate([mine, np.full(size - r.size, mine[-1])])  # row positions in the chunk
        parts_m, parts_x = [], []
        with jax.enable_x64(dtype_name == "float64"):
            hold_arr = np.asarray(hold, dtype_name)
            drawn = drawing.result()
            for lo in range(0, size, per_call):
                at = pos[lo:lo + per_call]
                paths = jax.device_put(jax.tree.map(lambda x: x[where[at]], drawn), rows_sharding)
                sidx = jax.device_put(local[setting[at]].astype(np.int32), rows_sharding)
                pm, px = runner(paths, shared, sidx, table, hold_arr)
                parts_m.append(pm)
                parts_x.append(px)
            m = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[: r.size], *parts_m)
            extra = {k: np.concatenate([np.asarray(p[k]) for p in parts_x])[: r.size] for k in parts_x[0]}
        return mine, m, extra

    # The methods' kernels run side by side: the first chunk compiles them at once (XLA
    # compiles with the GIL released, one core each), which on 2 cores takes the
    # compile-bound small sweeps from the sum of the compile times toward the largest.
    with pool:
        return list(pool.map(one_group, groups))
