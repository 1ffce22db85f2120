"""The seed's scenario as code: :func:`paper_path` and :func:`paper_path_spec`.

docs/method.md, "What the seed reports": a smooth path in a vertical plane ``y = const``, made
of straight lines, arcs, a loop and an oval, traversed at 0.3 m/s, with ``a* = [0 1 0]``,
``b* = [0 0 1]`` except between points 9 and 10. The seed's figures (and so its exact
path) are not in the text; this is a path designed for the seed's arm
(``jaxik.ArmParams()``) so that the fixed base shows the seed's event types and the
generator (``jaxik.GeneratorParams()``) runs it cleanly. ``docs/paper_path.md`` lists its
corners, named points and the measured events, and compares them with the seed.

The design rests on three facts of formula (2) with ``a* = [0 1 0]`` (docs/method.md, "Inverse
kinematics"): ``sign(α) = sign(x* − q7)``; near ``x* − q7 = 0`` and the forearm-horizontal
depth (``φ = 0``) ``|q5| ≈ √(q1² + φ²)`` and ``|q4| = arccos(|sin q1| / |sin q5|)``, with the
sign of q4 set by ``sign(x* − q7)·sign(φ)``; so in the plane there is one third-singular
point ``P`` (``x = 0``, ``φ = 0``), and

- crossing ``x = 0`` away from ``P`` flips q4, q5, q6 (q4, q6 through ±π/2): points 3, 8, 4';
- a straight line through ``P`` itself is *smooth*: q4 keeps the value set by the line's
  direction and q5 passes 0 continuously (so a jump needs the path to turn at ``P``);
- a horizontal line through ``P`` has q4 → 0 there: point 4, no reversal.

Point 2 is therefore a V with its tip at ``P`` (legs 23° from the vertical, a 1 cm fillet):
on each leg q4 sits at ∓1.25 rad, set by the legs' direction, and at the tip q5 passes
near 0 while q4, q6 jump to the other sign — the seed's "−1.25 → +1.25".

With the generator the base keeps ``x* − q7`` of one sign for the whole run (it moves
whenever q4/q6 near ±π/2 or q5 near 0 would need it to change), so the path is laid
out where the base can follow at 0.3 m/s: the reach-boundary part (points 11–12) lies
deep on the side the base is pushed to (``W_z − L1`` = 0.65–0.9 m), where the arm reaches
the tool with the base close by.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxik.core._params import ArmParams
from jaxik.paths._geometry import Excursion, Path, planar_path, sample
from jaxik.core._trajectory import Trajectory

SPEED = 0.3  # m/s along the path (the seed's)
Y0 = 1.0  # the path's plane y = Y0 (m); W then lies at W_y = Y0 − L4 = 0.9 m
DT_DESIGN = 0.01  # the sampling step the path is tuned for (point 4 falls mid-sample)
LEG_ANGLE = math.radians(23.0)  # V legs from the vertical: q4 ≈ ∓1.25 on them
EXCURSION_AXIS = (1.0, 0.0, 0.0)  # pitch about x: a* and b* both turn (the seed's fig. 5)
EXCURSION_ANGLE = 0.4  # rad, peak of the turn between points 9 and 10


class PaperPoint(NamedTuple):
    """A named point of the seed's path: arc length ``s`` (m), time ``t = s / 0.3`` (s)."""

    name: str
    s: float
    t: float
    description: str


def _arm_geometry():
    arm = ArmParams()
    L1, L2, L3, L4 = (float(v) for v in (arm.L1, arm.L2, arm.L3, arm.L4))
    wy = Y0 - L4
    return dict(
        L1=L1,
        # Depth of P: forearm horizontal at x = 0, elbow L2 from the shoulder (q3 < 0 branch).
        z_p=L1 + math.sqrt(L2**2 - (wy - L3) ** 2),
        # In-plane radius about the shoulder (0, L1) inside which |q3| > π/2 (|W − shoulder|² < L2² + L3²).
        r_near=math.sqrt(L2**2 + L3**2 - wy**2),
        # ... and beyond which the pose is out of reach (|W − shoulder| > L2 + L3), for a* = [0 1 0].
        r_reach=math.sqrt((L2 + L3) ** 2 - wy**2),
    )


