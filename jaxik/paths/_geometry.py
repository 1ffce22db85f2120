"""Program paths evaluated from compact parameters: ``pose = evaluate(path, s)``.

A path is a pytree of a few numbers per trajectory (segments, waypoints, an orientation
excursion), evaluated at arc length ``s`` inside the time loop, so a batch never holds
``(T, B, ·)`` arrays. Tool speed is constant along the path: ``s = v·t``, held at the
end of the path once it is reached.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from jaxik.core._compile import jit_with, path_options
from jaxik.core._program import Pose
from jaxik.core._run_keys import check_dt_in_dtype, check_run_value
from jaxik.core._trajectory import Trajectory
from jaxik.core._validate import concrete
from jaxik.paths._table import FilePath, PathTable, end_time as _file_end_time, file_at_end, file_pose


# ---------------------------------------------------------------- planar lines and arcs
@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class PlanarPath:
    """Straight lines and circular arcs joined smoothly in the vertical plane ``y = y0``.

    In-plane coordinates are ``(x, z)``; ``heading`` θ gives the direction
    ``(cos θ, sin θ)`` in ``(x, z)`` (``z`` down). Segment j has length ``length[j]`` and
    curvature ``curvature[j]`` (1/m, 0 for a line; positive turns from +x towards +z).
    ``s0``, ``p0``, ``h0`` are each segment's start arc length, point and heading,
    derived by :func:`planar_path`.
    """

    y0: Float[Array, ""]
    length: Float[Array, "K"]
    curvature: Float[Array, "K"]
    s0: Float[Array, "K"]
    p0: Float[Array, "K 2"]
    h0: Float[Array, "K"]

    @property
    def total_length(self):
        return self.s0[..., -1] + self.length[..., -1]


def _advance(p, h, ds, kappa):
    # Exact chord of a circular arc (a line when kappa = 0): no branch, no division.
    half = kappa * ds / 2
    chord = ds * jnp.sinc(half / jnp.pi)
    return p + chord * jnp.stack([jnp.cos(h + half), jnp.sin(h + half)], -1), h + 2 * half


def planar_path(y0, start, heading, length, curvature) -> PlanarPath:
    """Build a :class:`PlanarPath` from its start point ``(x, z)``, heading and segments."""
    length = jnp.asarray(length)
    dtype = length.dtype
    curvature = jnp.asarray(curvature, dtype)
    start = jnp.asarray(start, dtype)
    heading = jnp.asarray(heading, dtype)

    def seg(c, lk):
        p, h = c
        nxt = _advance(p, h, lk[0], lk[1])
        return nxt, (p, h)

    _, (p0, h0) = jax.lax.scan(seg, (start, heading), jnp.stack([length, curvature], -1))
    s0 = jnp.concatenate([jnp.zeros(1, dtype), jnp.cumsum(length)[:-1]])
    return PlanarPath(y0=jnp.asarray(y0, dtype), length=length, curvature=curvature, s0=s0, p0=p0, h0=h0)


def _planar_point(g: PlanarPath, s):
    j = jnp.clip(jnp.sum(s >= g.s0) - 1, 0, g.length.shape[-1] - 1)
    ds = jnp.clip(s - g.s0[j], 0, g.length[j])
    p, _ = _advance(g.p0[j], g.h0[j], ds, g.curvature[j])
    return jnp.stack([p[0], g.y0, p[1]])


# ---------------------------------------------------------------- 3D spline
@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class SplinePath:
    """A Catmull–Rom curve through waypoints, reparametrised by arc length.

    ``s_table[m]`` is the arc length at curve parameter ``u = m / (M-1) · (K-1)``; the
    inverse ``u(s)`` is interpolated linearly between these dense samples.
    """

    waypoints: Float[Array, "K 3"]
    s_table: Float[Array, "M"]

    @property
    def total_length(self):
        return self.s_table[..., -1]


def _catmull_rom(wp, u):
    k = wp.shape[0]
    i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, k - 2)
    tau = u - i
    p1, p2 = wp[i], wp[i + 1]
    p0 = jnp.where(i > 0, wp[jnp.maximum(i - 1, 0)], 2 * p1 - p2)
    p3 = jnp.where(i + 2 < k, wp[jnp.minimum(i + 2, k - 1)], 2 * p2 - p1)
    t2, t3 = tau * tau, tau * tau * tau
    return 0.5 * (
        2 * p1 + (p2 - p0) * tau + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t2 + (3 * p1 - p0 - 3 * p2 + p3) * t3
    )


def spline_path(waypoints, samples_per_segment: int = 64) -> SplinePath:
    """Build a :class:`SplinePath` through ``waypoints`` (K >= 2)."""
    wp = jnp.asarray(waypoints)
    k = wp.shape[0]
    u = jnp.linspace(0, k - 1, samples_per_segment * (k - 1) + 1, dtype=wp.dtype)
    pts = jax.vmap(lambda uu: _catmull_rom(wp, uu))(u)
    # The norm spelled out: a reduction over the size-3 axis rounds differently with the
    # batch size, and path i must be the same path alone or in any batch.
    d = jnp.diff(pts, axis=0)
    seg = jnp.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2)
    s_table = jnp.concatenate([jnp.zeros(1, wp.dtype), jnp.cumsum(seg)])
    return SplinePath(waypoints=wp, s_table=s_table)


def _spline_point(g: SplinePath, s):
    m = g.s_table.shape[-1]
    k = g.waypoints.shape[-2]
    s = jnp.clip(s, 0, g.s_table[-1])
    j = jnp.clip(jnp.searchsorted(g.s_table, s, side="right") - 1, 0, m - 2)
    lo, hi = g.s_table[j], g.s_table[j + 1]
    frac = jnp.where(hi > lo, (s - lo) / jnp.where(hi > lo, hi - lo, 1), 0)
    u = (j + frac) * (k - 1) / (m - 1)
    return _catmull_rom(g.waypoints, u)


# ---------------------------------------------------------------- orientation
@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Excursion:
    """A smooth turn of ``(a*, b*)`` about ``axis`` by up to ``angle`` and back.

    Between arc lengths ``s_start`` and ``s_end`` the turn angle is
    ``angle · sin²(π (s − s_start)/(s_end − s_start))``, zero elsewhere (the seed's
    change of orientation between its points 9 and 10). ``angle = 0`` keeps the
    orientation constant.
    """

    a0: Float[Array, "3"]
    b0: Float[Array, "3"]
    axis: Float[Array, "3"]
    angle: Float[Array, ""]
    s_start: Float[Array, ""]
    s_end: Float[Array, ""]


def constant_orientation(dtype=jnp.float32) -> Excursion:
    """``a* = [0 1 0]``, ``b* = [0 0 1]`` everywhere: the seed's orientation for most of its path."""
    z = jnp.zeros((), dtype)
    return Excursion(
        a0=jnp.asarray([0.0, 1.0, 0.0], dtype), b0=jnp.asarray([0.0, 0.0, 1.0], dtype),
        axis=jnp.asarray([1.0, 0.0, 0.0], dtype), angle=z, s_start=z, s_end=z + 1,
    )


