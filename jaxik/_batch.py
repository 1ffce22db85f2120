"""The batch engine: (trajectory, setting) pairs in one jitted, sharded, time-major loop.

Layout (the one place where batching is applied): the per-sample step of
:mod:`jaxik._step` is ``vmap``-ed over the rows of a tile, and looped over time with the
batch inside the loop (time-major). Each row's path is drawn from ``(seed, trajectory
id)`` as compact parameters (:func:`_draw`: one jitted program, TILE ids at a time, shared
with the replays and the report; once per trajectory of a chunk) and evaluated at every
step inside the kernel, so no ``(T, B, ·)`` array ever exists and memory does not grow
with the number of steps. Tiles are sharded over the local devices (one CPU device per core, or
the GPUs) with ``shard_map``: rows never interact.

Per tile and step, the relay's two J± probes run only if some row of the tile needs them
(``lax.cond``, :class:`jaxik._step.Stages`); a row ends ``hold`` s after its path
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
compiles: on a small sweep the compile times overlap instead of adding up.
"""

from __future__ import annotations

import concurrent.futures
import functools
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from jax.sharding import NamedSharding, PartitionSpec as P
from jaxtyping import Array, Int

from . import _methods, _step
from ._families import FAMILIES, family_from_name
from ._metrics import Metrics
from ._params import Settings, cast_floats
from ._paths import Path, arc_length_at, evaluate, sample
from ._table import metrics_columns, settings_columns, settings_frame
from ._trajectory import Trajectory
from ._validate import check_uint32

DEFAULT_CHUNK = 4096
DEFAULT_UNROLL = 1
# Rows per device in one kernel call, whatever the chunk size and the device count: the
# one compiled shape that makes rows reproducible (see run_chunk). 256 rows = 32 AVX2
# float32 vectors; benchmarks/README.md measures the throughput against larger tiles.
TILE = 256
# The same for whole-path solvers (the oracle), whose cost per row is ~10^3 IK solutions
# per step: a small sweep is not padded up to 256 copies of its last row per device.
SOLVER_TILE = 16