def _corners(g, shift=0.0):
    """Corner polygon ``(name, (x, z), fillet radius)`` of the path, z down (m).

    ``shift`` moves the start back along the first edge (it only delays everything after).
    """
    zp = g["z_p"]
    sb, cb = math.sin(LEG_ANGLE), math.cos(LEG_ANGLE)

    def leg(length, side):
        return (side * sb * length, zp + cb * length)

    c1 = np.array(leg(0.31, +1))
    first = c1 - np.array([0.32, 1.25])
    start = c1 - first * (1 + shift / np.linalg.norm(first))
    return [
        ("1", tuple(start), 0.0),
        ("c1", tuple(c1), 0.08),
        ("V", (0.0, zp), 0.01),  # the tip of the V at P: point 2
        ("c2", leg(0.22, -1), 0.08),
        ("c3", (-0.25, 1.38), 0.08),
        ("c4", (-0.25, 0.90), 0.08),
        ("c5", (0.42, 0.90), 0.06),  # edge c4-c5 crosses x = 0 at point 3
        ("c6", (0.42, zp), 0.06),
        ("c7", (-0.39, zp), 0.10),  # edge c6-c7 runs through P horizontally: point 4
        ("c8", (-0.39, 0.30), 0.10),  # edge c7-c8 enters |q3| > π/2 (point 5), holds the loop (6, 7)
        ("c9", (0.20, 0.30), 0.12),  # edge c8-c9 crosses x = 0 at point 8
        ("c10", (0.20, 1.00), 0.15),  # edge c9-c10 leaves |q3| > π/2: point 9
        ("c11", (-0.45, 1.00), 0.10),  # edge c10-c11 crosses x = 0 3 cm above P (4'), ends at 10
        ("c12", (-0.45, 0.72), 0.10),
        ("c13", (-0.74, 0.72), 0.12),
        ("c14", (-0.74, 1.30), 0.10),  # edge c13-c14 crosses the fixed base's reach: point 11
        ("o1", (-1.06, 1.30), 0.10),  # c14-o1-o2-o3-12: the oval, clockwise with z drawn down
        ("o2", (-1.06, 1.05), 0.10),
        ("o3", (-0.80, 1.05), 0.10),
        ("12", (-0.80, 1.20), 0.0),
    ]


LOOP_EDGE = "c7"  # the loop sits on the edge that starts at this corner
LOOP_Z = 0.42  # depth of point 6 (loop start and end) on that edge, m
LOOP_RADIUS = 0.17  # m; clockwise with z drawn down, wholly inside |q3| > π/2 and x < 0


