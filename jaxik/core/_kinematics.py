"""Forward kinematics and the seed's closed-form inverse kinematics (formula (2)).

Per-sample functions: one pose in, one configuration out. They compose with ``jit``,
``vmap`` and ``scan``; the dtype follows the pose (float32, or float64 under
``jax_enable_x64``). The reading of formula (2) is the table in docs/method.md,
"Inverse kinematics: formula (2), read".
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from jaxik.core import _fastmath as fm
from jaxik.core._params import ArmParams, cast_floats

PI = np.pi

# |sin q5| below this is the third singular position: q4 is 0/0 there (docs/method.md, "Inverse kinematics: formula (2), read").
SIN_Q5_EPS = 1e-12


def reach_tolerance(dtype) -> float:
    """Excess of ``|g3/hypot(g1, g2)|`` over 1 that is rounding, not a lack of reach.

    docs/method.md, "Inverse kinematics": "an excess of the order of rounding (~1e-12 in
    float64, ~1e-6 in float32) is clipped, not flagged".
    """
    return 1e-12 if jnp.dtype(dtype) == jnp.float64 else 2e-6


def sin_q5_eps(dtype) -> float:
    """|sin q5| below this is the third singular position (q4 = 0).

    docs/method.md's 1e-12 in float64; in float32 the rounding of |sin q5| is ~1e-7, so the
    threshold is 3e-5 (the pose error of taking q4 = 0 there is below 2·3e-5)."""
    return SIN_Q5_EPS if jnp.dtype(dtype) == jnp.float64 else 3e-5


def wrap(x):
    """Wrap angles to ``(-π, π]``."""
    return PI - jnp.remainder(PI - x, 2 * PI)


def _sign(x):
    # docs/method.md, "Inverse kinematics: formula (2), read": sign(0) = +1 so an exact zero never collapses a joint to 0.
    return jnp.where(x >= 0, 1.0, -1.0).astype(x.dtype)


def _sincos(x):
    # The polynomial of _fastmath in float32: XLA's CPU sin/cos are scalar library
    # calls, and with every FK component its own (B,) array the polynomial vectorizes
    # (with (B, 3) vectors it was duplicated into unvectorized kernels and cost more).
    return fm.sincos(x)


def _lin(c, u, s, v):
    """``c·u + s·v`` for 3-vectors held as tuples of scalars."""
    return tuple(c * ui + s * vi for ui, vi in zip(u, v))


def _turn(R, axis: int, angle):
    """``R · R_axis(angle)`` with ``R`` as its three columns, each a tuple of three
    scalars: a local rotation costs six multiply-adds per column pair, and under ``vmap``
    every component is its own ``(B,)`` array (a ``(B, 3)`` stack has a size-3 minor
    axis, which XLA does not vectorize)."""
    s, c = _sincos(angle)
    x, y, z = R
    if axis == 0:
        return (x, _lin(c, y, s, z), _lin(c, z, -s, y))
    if axis == 1:
        return (_lin(c, x, -s, z), y, _lin(s, x, c, z))
    return (_lin(c, x, s, y), _lin(c, y, -s, x), z)


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _chain(q, q7, arm: ArmParams):
    """Origins of the chain's frames and the final rotation's columns, in ``Oxyz``, every
    vector a tuple of three scalars."""
    dtype = jnp.result_type(q, q7)
    arm = cast_floats(arm, dtype)
    z = jnp.zeros((), dtype)
    base = (q7, z, z)
    shoulder = (q7, z, arm.L1)
    s1, c1 = _sincos(q[0])
    R = ((c1, s1, z), (-s1, c1, z), (z, z, z + 1))  # Rz(q1)
    R = _turn(R, 0, q[1])
    elbow = _lin(1, shoulder, arm.L2, R[1])
    R = _turn(R, 0, q[2])
    wrist = _lin(1, elbow, arm.L3, R[1])
    R = _turn(_turn(R, 1, q[3]), 2, q[4])
    tool = _lin(1, wrist, arm.L4, R[1])
    R = _turn(R, 1, q[5])
    return (base, shoulder, elbow, wrist, tool), R


def fk(
    q: Float[Array, "6"], q7: Float[Array, ""], arm: ArmParams
) -> tuple[Float[Array, "3"], Float[Array, "3"], Float[Array, "3"]]:
    """Forward kinematics ``T = Tx(q7)·Tz(L1)·Rz(q1)·Rx(q2)·Ty(L2)·Rx(q3)·Ty(L3)·Ry(q4)·Rz(q5)·Ty(L4)·Ry(q6)``.

    Returns the tool working point ``r`` and the approach/binormal vectors ``a`` (final
    local y) and ``b`` (final local z), all in ``Oxyz``.
    """
    r, a, b = fk_parts(q, q7, arm)
    return jnp.stack(r), jnp.stack(a), jnp.stack(b)


def fk_parts(q, q7, arm: ArmParams):
    """:func:`fk` with ``r``, ``a``, ``b`` as tuples of three scalars (the same numbers).

    For callers that reduce the vectors at once (the metrics' contour and orientation
    errors): under ``vmap`` a ``(B, 3)`` stack is one XLA CPU kernel whose three
    components each recompute the whole chain (six times per step for ``r`` and ``a``);
    read component-wise, each error is one kernel that evaluates the chain once.
    """
    q = jnp.asarray(q)
    points, R = _chain(q, jnp.asarray(q7, q.dtype), arm)
    return points[4], R[1], R[2]


def joint_points(q: Float[Array, "6"], q7: Float[Array, ""], arm: ArmParams) -> Float[Array, "5 3"]:
    """Base ``O'``, shoulder, elbow, wrist point W and tool point r, in ``Oxyz``."""
    q = jnp.asarray(q)
    points, _ = _chain(q, jnp.asarray(q7, q.dtype), arm)
    return jnp.stack([jnp.stack(p) for p in points])


