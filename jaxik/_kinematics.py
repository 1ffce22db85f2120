"""Forward kinematics and the seed's closed-form inverse kinematics (formula (2)).

Per-sample functions: one pose in, one configuration out. They compose with ``jit``,
``vmap`` and ``scan``; the dtype follows the pose (float32, or float64 under
``jax_enable_x64``). The reading of formula (2) is the table in MODEL.md,
"Inverse kinematics: formula (2) of the seed, read".
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from . import _fastmath as fm
from ._params import ArmParams, cast_floats

PI = np.pi

# |sin q5| below this is the third singular position: q4 is 0/0 there (MODEL.md).
SIN_Q5_EPS = 1e-12


def reach_tolerance(dtype) -> float:
    """Excess of ``|g3/hypot(g1, g2)|`` over 1 that is rounding, not a lack of reach.

    MODEL.md: "an excess of the order of rounding (~1e-12 in float64, ~1e-6 in float32)
    is clipped, not flagged".
    """
    return 1e-12 if jnp.dtype(dtype) == jnp.float64 else 2e-6


def wrap(x):
    """Wrap angles to ``(-π, π]``."""
    return PI - jnp.remainder(PI - x, 2 * PI)


def _sign(x):
    # MODEL.md: sign(0) = +1 so an exact zero never collapses a joint to 0.
    return jnp.where(x >= 0, 1.0, -1.0).astype(x.dtype)


def _rot(axis: int, angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    if axis == 0:
        rows = ((o, z, z), (z, c, -s), (z, s, c))
    elif axis == 1:
        rows = ((c, z, s), (z, o, z), (-s, z, c))
    else:
        rows = ((c, -s, z), (s, c, z), (z, z, o))
    return jnp.stack([jnp.stack(r) for r in rows])


def _chain(q, q7, arm: ArmParams):
    """Origins of the chain's frames and the final rotation, in ``Oxyz``."""
    dtype = jnp.result_type(q, q7)
    arm = cast_floats(arm, dtype)
    z = jnp.zeros((), dtype)
    base = jnp.stack([q7, z, z])
    shoulder = base + jnp.stack([z, z, arm.L1])
    R = _rot(2, q[0]) @ _rot(0, q[1])
    elbow = shoulder + R[:, 1] * arm.L2
    R = R @ _rot(0, q[2])
    wrist = elbow + R[:, 1] * arm.L3
    R = R @ _rot(1, q[3]) @ _rot(2, q[4])
    tool = wrist + R[:, 1] * arm.L4
    R = R @ _rot(1, q[5])
    return jnp.stack([base, shoulder, elbow, wrist, tool]), R


def fk(
    q: Float[Array, "6"], q7: Float[Array, ""], arm: ArmParams
) -> tuple[Float[Array, "3"], Float[Array, "3"], Float[Array, "3"]]:
    """Forward kinematics ``T = Tx(q7)·Tz(L1)·Rz(q1)·Rx(q2)·Ty(L2)·Rx(q3)·Ty(L3)·Ry(q4)·Rz(q5)·Ty(L4)·Ry(q6)``.

    Returns the tool working point ``r`` and the approach/binormal vectors ``a`` (final
    local y) and ``b`` (final local z), all in ``Oxyz``.
    """
    q = jnp.asarray(q)
    q7 = jnp.asarray(q7, q.dtype)
    points, R = _chain(q, q7, arm)
    return points[4], R[:, 1], R[:, 2]


def joint_points(q: Float[Array, "6"], q7: Float[Array, ""], arm: ArmParams) -> Float[Array, "5 3"]:
    """Base ``O'``, shoulder, elbow, wrist point W and tool point r, in ``Oxyz``."""
    q = jnp.asarray(q)
    return _chain(q, jnp.asarray(q7, q.dtype), arm)[0]


def ik(
    r: Float[Array, "3"],
    a: Float[Array, "3"],
    b: Float[Array, "3"],
    q7: Float[Array, ""],
    arm: ArmParams,
) -> tuple[Float[Array, "6"], Bool[Array, ""]]:
    """The seed's closed-form inverse kinematics, formula (2), as read in MODEL.md.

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

    q1 = fm.atan2(-wx, wy)
    # f1 = (W_z - L1)/L3 (the seed's r_x is a misprint), f3 = hypot(W_x, W_y)/L3.
    f1 = (wz - arm.L1) / arm.L3
    f2 = -arm.L2 / arm.L3
    f3 = jnp.hypot(wx, wy) / arm.L3
    g1 = 2 * f1 * f2
    g2 = 2 * f2 * f3
    g3 = 1 - f1 * f1 - f2 * f2 - f3 * f3
    h = jnp.hypot(g1, g2)
    ratio = g3 / jnp.where(h > 0, h, 1)
    reachable = (h > 0) & (jnp.abs(ratio) <= 1 + reach_tolerance(dtype))
    ratio = jnp.clip(ratio, -1, 1)

    q2 = wrap(fm.arcsin(ratio) - fm.atan2(g2, g1))
    s2, c2 = jnp.sin(q2), jnp.cos(q2)
    phi = fm.atan2(f1 + f2 * s2, f3 + f2 * c2)  # φ = q2 + q3
    q3 = wrap(phi - q2)
    sp, cp = jnp.sin(phi), jnp.cos(phi)
    s1, c1 = jnp.sin(q1), jnp.cos(q1)

    alpha = wrap(fm.atan2(-ax, ay) - q1)
    s_alpha = _sign(alpha)
    c5 = -ax * s1 * cp + ay * c1 * cp + az * sp
    q5 = s_alpha * fm.arccos(jnp.clip(c5, -1, 1))
    sin5 = jnp.sin(q5)
    k = az - sp * jnp.cos(q5)
    singular = jnp.abs(sin5) < SIN_Q5_EPS  # third singular position: q4 = 0, q6 takes the roll
    u = (-ax * c1 - ay * s1) / jnp.where(singular, 1, sin5)
    q4 = jnp.where(singular, 0, s_alpha * _sign(k * cp) * fm.arccos(jnp.clip(u, -1, 1)))

    s4, c4 = jnp.sin(q4), jnp.cos(q4)
    c = jnp.stack([c1 * s4 + s1 * sp * c4, s1 * s4 - c1 * sp * c4, cp * c4])  # joint-5 axis e5
    beta = jnp.dot(jnp.cross(c, b), a)  # full triple product (MODEL.md)
    q6 = _sign(beta) * fm.arccos(jnp.clip(jnp.dot(b, c), -1, 1))

    q = jnp.stack([q1, q2, q3, q4, q5, q6])
    return jnp.where(reachable, q, jnp.nan), reachable