def _fillet(corners):
    """Lines between the corners, joined by tangent arcs; the loop inserted on its edge.

    Returns the start, heading, segment lengths and curvatures, every straight piece as
    ``(corner, s0, p0, heading, length)`` and every arc as ``corner -> (s0, length)``,
    for locating the named points.
    """
    pts = [np.asarray(c[1], float) for c in corners]
    n = len(pts)
    u = [(pts[i + 1] - pts[i]) / np.linalg.norm(pts[i + 1] - pts[i]) for i in range(n - 1)]
    turn = [0.0] * n
    cut = [0.0] * n
    for i in range(1, n - 1):
        a, b = u[i - 1], u[i]
        turn[i] = math.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])
        cut[i] = corners[i][2] * math.tan(abs(turn[i]) / 2)
    lengths, curv, lines, arcs = [], [], [], {}
    s = 0.0

    def line(name, p0, h, length):
        nonlocal s
        lines.append((name, s, p0, h, length))
        lengths.append(length)
        curv.append(0.0)
        s += length

    for i in range(n - 1):
        h = math.atan2(u[i][1], u[i][0])
        p0 = pts[i] + cut[i] * u[i]
        straight = np.linalg.norm(pts[i + 1] - pts[i]) - cut[i] - cut[i + 1]
        assert straight >= 0, corners[i][0]
        if corners[i][0] == LOOP_EDGE:
            # A vertical edge going up (−z): point 6 at depth LOOP_Z.
            first = p0[1] - LOOP_Z
            line(corners[i][0], p0, h, first)
            arcs["loop"] = (s, 2 * math.pi * LOOP_RADIUS)
            lengths.append(2 * math.pi * LOOP_RADIUS)
            curv.append(1 / LOOP_RADIUS)
            s += lengths[-1]
            line(corners[i][0] + "b", p0 + first * u[i], h, straight - first)
        else:
            line(corners[i][0], p0, h, straight)
        if i + 1 < n - 1:
            r = corners[i + 1][2]
            arcs[corners[i + 1][0]] = (s, r * abs(turn[i + 1]))
            lengths.append(r * abs(turn[i + 1]))
            curv.append(math.copysign(1 / r, turn[i + 1]))
            s += lengths[-1]
    h0 = math.atan2(u[0][1], u[0][0])
    return pts[0], h0, np.array(lengths), np.array(curv), lines, arcs


def _at(lines, name, x=None, z=None):
    """Arc length where the straight piece ``name`` reaches ``x`` (or ``z``)."""
    _, s0, p0, h, length = next(piece for piece in lines if piece[0] == name)
    d = (x - p0[0]) / math.cos(h) if x is not None else (z - p0[1]) / math.sin(h)
    assert -1e-12 <= d <= length + 1e-12, (name, d, length)
    return s0 + d


@functools.lru_cache(maxsize=None)
def _design():
    g = _arm_geometry()
    step = SPEED * DT_DESIGN

    def build(shift):
        start, h0, lengths, curv, lines, arcs = _fillet(_corners(g, shift))
        return start, h0, lengths, curv, lines, arcs, _at(lines, "c6", x=0.0)

    # Point 4 half-way between two samples at dt = 0.01 s: there q5 ≈ |q1| ≈ 1.7e-3 rad on
    # both sides and q4 = arccos(|sin q1|/|sin q5|) ≈ 0 stays resolved; a sample within
    # microns of P would leave q4 to rounding (q5 is an arccos of a number near 1).
    s4 = build(0.0)[-1]
    shift = (0.5 * step - s4) % step
    start, h0, lengths, curv, lines, arcs, s4 = build(shift)
    total = float(lengths.sum())
    corner = {c[0]: c[1] for c in _corners(g, shift)}
    s2 = arcs["V"][0] + 0.5 * arcs["V"][1]  # the tip arc is symmetric about x = 0
    s6 = arcs["loop"][0]
    x7, x9, x13 = corner["c7"][0], corner["c9"][0], corner["c13"][0]
    L1 = g["L1"]
    s5 = _at(lines, "c7", z=L1 + math.sqrt(g["r_near"] ** 2 - x7**2))
    s9 = _at(lines, "c9", z=L1 + math.sqrt(g["r_near"] ** 2 - x9**2))
    s10 = arcs["c11"][0]
    s11 = _at(lines, "c13", z=L1 + math.sqrt(g["r_reach"] ** 2 - x13**2))
    pts = [
        ("1", 0.0, "start, below and right of P"),
        ("2", s2, "tip of the V at P (1.6 cm below it): q5 through ~0, q4 -1.25 -> +1.25, q6 the opposite"),
        ("3", _at(lines, "c4", x=0.0), "crosses x = 0 at z = 0.90 m: q4, q6 reach +-pi/2 and flip with q5"),
        ("4", s4, "crosses P horizontally: third singular position with q4 = q6 = 0, no reversal"),
        ("5", s5, "enters |q3| > pi/2 (W within sqrt(L2^2 + L3^2) of the shoulder)"),
        ("6", s6, "loop starts"),
        ("7", s6 + math.pi * LOOP_RADIUS, "far side of the clockwise loop"),
        ("6'", s6 + 2 * math.pi * LOOP_RADIUS, "loop closes at point 6"),
        ("8", _at(lines, "c8", x=0.0), "crosses x = 0 at z = 0.30 m: q4, q6 flip through +-pi/2 with q5"),
        ("9", s9, "leaves |q3| > pi/2; orientation excursion starts"),
        ("4'", _at(lines, "c10", x=0.0), "back near point 4 (3 cm above P): q4, q6 flip through +-pi/2 with q5"),
        ("10", s10, "orientation excursion ends; curve towards the reach boundary"),
        ("11", s11, "fixed base: |W - shoulder| = L2 + L3 (q3 = 0), the rest is out of reach"),
        ("12", total, "end of the path, after the clockwise oval"),
    ]
    events = tuple(PaperPoint(n, float(s), float(s) / SPEED, d) for n, s, d in pts)
    return dict(start=start, heading=h0, length=lengths, curvature=curv, s9=s9, s10=s10,
                total=total, events=events)


