"""Randomized families of program paths, generated in JAX from a PRNG key.

Path ``i`` of a batch depends only on ``(seed, i)`` through
``jax.random.fold_in(jax.random.key(seed), i)``, so any single path can be regenerated
alone (:func:`sample_paths`) and re-simulated with full history.

Families are frozen (hashable) dataclasses of plain numbers: they are static
configuration of the compiled kernel, while their samples are pytrees (:class:`Path`).
The ``file`` family (:class:`File`) also holds the files it read; what its rows share, the
resampled table, is an argument of the kernel (:func:`jaxik.paths.family_table`), not a
constant compiled into it.
"""

from __future__ import annotations

import functools
import glob
import hashlib
from dataclasses import dataclass, field, fields

import jax
import jax.numpy as jnp
import numpy as np

from jaxik.core._kinematics import ik
from jaxik.core._params import ArmParams
from jaxik.paths._geometry import Excursion, Path, constant_orientation, planar_path, spline_path
from jaxik.core._schema import above, check_value, closed, param, specs
from jaxik.paths._paper import paper_path_spec
from jaxik.paths._geometry import _catmull_rom
from jaxik.paths._pathfile import load_path_file
from jaxik.paths._table import FilePath

Range = tuple[float, float]


def _check(obj, label: str) -> None:
    """Strict checks of a family's declared fields: ``segments = 2.7`` or ``true`` and
    ``length = ["2", "3"]`` are refused with the key and the value, never coerced."""
    for spec in specs(type(obj)):
        if spec.kind not in ("interval", "point", "int", "float"):
            continue
        check_value(f"{label}.{spec.key}", spec, getattr(obj, spec.key))


def _scale(u, rng: Range):
    return rng[0] + (rng[1] - rng[0]) * u


# Each family draws all its numbers with one call of the PRNG on one key: a threefry
# instance per draw would multiply the compile time of the kernel several times.
def _draw(key, shape, dtype):
    # Always float32 draws, cast after: path i is the same path in float32 and float64.
    return jax.random.uniform(key, shape, jnp.float32).astype(dtype)


# Paths start clean: the first pose is reachable with the base at q7 = 0 and inside every
# joint limit of the seed's arm by START_MARGIN (rad), with the elbow bent by at least
# START_MARGIN (not at full stretch) and |q5| >= START_MARGIN (not at the third singular
# position, where q4 and q6 are a 0/0 ratio and a rounding flips them). A start that fails is redrawn from the next of
# START_TRIES candidates drawn in the same PRNG call (rejection sampling, deterministic
# per path); if all fail, the least bad candidate is kept. With the default boxes 58 %
# (seed_like) and 44 % (spline) of uniform candidates are clean (q3, q4, q6 near their
# limits fail the rest), so all 32 fail with probability below 1e-8.
START_MARGIN = 0.1
START_TRIES = 32


def _start_score(r, a, b):
    """How far a start pose is from clean: <= 1 is clean, +inf is out of reach."""
    arm = ArmParams()
    q, ok = ik(r, a, b, jnp.zeros((), r.dtype), arm)
    room = jnp.asarray(arm.q_max, r.dtype) - START_MARGIN
    # q3 <= -margin and |q5| >= margin, scaled so that 1 is the border as for the limits.
    bent = (q[2] + np.pi / 2) / (np.pi / 2 - START_MARGIN)
    off_singular = (np.pi / 2 - jnp.abs(q[4])) / (np.pi / 2 - START_MARGIN)
    score = jnp.maximum(jnp.max(jnp.abs(q) / room), jnp.maximum(bent, off_singular))
    return jnp.where(ok & jnp.isfinite(score), score, jnp.inf)


# Jitted so that an eager (un-jitted) vmap of a family's sample, as in sample_paths,
# compiles the 32 IK candidates once instead of dispatching them op by op.
@functools.partial(jax.jit, static_argnums=1)
def _pick_index(points, dtype):
    """The index of the first clean candidate start of ``points`` (shape ``(START_TRIES, 3)``,
    ``(x, y, z)``), else of the least bad; the orientation at ``s = 0`` is always ``a0, b0``
    (an excursion's turn is ``sin²`` of its progress, zero at its start, and starts at ``s >= 0``)."""
    ori = constant_orientation(dtype)
    score = jax.vmap(lambda r: _start_score(r, ori.a0, ori.b0))(points)
    clean = score <= 1
    return jnp.where(jnp.any(clean), jnp.argmax(clean), jnp.argmin(score))