def ik(
    r: Float[Array, "3"],
    a: Float[Array, "3"],
    b: Float[Array, "3"],
    q7: Float[Array, ""],
    arm: ArmParams,
) -> tuple[Float[Array, "6"], Bool[Array, ""]]:
    """The seed's closed-form inverse kinematics, formula (2), as read in docs/method.md, "Inverse kinematics: formula (2), read".

    Args:
        r: desired tool point ``(x*, y*, z*)`` in ``Oxyz``.
        a, b: desired unit approach / binormal vectors ``a*``, ``b*``.
        q7: the vehicle's offset ``q7*`` along x.
        arm: the arm's parameters.

    Returns:
        ``q`` = (q1..q6), the program signals, and ``reachable``. Where the pose is out
        of reach (``|g3/hypot(g1, g2)| > 1`` beyond rounding) ``reachable`` is False and
        ``q`` is NaN: never a silently clipped wrong pose.
    """
    q, reachable = ik_joints(r, a, b, q7, arm)
    return jnp.where(reachable, jnp.stack(q), jnp.nan), reachable


def ik_joints(r, a, b, q7, arm: ArmParams):
    """:func:`ik` with the six joints as separate scalars ``(q1, ..., q6)``.

    For callers that use the joints one by one (the generator's probes): under ``vmap``
    each joint stays a ``(B,)`` array and no ``(B, 6)`` stack, whose size-6 minor axis
    XLA does not vectorize, is formed unless asked for.
    """
    r = jnp.asarray(r)
    dtype = jnp.result_type(r, a, b, q7, jnp.float32)
    r, a, b = (jnp.asarray(v, dtype) for v in (r, a, b))
    q7 = jnp.asarray(q7, dtype)
    arm = cast_floats(arm, dtype)
    ax, ay, az = a[0], a[1], a[2]

    # Base frame O'x'y'z' is Oxyz shifted by q7 along x; W = r - L4 a.
    wx = r[0] - q7 - arm.L4 * ax
    wy = r[1] - arm.L4 * ay
    wz = r[2] - arm.L4 * az

    # Every sine and cosine below is formed algebraically from the quantities whose
    # angles formula (2) takes, so the IK costs six atan2 and no sin/cos; each angle is
    # then atan2 of its own (sin, cos), which lands in (-π, π] with no wrapping and is
    # equal to the docs/method.md forms (wrap(arcsin(.) - atan2(.)), φ - q2, ±arccos(.)).
    # Each normalisation is one reciprocal and multiplies (a division is a fusion
    # boundary for XLA and ~10x a multiply): 1 ulp from dividing each term.
    rho = fm.hypot(wx, wy)
    on_axis = rho == 0  # first singular position: q1 = atan2(0, 0) = 0
    inv_rho = 1 / jnp.where(on_axis, 1, rho)
    s1 = jnp.where(on_axis, 0, -wx * inv_rho)
    c1 = jnp.where(on_axis, 1, wy * inv_rho)
    q1 = fm.atan2(-wx, wy)

    # f1 = (W_z - L1)/L3 (the seed's r_x is a misprint), f3 = hypot(W_x, W_y)/L3.
    inv_l3 = 1 / arm.L3
    f1 = (wz - arm.L1) * inv_l3
    f2 = -arm.L2 * inv_l3
    f3 = rho * inv_l3
    g1 = 2 * f1 * f2
    g2 = 2 * f2 * f3
    g3 = 1 - f1 * f1 - f2 * f2 - f3 * f3
    h = fm.hypot(g1, g2)
    inv_h = 1 / jnp.where(h > 0, h, 1)
    ratio = g3 * inv_h
    reachable = (h > 0) & (jnp.abs(ratio) <= 1 + reach_tolerance(dtype))
    ratio = jnp.clip(ratio, -1, 1)

    # q2 = arcsin(ratio) - ψ with ψ = atan2(g2, g1): its sine and cosine by subtraction.
    cos_psi, sin_psi = g1 * inv_h, g2 * inv_h
    root = jnp.sqrt((1 - ratio) * (1 + ratio))
    s2 = ratio * cos_psi - root * sin_psi
    c2 = root * cos_psi + ratio * sin_psi
    q2 = fm.atan2(s2, c2)
    # φ = q2 + q3 = atan2(f1 + f2 sin q2, f3 + f2 cos q2).
    sp_, cp_ = f1 + f2 * s2, f3 + f2 * c2
    n_phi = fm.hypot(sp_, cp_)
    inv_phi = 1 / jnp.where(n_phi > 0, n_phi, 1)
    sp, cp = sp_ * inv_phi, cp_ * inv_phi
    q3 = fm.atan2(sp * c2 - cp * s2, cp * c2 + sp * s2)

    # sign(α), α = wrap(atan2(-a_x, a_y) - q1): the sign of sin α · |a_xy|, which is
    # the numerator of q4's ratio. Equal to the sign of the wrapped α everywhere (α = π
    # wraps to +π); for a vertical a (α undefined) it gives sign(0) = +1.
    num4 = -ax * c1 - ay * s1
    s_alpha = _sign(num4)
    # a in the forearm frame Rz(q1)·Rx(φ) is (−cos q4 sin q5, cos q5, sin q4 sin q5):
    # num4 = cos q4 sin q5 (the seed's q4 numerator), uz = sin q4 sin q5 = k / cos φ and
    # c5 = cos q5 (the seed's q5 argument). |sin q5| = hypot(num4, uz) keeps full
    # precision near q5 ∈ {0, π}, where sqrt(1 − c5²) loses half the digits, and each
    # wrist angle is atan2 of its own (sin, cos): the values of sign(α) arccos(c5),
    # sign(α) sign(k cos φ) arccos(num4 / sin q5) and sign(β) arccos(b·c), well-conditioned.
    uz = cp * az - sp * (ay * c1 - ax * s1)
    c5 = -ax * s1 * cp + ay * c1 * cp + az * sp
    abs_sin5 = fm.hypot(num4, uz)
    q5 = s_alpha * fm.atan2(abs_sin5, c5)
    # Third singular position: q4 = 0, q6 takes the roll. The threshold sits far above
    # the rounding of abs_sin5 (~1e-16 / ~1e-7) so that no evaluation of this test can
    # disagree with another one of the same pose.
    singular = abs_sin5 < sin_q5_eps(dtype)
    inv = 1 / jnp.where(singular, 1, abs_sin5)
    c4 = jnp.where(singular, 1, s_alpha * num4 * inv)
    s4 = jnp.where(singular, 0, s_alpha * uz * inv)
    q4 = _sign(s4) * fm.atan2(jnp.abs(s4), c4)  # sign(0) = +1: +π, never −π

    c = (c1 * s4 + s1 * sp * c4, s1 * s4 - c1 * sp * c4, cp * c4)  # joint-5 axis e5
    beta = _dot(_cross(c, b), a)  # full triple product (docs/method.md, β): sin q6
    q6 = _sign(beta) * fm.atan2(jnp.abs(beta), _dot(b, c))  # sign(β) arccos(b·c)

    return (q1, q2, q3, q4, q5, q6), reachable