PAPER_EVENTS: tuple[PaperPoint, ...] = _design()["events"]
"""Named points 1..12 of :func:`paper_path` (4' and 6' are the returns to 4 and 6), in path order."""


def _float_dtype(dtype):
    # Follow the JAX default float (float32, float64 under jax_enable_x64) unless told.
    return jnp.asarray(0.0).dtype if dtype is None else jnp.dtype(dtype)


def paper_path_spec(dtype=None) -> Path:
    """The seed's scenario as a compact :class:`jaxik.Path` (lines and arcs in ``y = 1 m``).

    The geometry is a :func:`jaxik.planar_path`; the orientation is ``a* = [0 1 0]``,
    ``b* = [0 0 1]`` with an :class:`jaxik.Excursion` (a pitch of up to 0.4 rad about x
    and back) between points 9 and 10. ``dtype`` defaults to JAX's default float.
    """
    dt = _float_dtype(dtype)
    d = _design()
    geometry = planar_path(
        jnp.asarray(Y0, dt), jnp.asarray(d["start"], dt), jnp.asarray(d["heading"], dt),
        jnp.asarray(d["length"], dt), jnp.asarray(d["curvature"], dt),
    )
    orientation = Excursion(
        a0=jnp.asarray([0.0, 1.0, 0.0], dt), b0=jnp.asarray([0.0, 0.0, 1.0], dt),
        axis=jnp.asarray(EXCURSION_AXIS, dt), angle=jnp.asarray(EXCURSION_ANGLE, dt),
        s_start=jnp.asarray(d["s9"], dt), s_end=jnp.asarray(d["s10"], dt),
    )
    return Path(geometry=geometry, orientation=orientation)


def paper_path(dt: float = DT_DESIGN, dtype=None, speed: float = SPEED) -> Trajectory:
    """The seed's scenario sampled at ``dt`` at tool ``speed`` (m/s), from ``t = 0`` to the
    end of the path, in ``dtype`` (default: JAX's default float).

    The events listed in ``docs/paper_path.md`` are measured at ``dt = 0.01`` s and
    0.3 m/s (the path is tuned for them; see :data:`PAPER_EVENTS` for the named points).
    """
    v, step = _positive("speed", speed), _positive("dt", dt)
    return sample(paper_path_spec(dtype), paper_steps(step, v), step, v)


def _positive(name: str, value) -> float:
    """``value`` as a finite float > 0, else ``ValueError`` naming :func:`paper_path`'s argument."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"paper_path: {name} must be a finite number > 0, got {value!r}")
    return x


def paper_steps(dt: float, speed: float) -> int:
    """How many samples :func:`paper_path` takes at ``dt`` and ``speed``: ``t = 0`` to the
    path's end."""
    return int(math.ceil(_design()["total"] / (float(speed) * float(dt)) - 1e-9)) + 1