def _pick_start(points, dtype):
    """The candidate start :func:`_pick_index` picks."""
    return points[_pick_index(points, dtype)]


@dataclass(frozen=True)
class Orientation:
    """Tool orientation along a path: constant ``a* = [0 1 0]``, ``b* = [0 0 1]``, or, with
    probability ``probability``, a smooth turn about a random axis by an angle drawn from
    ``angle`` (rad) and back, over a span drawn from ``span`` (fraction of the path)
    starting at a fraction drawn from ``start`` (the seed's points 9 to 10)."""

    probability: float = param(0.0, range=closed(0.0, 1.0), doc="probability of an orientation excursion")
    angle: Range = param((0.2, 0.8), kind="interval", unit="rad", doc="turn angle of the excursion")
    start: Range = param((0.2, 0.6), kind="interval", range=closed(0.0, 1.0),
                         doc="start of the excursion, fraction of the path")
    span: Range = param((0.1, 0.3), kind="interval", range=above(0.0), doc="span of the excursion, fraction of the path")

    def __post_init__(self):
        _check(self, "orientation")

    n_draws = 6

    def sample(self, u, total_length, dtype) -> Excursion:
        """The excursion for uniform draws ``u`` (shape ``(n_draws,)``)."""
        base = constant_orientation(dtype)
        zc = 2 * u[0] - 1  # uniform random axis on the sphere
        az = 2 * jnp.pi * u[1]
        rxy = jnp.sqrt(jnp.maximum(1 - zc * zc, 0))
        axis = jnp.stack([rxy * jnp.cos(az), rxy * jnp.sin(az), zc]).astype(dtype)
        on = u[2] < self.probability
        angle = jnp.where(on, _scale(u[3], self.angle), 0.0).astype(dtype)
        start = _scale(u[4], self.start) * total_length
        span = _scale(u[5], self.span) * total_length
        return Excursion(a0=base.a0, b0=base.b0, axis=axis, angle=angle, s_start=start, s_end=start + span)