def _rodrigues(v, n, th):
    c, s = jnp.cos(th), jnp.sin(th)
    return v * c + jnp.cross(n, v) * s + n * jnp.dot(n, v) * (1 - c)


def _orientation(e: Excursion, s):
    span = jnp.maximum(e.s_end - e.s_start, 1e-9)
    x = jnp.clip((s - e.s_start) / span, 0, 1)
    th = e.angle * jnp.sin(jnp.pi * x) ** 2
    n = e.axis / jnp.linalg.norm(e.axis)
    return _rodrigues(e.a0, n, th), _rodrigues(e.b0, n, th)


# ---------------------------------------------------------------- a path
@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Path:
    """A program path: a geometry (:class:`PlanarPath` or :class:`SplinePath`) and an orientation.

    A ``file`` family's row has a :class:`jaxik.paths._table.FilePath` geometry: it is
    evaluated on the family's shared :class:`PathTable` (:func:`pose_at`), which carries its
    a* and b* too; its ``orientation`` is then :func:`constant_orientation` and unused (it
    carries the dtype and the batch shape, as every path's does)."""

    geometry: PlanarPath | SplinePath | FilePath
    orientation: Excursion

    @property
    def total_length(self):
        return self.geometry.total_length


def evaluate(path: Path, s: Float[Array, ""]) -> Pose:
    """The desired pose at arc length ``s`` (clamped to ``[0, total_length]``)."""
    s = jnp.clip(s, 0, path.total_length)
    g = path.geometry
    r = _planar_point(g, s) if isinstance(g, PlanarPath) else _spline_point(g, s)
    a, b = _orientation(path.orientation, s)
    return Pose(r=r, a=a, b=b)