def joint_slopes(q, arm: ArmParams):
    """``∂q_i/∂q7`` of :func:`ik_joints`'s solution ``q`` (six scalars) as the pose stays put,
    as six numerators over one common denominator: ``((n1, ..., n6), d)``, ``∂q_i = n_i / d``.

    Moving the base by ``dq7`` along x moves the wrist point W by ``−dq7`` along x in the
    arm's frame and leaves the tool's orientation alone, so the derivatives follow from
    the arm's own geometry at ``q`` with no IK: the derivative of formula (2)'s solution
    (docs/method.md, "Inverse kinematics: formula (2), read") written by hand, which
    tests/test_gradient.py checks against ``jax.jvp`` of :func:`ik_joints`:

    - W's distance from the z axis ``ρ = L2 cos q2 + L3 cos φ`` (``φ = q2 + q3``) grows by
      ``sin q1`` and its azimuth by ``cos q1 / ρ``: ``∂q1 = cos q1 / ρ``;
    - W's height stays: the planar two-link solve gives ``∂q2 = cos φ sin q1 / (L2 sin q3)``
      and ``∂φ = −cos q2 sin q1 / (L3 sin q3)``, ``∂q3 = ∂φ − ∂q2``;
    - the wrist cancels the forearm's turn ``ω = ∂q1·z + ∂φ·x1``: in the forearm frame
      ``Rz(q1)·Rx(φ)`` the three wrist axes are ``y``, ``(sin q4, 0, cos q4)`` and ``a`` =
      ``(−cos q4 sin q5, cos q5, sin q4 sin q5)``, and with the wrist's turn
      ``w = −(∂φ, ∂q1 sin φ, ∂q1 cos φ)`` there ``∂q5 = sin q4 w_x + cos q4 w_z``,
      ``∂q6 = (sin q4 w_z − cos q4 w_x) / sin q5``, ``∂q4 = w_y − cos q5 ∂q6``.

    Not finite where the IK's own derivative is not (the first singular position ρ = 0,
    a stretched or folded elbow sin q3 = 0); at the third singular position (|sin q5|
    below :func:`sin_q5_eps`), where the IK holds q4 = 0, ``∂q4 = 0`` and q6 takes the roll.
    """
    dtype = jnp.result_type(*q)
    arm = cast_floats(arm, dtype)
    (s1, c1), (s2, c2), (s3, c3), (s4, c4), (s5, c5) = (_sincos(x) for x in q[:5])
    sp, cp = s2 * c3 + c2 * s3, c2 * c3 - s2 * s3
    singular = jnp.abs(s5) < sin_q5_eps(dtype)
    s5 = jnp.where(singular, 1, s5)
    # Every derivative over one common denominator L2·L3·ρ·sin q3·sin q5, divided by the
    # caller once at the very end: XLA CPU gives a division with several users a kernel of
    # its own, which evaluates its operands again.
    rho = arm.L2 * c2 + arm.L3 * cp
    u1 = c1 * arm.L2 * arm.L3 * s3  # ∂q1 · d / sin q5, and likewise u2, uphi
    u2 = cp * s1 * arm.L3 * rho
    uphi = -c2 * s1 * arm.L2 * rho
    ux, uy, uz = -uphi, -u1 * sp, -u1 * cp
    n6 = jnp.where(singular, uy * c5, s4 * uz - c4 * ux)
    n4 = jnp.where(singular, 0, uy * s5 - c5 * n6)
    n = (u1 * s5, u2 * s5, (uphi - u2) * s5, n4, (s4 * ux + c4 * uz) * s5, n6)
    return n, arm.L2 * arm.L3 * rho * s3 * s5