@dataclass(frozen=True)
class SeedLike:
    """Straight lines joined smoothly by circular arcs in a vertical plane ``y = y0``.

    ``segments`` pieces alternate line, arc, line, ...; the total ``length`` is split
    at random between them. Each line has a heading (angle from +x towards +z, z down)
    drawn from ``heading``; the arc between two lines turns from one heading to the
    next, and with probability ``loop`` it turns a full extra circle (a loop, as in the
    seed's path). The start point ``(x0, z0)`` is drawn from its ranges. Lines run
    towards +x on average, so long paths leave the fixed base's reach along x (about
    1.5 m), which extending the reach is one purpose of the method.
    """

    segments: int = param(7, kind="int", range=closed(1), doc="pieces (line, arc, line, ...)")
    length: Range = param((2.0, 4.0), kind="interval", range=above(0.0), unit="m", doc="total length")
    y0: Range = param((1.0, 1.3), kind="interval", unit="m", doc="the path's plane y = y0")
    x0: Range = param((-0.6, 0.2), kind="interval", unit="m", doc="start point x")
    z0: Range = param((0.1, 0.6), kind="interval", unit="m", doc="start point z")
    heading: Range = param((-0.4, 0.4), kind="interval", unit="rad", doc="line headings from +x towards +z")
    loop: float = param(0.15, range=closed(0.0, 1.0), doc="probability that an arc turns a full extra circle")
    orientation: Orientation = field(default_factory=Orientation)
    name = "seed_like"

    def __post_init__(self):
        _check(self, "seed_like")

    def sample(self, key, dtype) -> Path:
        n = int(self.segments)
        n_lines = (n + 1) // 2
        n_u = 4 + 2 * n + n_lines + Orientation.n_draws
        u = _draw(key, (n_u + 3 * (START_TRIES - 1),), dtype)
        total = _scale(u[0], self.length)
        w = 0.5 + u[4:4 + n]
        lengths = total * w / jnp.sum(w)
        headings = _scale(u[4 + n:4 + n + n_lines], self.heading)
        loops = u[4 + n + n_lines:4 + 2 * n + n_lines] < self.loop
        j = jnp.arange(n)
        is_arc = (j % 2) == 1
        before = headings[jnp.clip(j // 2, 0, n_lines - 1)]
        after = headings[jnp.clip(j // 2 + 1, 0, n_lines - 1)]
        turn = (after - before) + jnp.where(loops, jnp.where(after >= before, 2.0, -2.0) * jnp.pi, 0.0)
        curv = jnp.where(is_arc, turn / lengths, 0.0)
        cand = jnp.concatenate([u[1:4][None], u[n_u:].reshape(START_TRIES - 1, 3)])
        x0, z0, y0 = _scale(cand[:, 0], self.x0), _scale(cand[:, 1], self.z0), _scale(cand[:, 2], self.y0)
        x0, y0, z0 = _pick_start(jnp.stack([x0, y0, z0], 1), dtype)
        geometry = planar_path(y0, jnp.stack([x0, z0]), headings[0], lengths, curv)
        return Path(geometry=geometry, orientation=self.orientation.sample(u[4 + 2 * n + n_lines:], total, dtype))


@dataclass(frozen=True)
class Spline:
    """A smooth 3D curve (Catmull–Rom) through ``waypoints`` random points in a box.

    The first waypoint's x is drawn from ``start_x`` (default near the base, so the
    path starts within the fixed base's reach); the others from ``x``.
    """

    waypoints: int = param(4, kind="int", range=closed(2), doc="random points the curve passes through")
    start_x: Range = param((-0.5, 0.3), kind="interval", unit="m", doc="x of the first waypoint")
    x: Range = param((-0.6, 2.6), kind="interval", unit="m", doc="x of the other waypoints")
    y: Range = param((0.9, 1.3), kind="interval", unit="m", doc="y of the waypoints")
    z: Range = param((0.1, 0.8), kind="interval", unit="m", doc="z of the waypoints")
    orientation: Orientation = field(default_factory=Orientation)
    name = "spline"

    def __post_init__(self):
        _check(self, "spline")

    def sample(self, key, dtype) -> Path:
        k = int(self.waypoints)
        n_u = 3 * k + Orientation.n_draws
        u = _draw(key, (n_u + 3 * (START_TRIES - 1),), dtype)
        lo0 = jnp.asarray([self.start_x[0], self.y[0], self.z[0]], dtype)
        hi0 = jnp.asarray([self.start_x[1], self.y[1], self.z[1]], dtype)
        cand = jnp.concatenate([u[0:3][None], u[n_u:].reshape(START_TRIES - 1, 3)])
        lo = jnp.asarray([self.x[0], self.y[0], self.z[0]], dtype)
        hi = jnp.asarray([self.x[1], self.y[1], self.z[1]], dtype)
        wp = lo + (hi - lo) * u[: 3 * k].reshape(k, 3)
        wp = wp.at[0].set(_pick_start(lo0 + (hi0 - lo0) * cand, dtype))
        geometry = spline_path(wp)
        return Path(geometry=geometry, orientation=self.orientation.sample(u[3 * k:], geometry.total_length, dtype))


@dataclass(frozen=True)
class Paper:
    """The seed's scenario (:func:`jaxik.paper_path_spec`): the same path for every id."""

    name = "paper"

    def sample(self, key, dtype) -> Path:
        del key
        return paper_path_spec(dtype)


@dataclass(frozen=True)
class Workspace:
    """Smooth 3D curves that stay inside the fixed base's reach: every point is reachable at q7 = 0.

    A Catmull–Rom curve through ``waypoints`` points drawn in the box ``center ± spread``
    (tool points, m), then shrunk about ``center`` until the wrist point ``W = r − L4·a``
    of every dense sample of the curve lies within ``reach − L4·angle_max`` of the
    shoulder ``(0, 0, L1)`` (``angle_max``: the orientation excursion's largest angle,
    which moves W by at most ``L4·angle``). A Catmull–Rom curve is affine in its
    waypoints, so shrinking them by λ shrinks the curve by λ about the centre: the bound
    holds by construction, for the seed's arm (the defaults ``L1``, ``L4``, ``reach`` =
    L2 + L3 less a 1 cm margin). The default box lies in front of the shoulder and
    straddles ``x = 0``, so most paths cross the plane where, at q7 = 0, ``x* − q7``
    changes sign (the third singular position: q4, q5, q6 flip), many leave
    ``|q3| < π/2`` (W nearer the shoulder than 0.99 m), and half carry an orientation
    excursion. The first waypoint is drawn by the clean-start rule (``START_MARGIN``, judged
    after the shrinking). Measured on 128 draws before that rule (seed 5, 6 s): the fixed base
    completes all of them (never unreachable) and is clean on 14 %, the relay on 63 %.
    """

    waypoints: int = param(5, kind="int", range=closed(2), doc="random points the curve passes through")
    center: tuple[float, float, float] = param((0.2, 1.1, 0.55), kind="point", unit="m",
                                               doc="centre of the waypoints' box and of the shrinking")
    spread: tuple[float, float, float] = param((0.45, 0.15, 0.25), kind="point", range=closed(0.0), unit="m",
                                               doc="half-widths of the waypoints' box")
    L1: float = param(0.4, range=closed(0.0), unit="m", doc="the arm's L1 the reach bound is built for")
    L4: float = param(0.1, range=closed(0.0), unit="m", doc="the arm's L4 the reach bound is built for")
    reach: float = param(1.39, range=above(0.0), unit="m",
                         doc="largest shoulder-to-wrist distance allowed (L2 + L3 less a margin)")
    orientation: Orientation = field(default_factory=lambda: Orientation(probability=0.5))
    name = "workspace"

    def __post_init__(self):
        _check(self, "workspace")
        if float(self.room) <= 0:
            raise ValueError(
                f"workspace.center {self.center!r} leaves no room inside reach {self.reach!r} "
                f"(room {self.room:.3f} m)")

    @property
    def room(self) -> float:
        """How far the curve may stray from ``center`` with every W within reach."""
        cw = np.asarray(self.center, float) - np.array([0.0, float(self.L4), float(self.L1)])
        return float(self.reach) - float(self.L4) * abs(float(self.orientation.angle[1])) - float(np.linalg.norm(cw))

    def _shrink(self, wp, c, dtype):
        """The factor λ <= 1 that brings the curve through ``wp`` within ``room`` of ``c``."""
        k = int(self.waypoints)
        uu = jnp.linspace(0, k - 1, 64 * (k - 1) + 1, dtype=dtype)
        pts = jax.vmap(lambda x: _catmull_rom(wp, x))(uu)
        dev = jnp.max(jnp.linalg.norm(pts - c, axis=-1))
        return jnp.minimum(1.0, self.room / jnp.maximum(dev, 1e-9)).astype(dtype)

    def sample(self, key, dtype) -> Path:
        # The clean-start rule (START_MARGIN) on the first waypoint: its START_TRIES candidates
        # are judged by the start they give after the shrinking (λ depends on the whole curve),
        # and the first clean one is kept. The first candidate is the draw the family made
        # before the rule (a longer draw keeps its prefix), so a path that started clean keeps
        # its curve (seed 99, first 2000: 916 of the 922 clean starts within 1e-5 m, float32).
        k = int(self.waypoints)
        n_u = 3 * k + Orientation.n_draws
        u = _draw(key, (n_u + 3 * (START_TRIES - 1),), dtype)
        c = jnp.asarray(self.center, dtype)
        spread = jnp.asarray(self.spread, dtype)
        wp = c + (2 * u[: 3 * k].reshape(k, 3) - 1) * spread
        cand = c + (2 * jnp.concatenate([u[0:3][None], u[n_u:].reshape(START_TRIES - 1, 3)]) - 1) * spread
        lams = jax.vmap(lambda w0: self._shrink(wp.at[0].set(w0), c, dtype))(cand)
        wp = wp.at[0].set(cand[_pick_index(c + lams[:, None] * (cand - c), dtype)])
        lam = self._shrink(wp, c, dtype)
        geometry = spline_path(c + lam * (wp - c))
        return Path(geometry=geometry, orientation=self.orientation.sample(u[3 * k:n_u], geometry.total_length, dtype))


def _file_names(path) -> tuple[str, ...]:
    """``path`` (a file, a glob, or a list of them) as the files it names, in order (a
    glob's matches sorted); a glob that matches nothing is refused."""
    entries = (path,) if isinstance(path, str) else tuple(path)
    if not entries or not all(isinstance(p, str) and p for p in entries):
        raise ValueError(f"file.path = {path!r}: must be a file name, a glob or a non-empty list of them")
    out = []
    for p in entries:
        if glob.has_magic(p):
            found = sorted(glob.glob(p))
            if not found:
                raise ValueError(f"file.path: {p!r} matches no file")
            out += found
        else:
            out.append(p)
    return tuple(out)


@dataclass(frozen=True, eq=False, repr=False)
class File:
    """Users' own paths, read from CSV or Parquet files (docs/paths.md), randomized around them.

    ``path`` names the files (a file, a glob or a list; in a sweep, relative to the sweep
    file); trajectory ``id`` follows file ``id % F``. Each trajectory draws from ``(seed, id)``
    an offset (m, added to every point: where the vehicle stops relative to the path), a
    time scale (the row's time is the file's times the scale: 2 runs the path at half the
    speed) and a yaw (rad, a turn of the whole path about the vertical z through its first
    point, applied before the offset). With every range at its default each trajectory is
    its file's path. The tool speed does not apply: a file carries its own timing.

    A family is identified (compared, hashed, printed and so fingerprinted) by its files'
    names and numbers (:attr:`digest`) and its ranges, not by where the files lie, so a run
    folder's copies are the same family as the files it was run from.
    """

    path: tuple = param((), kind="text", doc="the path file(s): a CSV or Parquet file, a glob or a list of them, "
                                             "relative to the sweep file (docs/paths.md)")
    offset_x: Range = param((0.0, 0.0), kind="interval", unit="m", doc="offset added to the path's x")
    offset_y: Range = param((0.0, 0.0), kind="interval", unit="m", doc="offset added to the path's y")
    offset_z: Range = param((0.0, 0.0), kind="interval", unit="m", doc="offset added to the path's z")
    time_scale: Range = param((1.0, 1.0), kind="interval", range=above(0.0),
                              doc="factor on the file's times (2: the same path at half the speed)")
    yaw: Range = param((0.0, 0.0), kind="interval", unit="rad",
                       doc="turn of the path about the vertical (z) through its first point")
    name = "file"

    def __post_init__(self):
        _check(self, "file")
        files = _file_names(self.path)
        loaded = tuple(load_path_file(f) for f in files)
        object.__setattr__(self, "path", files)
        object.__setattr__(self, "loaded", loaded)  # the checked files (jaxik.paths._pathfile.PathFile)
        # A hash of every file's numbers, in order: with the names and the ranges, the family's identity.
        object.__setattr__(self, "digest", hashlib.sha256("".join(pf.digest for pf in loaded).encode()).hexdigest()[:16])

    @property
    def names(self) -> tuple[str, ...]:
        """The files' names (without their folders)."""
        return tuple(pf.name for pf in self.loaded)

    def _key(self):
        return (self.names, self.digest, self.offset_x, self.offset_y, self.offset_z, self.time_scale, self.yaw)

    def __eq__(self, other):
        return isinstance(other, File) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    def __repr__(self):
        ranges = ", ".join(f"{k}={getattr(self, k)!r}" for k in ("offset_x", "offset_y", "offset_z", "time_scale",
                                                                  "yaw"))
        return f"File(files={list(self.names)!r}, digest={self.digest!r}, {ranges})"

    def sample(self, key, dtype, index=0) -> Path:
        """Trajectory ``index``'s copy of file ``index % F``: its perturbations drawn from ``key``."""
        u = _draw(key, (5,), dtype)
        offset = jnp.stack([_scale(u[0], self.offset_x), _scale(u[1], self.offset_y), _scale(u[2], self.offset_z)])
        geometry = FilePath(file=(jnp.asarray(index, jnp.uint32) % len(self.loaded)).astype(jnp.int32),
                            offset=offset.astype(dtype), scale=_scale(u[3], self.time_scale).astype(dtype),
                            yaw=_scale(u[4], self.yaw).astype(dtype))
        return Path(geometry=geometry, orientation=constant_orientation(dtype))


FAMILIES = {"seed_like": SeedLike, "spline": Spline, "paper": Paper, "workspace": Workspace, "file": File}


def family_from_name(name: str, **params):
    """Build a family by name with its parameters (``ValueError`` on unknown names/keys)."""
    if name not in FAMILIES:
        raise ValueError(f"unknown path family {name!r}; known: {', '.join(FAMILIES)}")
    cls = FAMILIES[name]
    known = {f.name for f in fields(cls)}
    unknown = set(params) - known
    if unknown:
        raise ValueError(f"unknown parameter(s) {sorted(unknown)} for family {name!r}; known: {sorted(known)}")
    if "orientation" in params and isinstance(params["orientation"], dict):
        params = dict(params, orientation=Orientation(**{k: tuple(v) if isinstance(v, list) else v for k, v in params["orientation"].items()}))
    params = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
    return cls(**params)


def resolve_family(family):
    """A family object from a name (:func:`family_from_name`) or a family object itself."""
    if isinstance(family, str):
        return family_from_name(family)
    if not isinstance(family, tuple(FAMILIES.values())):
        raise ValueError(f"family must be one of {list(FAMILIES)} or a family object, got {family!r}")
    return family


def path_keys(seed: int, ids):
    """The per-path PRNG keys: path ``i`` depends only on ``(seed, i)``."""
    root = jax.random.key(seed)
    return jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.asarray(ids, jnp.uint32))
