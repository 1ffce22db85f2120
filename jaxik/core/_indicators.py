"""The six indicators of trouble and their combination ``J`` (docs/method.md, "The six indicators").

Values are meant to lie in [0, 1] and tend to 1 near trouble. Per-sample functions.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from jaxik.core._params import ArmParams, cast_floats
from jaxik.core._schema import INDICATOR_NAMES

NAMES = INDICATOR_NAMES  # the one definition: jaxik.core._schema
MEANINGS = (
    "joint limit",
    "first singular position",
    "second singular position",
    "third singular position",
    "full stretch",
    "reach boundary",
)


def indicators(
    q: Float[Array, "6"], r: Float[Array, "3"], a: Float[Array, "3"], q7: Float[Array, ""], arm: ArmParams
) -> Float[Array, "6"]:
    """J1..J6 for the program ``q`` at the desired pose ``r``, ``a`` (``Oxyz``) and base ``q7``.

    - J1 = max_i |q_i|/q_i,max over i = 1..7 (q7 with its own limit q7,max);
    - J2 = (2 − √(a_x²+a_y²) − √(r_x²+r_y²)/(L2+L3+L4)) / 2, r in the base frame
      (the seed's parenthesis is misprinted; this reading stays in [0, 1]);
    - J3 = (π/2 + |q2| − |q3|)/π;  J4 = 1 − 2|q5|/π;  J5 = 1 − (|q3|+|q5|)/π;
      J6 = 1 − 2|q3|/π.
    """
    q = jnp.asarray(q)
    return jnp.stack(indicator_values(tuple(q[i] for i in range(6)), r, a, q7, arm)).astype(q.dtype)


def indicator_values(q, r, a, q7, arm: ArmParams):
    """:func:`indicators` from the six joints as separate scalars, as a tuple (J1, ..., J6)."""
    arm = cast_floats(arm, jnp.result_type(*q))
    pi = np.pi
    # Five elementwise maxima, not a max-reduction: under vmap the reduction is over a
    # size-6 minor axis, which XLA CPU hands to a library kernel (~3x slower here).
    j1 = jnp.abs(q7) / arm.q7_max
    for i in range(6):
        j1 = jnp.maximum(j1, jnp.abs(q[i]) / arm.q_max[..., i])
    rho_r = jnp.hypot(r[0] - q7, r[1])
    j2 = (2 - jnp.hypot(a[0], a[1]) - rho_r / (arm.L2 + arm.L3 + arm.L4)) / 2
    aq2, aq3, aq5 = jnp.abs(q[1]), jnp.abs(q[2]), jnp.abs(q[4])
    j3 = (pi / 2 + aq2 - aq3) / pi
    j4 = 1 - 2 * aq5 / pi
    j5 = 1 - (aq3 + aq5) / pi
    j6 = 1 - 2 * aq3 / pi
    return j1, j2, j3, j4, j5, j6


def combine(
    J: Float[Array, "6"], enabled: Bool[Array, "6"], reachable: Bool[Array, ""]
) -> Float[Array, ""]:
    """``J = max`` over the enabled indicators; an unreachable pose counts as ``+∞``."""
    j = jnp.max(jnp.where(enabled, J, -jnp.inf))
    return jnp.where(reachable, j, jnp.inf)


def combine_values(J, enabled: Bool[Array, "6"], reachable: Bool[Array, ""]) -> Float[Array, ""]:
    """:func:`combine` of the six indicators as separate scalars (the same number).

    Five elementwise maxima: under ``vmap`` XLA fuses them with the IK and the
    indicators into one kernel, where a stack and a max-reduction over it are a kernel
    of their own that recomputes the IK per indicator (benchmarks/README.md)."""
    ninf = jnp.asarray(-jnp.inf, J[0].dtype)
    j = jnp.where(enabled[..., 0], J[0], ninf)
    for i in range(1, 6):
        j = jnp.maximum(j, jnp.where(enabled[..., i], J[i], ninf))
    return jnp.where(reachable, j, jnp.inf)


def indicator_slopes(q, dq, r, q7, arm: ArmParams):
    """The derivatives ``∂J_i/∂q7`` of :func:`indicator_values` as ``((m1, ..., m6), d)``,
    ``∂J_i = m_i / d``, from the joints ``q`` and their derivatives ``dq = ((n1, ..., n6), d)``
    over the common denominator ``d`` (:func:`jaxik.core._kinematics.joint_slopes`).

    The derivative of ``|x|`` is taken as ``+1`` at ``x = 0`` (as ``jax.jvp``'s) and that of
    J1's maximum as its largest term's (where two terms tie, ``jax.jvp`` takes half of each:
    a set of measure zero)."""
    n, d = dq
    arm = cast_floats(arm, jnp.result_type(*q))
    pi = np.pi
    sq = [jnp.where(x >= 0, 1.0, -1.0).astype(x.dtype) for x in q]
    j1 = jnp.abs(q7) / arm.q7_max
    m1 = jnp.where(q7 >= 0, 1.0, -1.0).astype(j1.dtype) * d / arm.q7_max
    for i in range(6):
        qm = arm.q_max[..., i]
        term = jnp.abs(q[i]) / qm
        m1 = jnp.where(term > j1, sq[i] * n[i] / qm, m1)
        j1 = jnp.maximum(j1, term)
    # J2's ρ_r = hypot(x* − q7, y*): ∂ρ_r/∂q7 = −(x* − q7)/ρ_r.
    x = r[0] - q7
    m2 = x * d / (jnp.hypot(x, r[1]) * (2 * (arm.L2 + arm.L3 + arm.L4)))
    a2, a3, a5 = sq[1] * n[1], sq[2] * n[2], sq[4] * n[4]
    return (m1, m2, (a2 - a3) / pi, -2 * a5 / pi, -(a3 + a5) / pi, -2 * a3 / pi), d