def arc_length_at(path: Path, t, speed):
    """``s(t) = min(v·t, total length)``: constant tool speed, holding at the end."""
    return jnp.minimum(speed * t, path.total_length)


def pose_at(path: Path, k, t, speed, table: PathTable | None = None) -> tuple[Float[Array, ""], Pose]:
    """The arc length and the desired pose of one path at step ``k`` (time ``t = k·dt``):
    ``s = min(v·t, L)`` and :func:`evaluate` for a generated path; a file row reads the
    family's shared ``table`` at its own time (:func:`jaxik.paths._table.file_pose`; the
    tool speed does not apply: a file carries its own timing)."""
    if isinstance(path.geometry, FilePath):
        if table is None:
            raise ValueError("a file family's path is evaluated on its table: pass the family's PathTable")
        return file_pose(path.geometry, table, k)
    s = arc_length_at(path, t, speed)
    return s, evaluate(path, s)


def at_end(path: Path, k, t, speed, table: PathTable | None = None) -> Bool[Array, ""]:
    """Whether :func:`pose_at` (same arguments) is at the path's end at step ``k``: the same
    pose at ``k`` and at every later step (``v·t >= L``, the clamp of :func:`arc_length_at`;
    a file row past its last sample, :func:`jaxik.paths._table.file_at_end`). Computed with
    the expressions of :func:`pose_at`, so it agrees with it to the last bit."""
    if isinstance(path.geometry, FilePath):
        if table is None:
            raise ValueError("a file family's path is evaluated on its table: pass the family's PathTable")
        return file_at_end(path.geometry, table, k)
    return speed * t >= path.total_length


def end_time(path: Path, speed, table: PathTable | None = None):
    """When the tool reaches the end of one path: ``L/v``, or a file row's own duration
    (the file's, times the row's time scale)."""
    if isinstance(path.geometry, FilePath):
        if table is None:
            raise ValueError("a file family's path is evaluated on its table: pass the family's PathTable")
        return _file_end_time(path.geometry, table)
    return path.total_length / jnp.asarray(speed, path.orientation.a0.dtype)


def _sample(path: Path, steps: int, dt, speed, batch_ndim: int, table=None):
    dtype = path.orientation.a0.dtype
    t = jnp.arange(steps, dtype=dtype) * dt

    def one(p, v):
        if isinstance(p.geometry, FilePath):
            s, pose = jax.vmap(lambda k: file_pose(p.geometry, table, k))(jnp.arange(steps, dtype=jnp.int32))
            return t, pose.r, pose.a, pose.b, s
        s = arc_length_at(p, t, v)
        pose = jax.vmap(lambda ss: evaluate(p, ss))(s)
        return t, pose.r, pose.a, pose.b, s

    fn = one
    for _ in range(batch_ndim):
        fn = jax.vmap(fn)
    return fn(path, speed)


def sample(path: Path, steps: int, dt, speed, table: PathTable | None = None) -> "Trajectory":
    """Sample ``path`` at ``steps`` times ``k·dt`` at constant tool ``speed``, as a :class:`Trajectory`.

    The trajectory carries the exact arc length ``s``. ``path`` may be batched (a
    leading axis on every leaf, ``speed`` then a scalar or one per path); the trajectory
    then has the same leading axis. A ``file`` family's rows need its ``table`` (built for
    this ``dt``: :func:`jaxik.paths.family_table`) and ignore ``speed``.
    """
    dtype = jnp.asarray(path.orientation.a0).dtype
    d = concrete(dt)
    if d is not None and d.ndim == 0:  # a concrete step: as the trajectory will hold it
        check_dt_in_dtype("dt", check_run_value("dt", "dt", d.item()), jnp.dtype(dtype).name, int(steps))
    batch_shape = jnp.shape(path.orientation.angle)
    speed = jnp.broadcast_to(jnp.asarray(speed, dtype), batch_shape)
    if isinstance(path.geometry, FilePath) and table is None:
        raise ValueError("sample: a file family's paths are evaluated on its table: pass table= "
                         "(jaxik.paths.family_table)")
    # The draw's and the steps' compile options (jaxik/core/_compile.py): the same numbers.
    run = jit_with(_sample, path_options(jnp.dtype(dtype).name, jax.devices()[:1]), static_argnums=(1, 4))
    tt, r, a, b, s = run(path, int(steps), jnp.asarray(dt, dtype), speed, len(batch_shape), table)
    return Trajectory(t=tt, r=r, a=a, b=b, s=s)