# ---------------------------------------------------------------- devices
def use_host_devices(n: int | None = None) -> int:
    """Ask for one CPU device per core (or ``n``) before JAX starts its backends.

    Respects a host device count the user already chose (``XLA_FLAGS`` or
    ``jax_num_cpu_devices``), and does nothing once the backends are running (then the
    batch uses whatever devices there are). Returns the number of local devices JAX
    will have (or has).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    initialized = jax._src.xla_bridge.backends_are_initialized()  # noqa: SLF001
    chosen = "xla_force_host_platform_device_count" in flags or jax.config.jax_num_cpu_devices != -1
    if not initialized and (n is not None or not chosen):
        jax.config.update("jax_num_cpu_devices", int(n or os.cpu_count() or 1))
    return jax.local_device_count()


# ---------------------------------------------------------------- settings
def stack_settings(settings: Settings | Sequence[Settings]) -> Settings:
    """A batched :class:`Settings` (leading axis = setting index) from one or many of one method."""
    if isinstance(settings, Settings):
        if np.ndim(settings.gen.J_th) == 1:
            return settings
        settings = [settings]
    settings = list(settings)
    if not settings:
        raise ValueError("settings must hold at least one Settings, got an empty sequence")
    for i, s in enumerate(settings):
        if not isinstance(s, Settings):
            raise ValueError(f"settings[{i}] must be a jaxik.Settings, got {type(s).__name__}")
    methods = {s.method for s in settings}
    if len(methods) > 1:
        raise ValueError(f"stack_settings stacks settings of one method, got {sorted(methods)} "
                         "(group_settings splits them)")
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *settings)


@dataclass(frozen=True)
class MethodGroup:
    """The settings of one method: their indices in the whole list and their stacked table."""

    method: str
    index: np.ndarray
    table: Settings


def group_settings(settings: Settings | Sequence[Settings]) -> list[MethodGroup]:
    """Split settings by method (static per group: one compiled kernel each)."""
    if isinstance(settings, Settings):
        st = stack_settings(settings)
        return [MethodGroup(st.method, np.arange(n_settings(st)), st)]
    settings = list(settings)
    stack_settings(settings[:1])  # the checks of one setting
    for i, s in enumerate(settings):
        if not isinstance(s, Settings):
            raise ValueError(f"settings[{i}] must be a jaxik.Settings, got {type(s).__name__}")
    order = list(dict.fromkeys(s.method for s in settings))
    out = []
    for m in order:
        idx = np.array([i for i, s in enumerate(settings) if s.method == m])
        out.append(MethodGroup(m, idx, stack_settings([settings[i] for i in idx])))
    return out


def n_settings(settings: Settings) -> int:
    return int(np.shape(settings.gen.J_th)[0])


def _total_settings(groups: list[MethodGroup]) -> int:
    return sum(len(g.index) for g in groups)


def _settings_frame(settings) -> pd.DataFrame:
    if isinstance(settings, Settings):
        return pd.DataFrame(settings_columns(stack_settings(settings)))
    return settings_frame(list(settings))


# ---------------------------------------------------------------- kernel
def last_step(path: Path, speed, steps: int, dt, hold) -> Int[Array, ""]:
    """The index of a row's last step: ``t_end = min((steps-1)·dt, L/v + hold)``, as
    ``floor(·/dt)`` (``hold = inf``: every row runs all ``steps``). One definition, used by
    the kernel and by :func:`row_steps` (docs/method.md, "Duration")."""
    dtype = path.orientation.a0.dtype
    dt = jnp.asarray(dt, dtype)
    k = jnp.floor((path.total_length / jnp.asarray(speed, dtype) + jnp.asarray(hold, dtype)) / dt)
    # Compared in floating point, cast only when below steps - 1 (inf and huge values never
    # reach the int32 cast).
    return jnp.where(k >= steps - 1, steps - 1, jnp.maximum(k, 0).astype(jnp.int32)).astype(jnp.int32)


def _pair_run(paths: Path, settings: Settings, steps: int, dt, unroll: int, hold=jnp.inf,
              static: tuple = ()) -> tuple[Metrics, dict]:
    """Metrics (and the method's extra metrics) of row i = path i under setting i
    (batched pytrees, leading axis B); one method for every row.

    Row i runs steps ``0..k_end_i`` (:func:`last_step`); past its end a row is inactive
    (its carry is frozen: nothing is emitted or counted) and the loop ends when every
    row of the batch has ended. Rows never interact, so neither the early end nor the
    skipped J± probes change any row's numbers. ``static``: a solver's ``prepare``
    keywords, as sorted items (a whole-path solver covers all ``steps``: it ignores ``hold``)."""
    method = _methods.get(settings.method)
    dtype = paths.orientation.a0.dtype
    settings = cast_floats(settings, dtype)
    if not method.is_step:
        return method.solve(paths, settings, steps, dt, **dict(static))
    dt = jnp.asarray(dt, dtype)
    batch = paths.orientation.angle.shape[0]
    carry0 = jax.vmap(lambda _: _step.init(dtype, method=method.name))(jnp.arange(batch))
    k_end = jnp.broadcast_to(jax.vmap(lambda p, v: last_step(p, v, steps, dt, hold))(paths, settings.tool_speed),
                             (batch,))
    split = _step.stages(method)
    freeze = jax.vmap(lambda a, new, old: jax.tree.map(lambda x, y: jnp.where(a, x, y), new, old))

    def one_step(carry, k):
        t = k.astype(dtype) * dt
        active = k <= k_end
        s = jax.vmap(arc_length_at, in_axes=(0, None, 0))(paths, t, settings.tool_speed)
        pose = jax.vmap(evaluate)(paths, s)
        if split is None:
            new, _, _ = jax.vmap(_step.step, in_axes=(0, 0, 0, None, None, 0, None))(
                carry, pose, s, t, k, settings, dt)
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
    s_end = jax.vmap(arc_length_at)(paths, t_end, settings.tool_speed)
    m = jax.vmap(lambda c, se, te, st: _step.finish(c, se, te, dt, st))(carry, s_end, t_end, settings)
    return m, jax.vmap(lambda c: _step.extras(c, method.name))(carry)


def _pair_metrics(paths: Path, settings: Settings, steps: int, dt, unroll: int, hold=jnp.inf) -> Metrics:
    return _pair_run(paths, settings, steps, dt, unroll, hold)[0]


def batch_metrics(paths: Path, settings: Settings, steps: int, dt, unroll: int = DEFAULT_UNROLL,
                  hold: float | None = None) -> Metrics:
    """Jitted metrics of explicit (path, setting) rows: both batched with leading axis B.
    ``hold``: each row ends ``hold`` s after its path (None: every row runs ``steps``)."""
    return _pair_metrics_jit(paths, settings, int(steps), float(dt), int(unroll), _hold(hold))


_pair_metrics_jit = jax.jit(_pair_metrics, static_argnums=(2, 3, 4))


def _hold(hold) -> float:
    """``hold`` checked; None becomes inf (every row runs all steps). A traced argument of
    the kernel: any hold runs on the same compiled code."""
    if hold is None:
        return math.inf
    if isinstance(hold, bool) or not isinstance(hold, (int, float, np.integer, np.floating)) or not hold >= 0:
        raise ValueError(f"hold must be a number of seconds >= 0 (inf or None: every row runs all steps), "
                         f"got {hold!r}")
    return float(hold)


@functools.lru_cache(maxsize=64)
def _chunk_runner(method: _methods.Method, steps: int, dt: float, dtype_name: str, unroll: int,
                  devices: tuple, static: tuple = ()):
    """A jitted function of (paths, setting indices, settings table, hold) for one method
    (keyed by the registry entry itself, so a re-registered name compiles anew), on one
    fixed shape: ``TILE`` rows per device. The paths come from :func:`_draw` (one program
    for every method, the replays and the report)."""
    mesh = jax.sharding.Mesh(np.asarray(devices), ("rows",))

    def local(paths, sidx, table, hold):
        settings = jax.tree.map(lambda x: x[sidx], table)
        return _pair_run(paths, settings, steps, dt, unroll, hold, static)

    sharded = jax.shard_map(
        local, mesh=mesh, in_specs=(P("rows"), P("rows"), P(), P()), out_specs=P("rows"), check_vma=False
    )
    rows = NamedSharding(mesh, P("rows"))
    return jax.jit(sharded), rows, len(devices)


# ---------------------------------------------------------------- plan
@dataclass(frozen=True)
class BatchPlan:
    """Which rows a sweep has and how they are cut into chunks.

    Row ``r`` is trajectory ``r % n_paths`` under setting ``r // n_paths``. Chunk ``c``
    holds rows ``[c·chunk_size, (c+1)·chunk_size)``.
    """

    n_paths: int
    n_settings: int
    chunk_size: int

    @property
    def n_rows(self) -> int:
        return self.n_paths * self.n_settings

    @property
    def n_chunks(self) -> int:
        return math.ceil(self.n_rows / self.chunk_size)

    def rows(self, chunk: int) -> np.ndarray:
        return np.arange(chunk * self.chunk_size, min((chunk + 1) * self.chunk_size, self.n_rows))


def make_plan(n_paths: int, n_set: int, chunk_size: int) -> BatchPlan:
    """A plan whose chunks are no larger than the whole batch (a small sweep is not
    padded up to a large default chunk)."""
    return BatchPlan(n_paths, n_set, max(1, min(chunk_size, n_paths * n_set)))


def _resolve_family(family):
    if isinstance(family, str):
        return family_from_name(family)
    if not isinstance(family, tuple(FAMILIES.values())):
        raise ValueError(f"family must be one of {list(FAMILIES)} or a family object, got {family!r}")
    return family


def _resolve_dtype(dtype):
    if dtype is None:
        return jnp.zeros(()).dtype.name
    name = jnp.dtype(dtype).name
    if name not in ("float32", "float64"):
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")
    return name


def validate(n_paths, steps, dt, chunk_size):
    if not isinstance(n_paths, (int, np.integer)) or n_paths < 1:
        raise ValueError(f"n_paths must be a positive integer, got {n_paths!r}")
    if not isinstance(steps, (int, np.integer)) or steps < 2:
        raise ValueError(f"steps (T) must be an integer >= 2, got {steps!r}")
    if not (isinstance(dt, (int, float, np.floating)) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    if not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")


def run_chunk(
    family, plan: BatchPlan, chunk: int, groups: list[MethodGroup] | Settings, *, seed: int, steps: int,
    dt: float, dtype_name: str, unroll: int = DEFAULT_UNROLL, devices: Sequence | None = None,
    hold: float | None = None, tile: int | None = None,
) -> dict[str, np.ndarray]:
    """Compute one chunk of a plan; returns its columns (ids, setting index, metrics).

    The chunk's rows of each method go through that method's kernel only, ``tile`` rows
    per device at a time (default :data:`TILE`, :data:`SOLVER_TILE` for whole-path solvers). ``hold``: each row ends ``hold`` s after
    its path's end, at the latest at step ``steps - 1`` (None: every row runs ``steps``).
    """
    hold = _hold(hold)
    if isinstance(groups, Settings):
        groups = group_settings(groups)
    devices = tuple(jax.local_devices() if devices is None else devices)
    rows = plan.rows(chunk)
    setting = rows // plan.n_paths
    extra_names = list(dict.fromkeys(n for g in groups for n in _methods.get(g.method).metrics))
    pieces: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    # Each trajectory of the chunk drawn once (its settings share it), on the one draw
    # program; the kernels take the drawn paths.
    traj_ids, where = np.unique(rows % plan.n_paths, return_inverse=True)
    pool = concurrent.futures.ThreadPoolExecutor(len(groups) + 1)
    drawing = pool.submit(_draw, family, seed, traj_ids, dtype_name)

    def one_group(g):
        local = np.full(_total_settings(groups), -1)
        local[g.index] = np.arange(len(g.index))
        mine = np.flatnonzero(local[setting] >= 0)
        if mine.size == 0:
            return None
        method = _methods.get(g.method)
        static = ()
        if method.prepare is not None:
            static = tuple(sorted(method.prepare(g.table, float(dt)).items()))
        runner, rows_sharding, n_dev = _chunk_runner(method, steps, float(dt), dtype_name, unroll, devices, static)
        # Fixed tiles: every call computes exactly `tile` rows per device, whatever the
        # chunk size and the device count, so every row goes through the same compiled
        # code on the same shapes and computes bit-identically wherever it falls (XLA's
        # vectorised loops and fusions depend on the shape: issue 10 item 10).
        r = rows[mine]
        per_call = (tile or (TILE if method.is_step else SOLVER_TILE)) * n_dev
        size = math.ceil(r.size / per_call) * per_call
        pos = np.concatenate([mine, np.full(size - r.size, mine[-1])])  # row positions in the chunk
        parts_m, parts_x = [], []
        with jax.enable_x64(dtype_name == "float64"):
            # Host arrays (the table is NumPy): the jitted kernel takes them as they are,
            # where jnp.asarray would compile a conversion per leaf shape.
            table = jax.tree.map(lambda x: np.asarray(x, dtype_name) if np.issubdtype(np.asarray(x).dtype, np.floating)
                                 else np.asarray(x), g.table)
            hold_arr = np.asarray(hold, dtype_name)
            if not drawing.done():  # compile the kernel from the paths' shapes meanwhile
                shapes = jax.eval_shape(_family_sampler(family, dtype_name), np.uint32(0),
                                        np.zeros(per_call, np.uint32))
                spec = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=rows_sharding),
                                    shapes)
                sidx_spec = jax.ShapeDtypeStruct((per_call,), np.int32, sharding=rows_sharding)
                runner.lower(spec, sidx_spec, table, hold_arr).compile()
            drawn = drawing.result()
            for lo in range(0, size, per_call):
                at = pos[lo:lo + per_call]
                paths = jax.device_put(jax.tree.map(lambda x: x[where[at]], drawn), rows_sharding)
                sidx = jax.device_put(local[setting[at]].astype(np.int32), rows_sharding)
                pm, px = runner(paths, sidx, table, hold_arr)
                parts_m.append(pm)
                parts_x.append(px)
            m = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[: r.size], *parts_m)
            extra = {k: np.concatenate([np.asarray(p[k]) for p in parts_x])[: r.size] for k in parts_x[0]}
        if method.columns is not None:
            extra = method.columns(extra)
        cols = metrics_columns(m)
        cols.update({k: v for k, v in extra.items() if k in extra_names})
        return mine, cols

    # The methods' kernels run side by side: the first chunk compiles them at once (XLA
    # compiles with the GIL released, one core each), which on 2 cores takes the
    # compile-bound small sweeps from the sum of the compile times toward the largest.
    with pool:
        done = list(pool.map(one_group, groups))
    for res in done:
        if res is None:
            continue
        mine, cols = res
        for k, v in cols.items():
            pieces.setdefault(k, []).append((mine, v))
    text = {n for g in groups for n in _methods.get(g.method).text}
    out = {k: _combine(rows.size, p, dtype_name) for k, p in pieces.items() if k not in extra_names}
    for k in extra_names:  # one type in every chunk, whichever methods it holds
        out[k] = _extra_column(rows.size, pieces.get(k, []), dtype_name, k in text)
    return {"row": rows, "trajectory": rows % plan.n_paths, "setting": setting, **out}


def _combine(n: int, pieces: list[tuple[np.ndarray, np.ndarray]], dtype_name: str) -> np.ndarray:
    """One column of a chunk from its methods' pieces ``(row positions, values)``.

    Rows no piece covers (another method's extra column) hold NaN, or None in a text
    column; a bool or int column with such rows becomes float (1.0 / 0.0 / NaN), never a
    bool array whose NaN would read True."""
    covered = sum(len(i) for i, _ in pieces)
    kinds = {v.dtype.kind for _, v in pieces}
    if "O" in kinds or "U" in kinds:
        out = np.full(n, None, object)
    elif covered < n or len({v.dtype for _, v in pieces}) > 1:
        if kinds <= {"b", "i", "u"} and covered == n:
            dt = np.result_type(*[v.dtype for _, v in pieces])
            out = np.empty(n, dt)
        else:
            out = np.full(n, np.nan, np.result_type(jnp.dtype(dtype_name), *[v.dtype for _, v in pieces
                                                                              if v.dtype.kind == "f"]))
    else:
        out = np.empty(n, pieces[0][1].dtype)
    for i, v in pieces:
        out[i] = v
    return out


def _extra_column(n: int, pieces: list, dtype_name: str, text: bool):
    """A method's extra column over a chunk: text (pandas strings, null elsewhere) or a
    float of the run's dtype (NaN elsewhere; a bool is 1.0 / 0.0)."""
    if text:
        out = np.full(n, None, object)
        for i, v in pieces:
            out[i] = v
        return pd.array(out, dtype="string")
    out = np.full(n, np.nan, jnp.dtype(dtype_name))
    for i, v in pieces:
        out[i] = np.asarray(v, jnp.dtype(dtype_name))
    return out


def iter_batch(
    family="seed_like",
    n_paths: int = 256,
    settings: Settings | Sequence[Settings] | None = None,
    *,
    seed: int = 0,
    steps: int = 3000,
    dt: float = 0.01,
    dtype=None,
    chunk_size: int = DEFAULT_CHUNK,
    chunks: Sequence[int] | None = None,
    devices: Sequence | None = None,
    unroll: int = DEFAULT_UNROLL,
    hold: float | None = None,
) -> Iterator[tuple[int, pd.DataFrame]]:
    """Yield ``(chunk index, runs table of that chunk)`` as each chunk finishes.

    ``chunks`` restricts the work to those chunk indices (resume, multi-process); the
    arguments are those of :func:`run_batch`.
    """
    fam = _resolve_family(family)
    validate(n_paths, steps, dt, chunk_size)
    # The kernel takes the seed as uint32 and the ids as int32: refuse what would wrap.
    seed = int(check_uint32("seed", seed))
    if n_paths > 2**31 - 1:
        raise ValueError(f"n_paths must be at most 2**31 - 1 (trajectory ids are int32), got {n_paths!r}")
    hold = _hold(hold)
    if devices is None:
        use_host_devices()
    settings = Settings() if settings is None else settings
    groups = group_settings(settings)
    dtype_name = _resolve_dtype(dtype)
    plan = make_plan(int(n_paths), _total_settings(groups), int(chunk_size))
    scols = _settings_frame(settings)
    todo = range(plan.n_chunks) if chunks is None else chunks
    for c in todo:
        cols = run_chunk(fam, plan, c, groups, seed=seed, steps=steps, dt=dt, dtype_name=dtype_name,
                         unroll=unroll, devices=devices, hold=hold)
        yield c, assemble(cols, scols, fam.name, seed)


def assemble(cols: dict, setting_frame: pd.DataFrame, family_name: str, seed: int) -> pd.DataFrame:
    """Join a chunk's metric columns with its setting columns into the runs table."""
    head = pd.DataFrame({
        "row": cols["row"], "trajectory": cols["trajectory"], "family": family_name,
        "seed": seed, "setting": cols["setting"],
    })
    settings_part = setting_frame.iloc[cols["setting"]].reset_index(drop=True)
    metrics_part = pd.DataFrame({k: v for k, v in cols.items() if k not in ("row", "trajectory", "setting")})
    return pd.concat([head, settings_part, metrics_part], axis=1)


def run_batch(
    family="seed_like",
    n_paths: int = 256,
    settings: Settings | Sequence[Settings] | None = None,
    *,
    seed: int = 0,
    steps: int = 3000,
    dt: float = 0.01,
    dtype=None,
    chunk_size: int = DEFAULT_CHUNK,
    devices: Sequence | None = None,
    unroll: int = DEFAULT_UNROLL,
    progress: Callable[[int, int], None] | None = None,
    hold: float | None = None,
) -> pd.DataFrame:
    """Simulate ``n_paths`` random paths of ``family`` under every setting; one row per pair.

    Args:
        family: ``"seed_like"``, ``"spline"``, ``"paper"`` or a family object
            (:class:`jaxik.SeedLike`, :class:`jaxik.Spline`, :class:`jaxik.Paper`) with its parameters.
        n_paths: trajectories per setting; trajectory ``i`` depends only on ``(seed, i)``.
        settings: one :class:`jaxik.Settings`, a sequence of them, or a batched one
            (leading axis = setting); defaults to the seed's settings with the relay on.
        seed: the PRNG seed of the path family.
        steps, dt: time steps T and step dt (s): the longest run; ``(steps-1)·dt`` is the
            sweep's ``duration``.
        hold: seconds each row runs after its path's end (``L/v``): row i lasts
            ``min((steps-1)·dt, L_i/v_i + hold)`` and its steps after that are inactive;
            None (or inf) = every row runs all ``steps`` (sweeps default to 1 s).
        dtype: ``"float32"`` or ``"float64"`` (default: JAX's default float).
        chunk_size: rows per chunk (one runs-table part); each chunk runs as fixed tiles of
            :data:`TILE` rows per device, so rows do not depend on it.
        devices: the devices to shard over (default: all local devices).
        unroll: time steps unrolled per scan iteration.
        progress: called as ``progress(rows_done, rows_total)`` after each chunk.

    Returns:
        A DataFrame with one row per (trajectory, setting): ``row``, ``trajectory``,
        ``family``, ``seed``, ``setting``, every setting as a column and every metric as a
        column (names in :mod:`jaxik._table`).
    """
    parts = []
    done = 0
    for _, df in iter_batch(family, n_paths, settings, seed=seed, steps=steps, dt=dt, dtype=dtype,
                            chunk_size=chunk_size, devices=devices, unroll=unroll, hold=hold):
        if not parts:  # inputs are valid once the first chunk is back
            total = n_paths * _total_settings(group_settings(Settings() if settings is None else settings))
        parts.append(df)
        done += len(df)
        if progress is not None:
            progress(done, total)
    return pd.concat(parts, ignore_index=True)


def sample_paths(family, seed: int, ids, steps: int, dt: float, speed=Settings.tool_speed, dtype=None) -> Trajectory:
    """Materialise paths ``ids`` of a batch as a :class:`Trajectory` with a leading batch axis.

    ``sample(sample_family(family, seed, ids, dtype), steps, dt, speed)``: the same paths
    as :func:`run_batch` with the same ``family`` and ``seed``, sampled at ``steps`` times
    ``k·dt`` at tool ``speed`` (a scalar or one per id): ``simulate`` on ``traj[i]``
    reproduces row ``ids[i]``'s metrics with full history. The arguments follow the two
    stages: ``(family, seed, ids)`` of :func:`sample_family`, then ``(steps, dt, speed)``
    of :func:`jaxik.sample`, and ``dtype``.
    """
    validate(1, steps, dt, 1)
    dtype_name = _resolve_dtype(dtype)
    ids = np.atleast_1d(check_uint32("ids", ids))
    with jax.enable_x64(dtype_name == "float64"):
        paths = sample_family(family, seed, ids, dtype_name)
        speed = np.broadcast_to(np.asarray(speed, dtype_name), ids.shape)
        return sample(paths, steps, dt, speed)


def sample_family(family, seed: int, ids, dtype=None) -> Path:
    """The batched :class:`Path` of paths ``ids`` of ``family`` (a name or a family
    object) for ``seed``: ``family.sample(key_i, dtype)`` with ``key_i`` of ``(seed, i)``
    (``jaxik.paths.path_keys``), on the draw program that the batch kernel's rows use."""
    fam = _resolve_family(family)
    dtype_name = _resolve_dtype(dtype)
    # ids and seed enter the PRNG as uint32: a value outside [0, 2**32) would silently
    # wrap into another trajectory's key.
    ids = np.atleast_1d(check_uint32("ids", ids))
    drawn = _draw(fam, int(check_uint32("seed", seed)), ids, dtype_name)
    with jax.enable_x64(dtype_name == "float64"):
        return jax.tree.map(jax.device_put, drawn)


def _draw(fam, seed: int, ids: np.ndarray, dtype_name: str) -> Path:
    """Paths ``ids`` of ``fam`` as host arrays: drawn in tiles of TILE ids (the last one
    padded) on one jitted program per (family, dtype), which the kernels, the replays and
    the report's paths all use, so a path is the same numbers wherever it is drawn (and
    one compile serves them all; an eager vmap compiled each op of a draw anew)."""
    ids = np.asarray(ids).astype(np.uint32)
    size = max(1, math.ceil(ids.size / TILE)) * TILE
    padded = np.concatenate([ids, np.full(size - ids.size, ids[-1] if ids.size else 0, np.uint32)])
    with jax.enable_x64(dtype_name == "float64"):
        draw = _family_sampler(fam, dtype_name)
        tiles = [draw(np.uint32(seed), padded[lo:lo + TILE]) for lo in range(0, size, TILE)]
        return jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[: ids.size], *tiles)


@functools.lru_cache(maxsize=32)
def _family_sampler(fam, dtype_name: str):
    dtype = jnp.dtype(dtype_name)

    def draw(seed, ids):
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(ids)
        return jax.vmap(lambda k: fam.sample(k, dtype))(keys)

    return jax.jit(draw)


@functools.lru_cache(maxsize=32)
def _last_steps(steps: int, dt: float):
    return jax.jit(jax.vmap(lambda p, v, h: last_step(p, v, steps, dt, h), in_axes=(0, 0, None)))


def row_steps(family, seed: int, ids, steps: int, dt: float, speed=Settings.tool_speed, hold=None,
              dtype=None) -> np.ndarray:
    """How many steps rows ``ids`` of a batch ran (:func:`last_step` + 1), for the same
    arguments as :func:`run_batch` (``speed``: the rows' ``tool_speed``, a scalar or one
    per id). ``simulate(sample_paths(family, seed, ids, steps, dt, speed)[i][:n[i]], st)``
    with ``n = row_steps(...)`` reproduces row ``ids[i]``."""
    validate(1, steps, dt, 1)
    hold = _hold(hold)
    dtype_name = _resolve_dtype(dtype)
    ids = np.atleast_1d(np.asarray(ids))
    with jax.enable_x64(dtype_name == "float64"):
        paths = sample_family(family, seed, ids, dtype_name)
        speed = np.broadcast_to(np.asarray(speed, dtype_name), ids.shape)
        # hold traced, as in the kernel (a folded constant could round differently).
        k = _last_steps(int(steps), float(dt))(paths, speed, np.asarray(hold, dtype_name))
        return np.broadcast_to(np.asarray(k), ids.shape) + 1
