"""``run_batch``: (trajectory, setting) rows as a runs table.

Groups the settings by method (each group is handed to the kernel with its
:class:`jaxik.methods.Method`), cuts the rows into chunks (:class:`BatchPlan`), runs each
chunk through :func:`jaxik.engine._kernel.run_chunk` and assembles its columns with the
setting columns into the runs table (:mod:`jaxik.batch._table`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxik.core import _registry
from jaxik.core._params import Settings
from jaxik.core._run_keys import RUN_SPECS, check_run_value, hold_seconds
from jaxik.core._validate import resolve_dtype
from jaxik.batch._table import metrics_columns, settings_columns, settings_frame
from jaxik.engine._devices import check_devices, use_host_devices
from jaxik.engine._kernel import DEFAULT_UNROLL, MethodGroup, compile_ahead, pair_metrics, run_chunk
from jaxik.paths._draw import check_time
from jaxik.paths._families import resolve_family

DEFAULT_CHUNK = RUN_SPECS["chunk_size"].default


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


def _kernel_setting(s: Settings, dtype_name: str | None) -> Settings:
    """The setting a kernel computes a row of ``s`` with in ``dtype_name``: its own, or for
    a method with ``batch_as`` there (the fixed base in float32) the other method's
    (:class:`jaxik.core._registry.Method`)."""
    to = _registry.get(s.method).batch_as
    return to[1](s) if to is not None and dtype_name in to[2] else s


def group_settings(settings: Settings | Sequence[Settings], dtype_name: str | None = None) -> list[MethodGroup]:
    """Split settings by the method whose kernel computes them in ``dtype_name`` and its
    static parameters (one compiled kernel each; the fixed base's float32 rows go through
    the relay's; None: every method's own, for counting)."""
    if isinstance(settings, Settings):
        st = _kernel_setting(stack_settings(settings), dtype_name)
        return [MethodGroup(_registry.get(st.method), np.arange(n_settings(st)), st)]
    settings = list(settings)
    stack_settings(settings[:1])  # the checks of one setting
    for i, s in enumerate(settings):
        if not isinstance(s, Settings):
            raise ValueError(f"settings[{i}] must be a jaxik.Settings, got {type(s).__name__}")
    settings = [_kernel_setting(s, dtype_name) for s in settings]
    # One group per method and per value of its static parameters (pytree metadata, e.g. the
    # oracle's grid refinement, the preview's window): each value is its own compiled kernel.
    def key(s):
        return s.method, jax.tree_util.tree_structure(s.params)

    order = list(dict.fromkeys(key(s) for s in settings))
    out = []
    for kk in order:
        idx = np.array([i for i, s in enumerate(settings) if key(s) == kk])
        out.append(MethodGroup(_registry.get(kk[0]), idx, stack_settings([settings[i] for i in idx])))
    return out


def n_settings(settings: Settings) -> int:
    return int(np.shape(settings.gen.J_th)[0])


def _total_settings(groups: list[MethodGroup]) -> int:
    return sum(len(g.index) for g in groups)


def _settings_frame(settings) -> pd.DataFrame:
    if isinstance(settings, Settings):
        return pd.DataFrame(settings_columns(stack_settings(settings)))
    return settings_frame(list(settings))


@dataclass(frozen=True)
class BatchPlan:
    """Which rows a sweep has and how they are cut into chunks.

    Setting ``s`` runs trajectories ``0..n_s-1`` (``counts[s]``; None: every setting runs
    ``n_paths``) as the rows ``offsets[s] .. offsets[s] + n_s - 1``, in setting order:
    row ``r`` of setting ``s`` is trajectory ``r - offsets[s]``. With every ``n_s`` equal
    to ``n_paths`` this is row ``r`` = trajectory ``r % n_paths`` under setting
    ``r // n_paths``, the same rows, chunks and parts as a plan without counts. Chunk
    ``c`` holds rows ``[c·chunk_size, (c+1)·chunk_size)``.
    """

    n_paths: int
    n_settings: int
    chunk_size: int
    counts: tuple[int, ...] | None = None

    def setting_counts(self) -> np.ndarray:
        """Trajectories per setting."""
        if self.counts is None:
            return np.full(self.n_settings, self.n_paths, np.int64)
        return np.asarray(self.counts, np.int64)

    @property
    def offsets(self) -> np.ndarray:
        """The first row of each setting."""
        return np.concatenate([[0], np.cumsum(self.setting_counts())[:-1]]).astype(np.int64)

    @property
    def n_rows(self) -> int:
        return int(self.setting_counts().sum())

    @property
    def n_chunks(self) -> int:
        return math.ceil(self.n_rows / self.chunk_size)

    def rows(self, chunk: int) -> np.ndarray:
        return np.arange(chunk * self.chunk_size, min((chunk + 1) * self.chunk_size, self.n_rows))

    def setting(self, rows: np.ndarray) -> np.ndarray:
        """The setting index of each row."""
        return np.searchsorted(self.offsets, np.asarray(rows), side="right") - 1

    def trajectory(self, rows: np.ndarray) -> np.ndarray:
        """The trajectory id of each row (the same ids in every setting and family)."""
        rows = np.asarray(rows)
        return rows - self.offsets[self.setting(rows)]


def make_plan(n_paths: int, n_set: int, chunk_size: int, counts=None) -> BatchPlan:
    """A plan whose chunks are no larger than the whole batch (a small sweep is not
    padded up to a large default chunk). ``counts``: trajectories per setting (each in
    ``1..n_paths``), None when every setting runs ``n_paths``; counts all equal to
    ``n_paths`` give the plan without counts."""
    if counts is not None:
        counts = tuple(int(n) for n in counts)
        if len(counts) != n_set:
            raise ValueError(f"counts: {len(counts)} trajectory counts for {n_set} settings; one per setting")
        for i, n in enumerate(counts):
            check_run_value(f"counts[{i}]", "trajectories", n)
            if n > n_paths:
                raise ValueError(f"counts[{i}] = {n}: more than n_paths = {n_paths}; a setting runs trajectories "
                                 "0..n-1 of the n_paths")
        if all(n == n_paths for n in counts):
            counts = None
    plan = BatchPlan(n_paths, n_set, 1, counts)
    return BatchPlan(n_paths, n_set, max(1, min(chunk_size, plan.n_rows)), counts)


def validate(n_paths, steps, dt, chunk_size, unroll=DEFAULT_UNROLL, dtype_name: str | None = None):
    """The batch engine's run arguments, checked by the run-level keys' declarations
    (``n_paths`` is ``trajectories``; with ``dtype_name``, ``dt`` as the kernel computes
    with it: refused if it rounds to 0 or inf there); ``unroll`` an integer >= 1 (``ValueError``)."""
    check_run_value("n_paths", "trajectories", n_paths)
    check_time(steps, dt, dtype_name)
    check_run_value("chunk_size", "chunk_size", chunk_size)
    if isinstance(unroll, bool) or not isinstance(unroll, (int, np.integer)) or unroll < 1:
        raise ValueError(f"unroll = {unroll!r}: must be an integer >= 1 (time steps per loop iteration)")


def batch_metrics(paths, settings: Settings, steps: int, dt, unroll: int = DEFAULT_UNROLL,
                  hold: float | None = None, table=None):
    """Jitted metrics of explicit (path, setting) rows: both batched with leading axis B,
    one method. ``hold``: each row ends ``hold`` s after its path (None: every row runs ``steps``).
    ``table``: a ``file`` family's paths' table for this ``steps`` and ``dt``
    (``jaxik.paths.family_table``)."""
    check_time(steps, dt, jnp.dtype(jnp.result_type(paths.orientation.a0)).name)  # dt as the paths' dtype holds it
    return pair_metrics(_registry.get(settings.method), paths, settings, int(steps), float(dt), int(unroll),
                        hold_seconds(hold), table)


def chunk_columns(family, plan: BatchPlan, chunk: int, groups: list[MethodGroup] | Settings, *, seed: int,
                  steps: int, dt: float, dtype_name: str, unroll: int = DEFAULT_UNROLL,
                  devices: Sequence | None = None, hold: float | None = None,
                  tile: int | None = None) -> dict[str, np.ndarray]:
    """Compute one chunk of a plan (:func:`jaxik.engine._kernel.run_chunk`); returns its
    columns (ids, setting index, metrics, the methods' extra columns)."""
    if isinstance(groups, Settings):
        groups = group_settings(groups, dtype_name)
    rows = plan.rows(chunk)
    trajectory, setting = plan.trajectory(rows), plan.setting(rows)
    done = run_chunk(family, trajectory, setting, groups, seed=seed, steps=steps, dt=dt, dtype_name=dtype_name,
                     unroll=unroll, devices=devices, hold=hold_seconds(hold), tile=tile)
    extra_names = list(dict.fromkeys(n for g in groups for n in g.method.metrics))
    pieces: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for g, res in zip(groups, done):
        if res is None:
            continue
        mine, m, extra = res
        if g.method.columns is not None:
            extra = g.method.columns(extra)
        cols = metrics_columns(m)
        cols.update({k: v for k, v in extra.items() if k in extra_names})
        for k, v in cols.items():
            pieces.setdefault(k, []).append((mine, v))
    text = {n for g in groups for n in g.method.text}
    out = {k: _combine(rows.size, p, dtype_name) for k, p in pieces.items() if k not in extra_names}
    for k in extra_names:  # one type in every chunk, whichever methods it holds
        out[k] = _extra_column(rows.size, pieces.get(k, []), dtype_name, k in text)
    return {"row": rows, "trajectory": trajectory, "setting": setting, **out}


def compile_chunks(family, plan: BatchPlan, chunks: Sequence[int], groups: list[MethodGroup], *, steps: int,
                   dt: float, dtype_name: str, unroll: int = DEFAULT_UNROLL, devices: Sequence | None = None,
                   tile: int | None = None) -> None:
    """Before the first of several chunks, start compiling the kernel of every group with
    rows in any of ``chunks`` (:func:`jaxik.engine._kernel.compile_ahead`), so that the
    kernels a later chunk needs compile while the first runs. The main job's gradient and
    oracle rows come after the 4096 fixed-base and relay rows of its first chunk: their
    kernels waited for that chunk to finish before they began to compile."""
    if len(chunks) < 2:  # one chunk compiles its kernels side by side already (run_chunk)
        return
    used = np.unique(np.concatenate([plan.setting(plan.rows(c)) for c in chunks]))
    needed = [g for g in groups if np.isin(g.index, used).any()]
    compile_ahead(family, needed, steps=steps, dt=dt, dtype_name=dtype_name, unroll=unroll, devices=devices,
                  tile=tile)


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
    counts: Sequence[int] | None = None,
) -> Iterator[tuple[int, pd.DataFrame]]:
    """Yield ``(chunk index, runs table of that chunk)`` as each chunk finishes.

    ``chunks`` restricts the work to those chunk indices (resume, multi-process); the
    arguments are those of :func:`run_batch`.
    """
    fam = resolve_family(family)
    # The kernel takes the seed as uint32 and the ids as int32: the declarations' ranges.
    dtype_name = resolve_dtype(dtype)
    validate(n_paths, steps, dt, chunk_size, unroll, dtype_name)
    seed = check_run_value("seed", "seed", seed)
    hold = hold_seconds(hold)
    devices = check_devices(devices)
    if devices is None:
        use_host_devices()
    settings = Settings() if settings is None else settings
    groups = group_settings(settings, dtype_name)
    plan = make_plan(int(n_paths), _total_settings(groups), int(chunk_size), counts)
    scols = _settings_frame(settings)
    todo = range(plan.n_chunks) if chunks is None else chunks
    compile_chunks(fam, plan, list(todo), groups, steps=steps, dt=dt, dtype_name=dtype_name, unroll=unroll,
                   devices=devices)
    for c in todo:
        cols = chunk_columns(fam, plan, c, groups, seed=seed, steps=steps, dt=dt, dtype_name=dtype_name,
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
    counts: Sequence[int] | None = None,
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
        counts: trajectories per setting, each in ``1..n_paths`` (a sweep group's
            ``trajectories``): setting ``s`` runs trajectories ``0..counts[s]-1``, the same
            ids (and rows) as in a run where it has all ``n_paths`` (default: all).

    Returns:
        A DataFrame with one row per (trajectory, setting) of the plan: ``row``, ``trajectory``,
        ``family``, ``seed``, ``setting``, every setting as a column and every metric as a
        column (names in :mod:`jaxik.batch._table`).
    """
    parts = []
    done = 0
    for _, df in iter_batch(family, n_paths, settings, seed=seed, steps=steps, dt=dt, dtype=dtype,
                            chunk_size=chunk_size, devices=devices, unroll=unroll, hold=hold, counts=counts):
        if not parts:  # inputs are valid once the first chunk is back
            n_set = _total_settings(group_settings(Settings() if settings is None else settings))
            total = make_plan(int(n_paths), n_set, int(chunk_size), counts).n_rows
        parts.append(df)
        done += len(df)
        if progress is not None:
            progress(done, total)
    return pd.concat(parts, ignore_index=True)


