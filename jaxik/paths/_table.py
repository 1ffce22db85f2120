"""The ``file`` family's paths: one shared table of poses, evaluated inside the time loop.

Two stages, kept apart:

1. **On the host, once per run** (:func:`build_table`): each file's path is resampled to
   the run's ``dt`` (linear r, nlerp a and b; :func:`jaxik.paths._pathfile.resample`) and
   the files are stacked into one :class:`PathTable` (padded with each file's last row),
   cut where no row of the run can reach (``(steps - 1) / time_scale_low`` table steps).
   The kernel puts it once on each device and hands the same array to every tile.
2. **Inside the time loop, per row and step** (:func:`file_pose`): a row is a
   :class:`FilePath` of four numbers drawn from ``(seed, id)`` (which file, its offset,
   its time scale, its yaw); at step ``k`` it reads the table at ``u = k / time_scale``
   table steps, between two rows linearly in r and by nlerp in a and b (b made orthogonal
   to a), then turns the pose by the yaw about the vertical through the file's first
   point and shifts it by the offset. No per-row copy of the table exists.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from jaxik.core._program import Pose
from jaxik.paths._pathfile import PathFile, arc_length, resample, rows_to_end


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class PathTable:
    """The ``file`` family's poses, shared by every row: F files × N samples ``j·dt``.

    ``r``, ``a``, ``b``: (F, N, 3); ``s``: (F, N), the polyline's arc length
    (:func:`jaxik.paths._pathfile.arc_length`); ``rows``: (F,) samples of each file (its
    rows past them repeat its last); ``duration``: (F,) each file's own duration (s)."""

    r: Float[Array, "F N 3"]
    a: Float[Array, "F N 3"]
    b: Float[Array, "F N 3"]
    s: Float[Array, "F N"]
    rows: Int[Array, "F"]
    duration: Float[Array, "F"]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FilePath:
    """One row's copy of a file's path: ``file`` (index into the :class:`PathTable`),
    ``offset`` (m, added to r), ``scale`` (the time scale: the row's time is the file's
    times ``scale``) and ``yaw`` (rad, about the vertical z through the file's first point)."""

    file: Int[Array, ""]
    offset: Float[Array, "3"]
    scale: Float[Array, ""]
    yaw: Float[Array, ""]


def build_table(files: tuple[PathFile, ...], dt: float, steps: int, scale_low: float, dtype) -> PathTable:
    """The host table of ``files`` for a run of ``steps`` steps of ``dt`` (see the module
    docstring, stage 1), as NumPy arrays of ``dtype`` (computed in float64, cast once)."""
    reach = int(np.floor((steps - 1) / scale_low)) + 2  # table steps a row with the lowest scale can reach
    n = [min(rows_to_end(pf.duration, dt), reach) for pf in files]
    width = max(max(n), 2)
    out = {k: [] for k in ("r", "a", "b", "s")}
    for pf, m in zip(files, n):
        r, a, b = resample(pf, dt, max(m, 2))
        pad = lambda x: np.concatenate([x, np.repeat(x[-1:], width - len(x), 0)])  # noqa: E731
        for k, v in (("r", r), ("a", a), ("b", b), ("s", arc_length(r))):
            out[k].append(pad(v))
    cast = lambda k: np.stack(out[k]).astype(dtype)  # noqa: E731
    return PathTable(r=cast("r"), a=cast("a"), b=cast("b"), s=cast("s"),
                     rows=np.asarray([max(m, 2) for m in n], np.int32),
                     duration=np.asarray([pf.duration for pf in files], np.float64).astype(dtype))


def end_time(g: FilePath, table: PathTable):
    """When a row's tool reaches its path's end: the file's duration times the row's scale."""
    return table.duration[g.file] * g.scale


def _position(g: FilePath, table: PathTable, k):
    """Row ``g``'s position ``u`` among its file's samples at step ``k``, before the clip,
    and the index of the last sample: what :func:`file_pose` and :func:`file_at_end` read."""
    dtype = table.r.dtype
    return jnp.asarray(k).astype(dtype) / g.scale, (table.rows[g.file] - 1).astype(dtype)


def file_at_end(g: FilePath, table: PathTable, k):
    """Whether :func:`file_pose` of row ``g`` at step ``k`` reads the file's last sample, as
    at every later step (its ``u`` clipped to ``n - 1``)."""
    u, last = _position(g, table, k)
    return u >= last


def _normalize(v):
    return v / jnp.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)


def _turn(v, c, s):
    """``v`` turned by the angle of cosine ``c``, sine ``s`` about z."""
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def file_pose(g: FilePath, table: PathTable, k) -> tuple[Float[Array, ""], Pose]:
    """The arc length and the desired pose of row ``g`` at step ``k`` (module docstring,
    stage 2). At a table sample (``u`` an integer: every step when ``scale = 1``) the
    table's own numbers are used, not an interpolation; a zero yaw and offset change
    nothing, so a row with the defaults is the file's path exactly."""
    dtype = table.r.dtype
    n = table.rows[g.file]
    u, last = _position(g, table, k)
    u = jnp.clip(u, 0, last)
    i = jnp.floor(u).astype(jnp.int32)
    i1 = jnp.minimum(i + 1, n - 1)
    f = u - i.astype(dtype)
    at = f == 0
    r0, r1 = table.r[g.file, i], table.r[g.file, i1]
    a0, a1 = table.a[g.file, i], table.a[g.file, i1]
    b0, b1 = table.b[g.file, i], table.b[g.file, i1]
    s0, s1 = table.s[g.file, i], table.s[g.file, i1]
    r = r0 + f * (r1 - r0)
    a = _normalize((1 - f) * a0 + f * a1)
    b = _normalize((1 - f) * b0 + f * b1)
    b = _normalize(b - (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) * a)
    r, a, b = jnp.where(at, r0, r), jnp.where(at, a0, a), jnp.where(at, b0, b)
    s = jnp.where(at, s0, s0 + f * (s1 - s0))
    c, sn = jnp.cos(g.yaw), jnp.sin(g.yaw)
    p0 = table.r[g.file, 0]
    turned = g.yaw != 0
    r = jnp.where(turned, p0 + _turn(r - p0, c, sn), r)
    a = jnp.where(turned, _turn(a, c, sn), a)
    b = jnp.where(turned, _turn(b, c, sn), b)
    return s, Pose(r=r + g.offset, a=a, b=b)
