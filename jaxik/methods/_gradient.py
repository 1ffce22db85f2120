"""The gradient resolver: a Liégeois-type null-space gradient law on the single redundant DOF q7.

Issue 9, section 2, the textbook local competitor of the seed's relay:

- **Law.** ``q̇7 = clip(−k · a(J) · ∂Φ/∂q7, ±q̇7*)``, ``q7_{k+1} = q7_k + q̇7·dt``.
- **Potential.** ``Φ = τ · log Σ_i exp(J_i / τ)`` over the enabled indicators: a soft
  maximum, ``max J ≤ Φ ≤ max J + τ·log 6``, smooth where the max switches indicator so
  the law does not chatter between two indicators as a gradient of the hard max would.
- **Activation.** Smooth and zero at or below the threshold: ``a(J) = S((J − J_th) / width)``
  with the smoothstep ``S(x) = 3x² − 2x³`` on [0, 1] (0 below, 1 above), ``J`` the
  generator's ``J_total`` (the hard max) and ``J_th`` the relay's threshold
  (``settings.gen.J_th``), so both methods rest on the same meaning of "near trouble".
  Why: a hard switch at ``J_th`` makes ``q̇7`` jump from 0 to up to ``q̇7*`` when J
  crosses the threshold (the relay's own on/off behaviour); the C¹ ramp keeps ``q̇7``
  continuous in J, and below ``J_th`` the base holds exactly still, as the seed wants
  ("the base moves only while some indicator exceeds J_th"); a sigmoid would creep
  everywhere. ``width = 0`` is the hard switch ``J > J_th``.
- **Derivative.** ``∂Φ/∂q7 = Σ_i w_i ∂J_i/∂q7`` (``w`` the soft max's weights), with the
  joints' derivatives written out by hand from the probe's own joints
  (:func:`jaxik.core._kinematics.joint_slopes`: the base's move shifts the wrist point by
  ``−dq7`` along x and leaves the orientation alone) and the indicators' from those
  (:func:`jaxik.core._indicators.indicator_slopes`): the derivative of the same
  closed-form IK and indicators (:func:`jaxik.core._program.probe`, the relay's own) that
  ``jax.jvp`` computes (tests/test_gradient.py checks both against it and against central
  differences), at a fraction of a tangent's cost; the probe is the emitted program.
- **Stops.** An unreachable pose stops the run ("unreachable") and is not emitted, as for
  the relay; there is no dead end (``stop_reason`` is never "dead end").

Outputs follow the relay's :class:`jaxik.GeneratorOutput` contract, so every metric applies.
There are no probes: ``J_plus`` carries ``Φ`` and ``J_minus`` carries ``∂Φ/∂q7`` at this
step (for recordings), and :class:`GradientState` holds ∂Φ/∂q7 as well.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from jaxik.core._indicators import indicator_slopes
from jaxik.core._kinematics import joint_slopes
from jaxik.core._params import ArmParams, GeneratorParams, Settings, cast_floats
from jaxik.core._program import STOP_NONE, STOP_UNREACHABLE, GeneratorOutput, Pose, probe
from jaxik.core._registry import Method
from jaxik.core._schema import Range, check, closed, param
from jaxik.core._trajectory import Trajectory
from jaxik.engine._simulate import simulate


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class GradientParams:
    """The gradient resolver's own parameters."""

    k: Float[Array, "*batch"] | float = param(3.0, range=closed(0.0), unit="m²/s",
                                              doc="gain k of q̇7 = −k·a(J)·∂Φ/∂q7 (clipped to ±q̇7*)")
    tau: Float[Array, "*batch"] | float = param(0.05, range=Range(0.0, 1.0, lo_open=True),
                                                doc="temperature τ of the soft max Φ of the enabled indicators")
    width: Float[Array, "*batch"] | float = param(0.05, range=closed(0.0, 1.0),
                                                  doc="width of the smoothstep activation above J_th (0: hard switch)")

    def __post_init__(self):
        check(self)


class GradientState(NamedTuple):
    q7: Float[Array, ""]
    stopped: Bool[Array, ""]
    # ∂Φ/∂q7 at the last step's q7. Not Φ (GeneratorOutput.J_plus has it): held in the
    # carry, Φ would be a second output of the soft max, whose six exponentials XLA CPU
    # then computes in kernels of their own (benchmarks/README.md, "The gradient resolver
    # against the relay").
    dphi: Float[Array, ""]


def init(dtype=jnp.float32, q7_0=0.0) -> GradientState:
    z = jnp.zeros((), dtype)
    return GradientState(q7=jnp.asarray(q7_0, dtype), stopped=jnp.asarray(False), dphi=z)


def potential(pose: Pose, q7, arm: ArmParams, gen: GeneratorParams, tau):
    """``Φ(q7)`` and, as auxiliary output, the probe ``(q, reachable, J1..J6, J)``."""
    q, ok, J, Jt = probe(pose, q7, arm, gen)
    z = jnp.where(gen.indicators, J / tau, -jnp.inf)
    return tau * jax.nn.logsumexp(z), (q, ok, J, Jt)


def potential_and_slope(pose: Pose, q7, arm: ArmParams, gen: GeneratorParams, tau):
    """``(Φ, ∂Φ/∂q7, probe)``: the probe of :func:`potential`, and Φ with its slope
    ``∂Φ/∂q7 = Σ_i w_i ∂J_i/∂q7`` (``w`` the soft max's weights over the enabled
    indicators) from the probe's joints and the joints' derivatives, written out by hand
    (:func:`jaxik.core._kinematics.joint_slopes`, :func:`jaxik.core._indicators.indicator_slopes`).

    Why not ``jax.jvp`` (the law is the same, tests/test_gradient.py checks the slope
    against it and against central differences): the jvp's tangent is a second IK's worth
    of XLA kernels beside the probe's, where the hand slope reads the probe's joints and
    costs one kernel of multiply-adds and five polynomial sines and cosines, and XLA CPU's
    legacy fusion emitters compile the jvp's float64 tangent wrong (benchmarks/README.md,
    "The gradient resolver against the relay": 1.33x the relay's step, against 2.3x).
    """
    q, ok, J, Jt = probe(pose, q7, arm, gen)
    # The slope reads the probe's joints and indicators as the arrays they are (behind a
    # barrier: else XLA folds each slice of the stacks back into the IK, solved again).
    qb, Jb = jax.lax.optimization_barrier((q, J))
    qs, Js = tuple(qb[i] for i in range(6)), tuple(Jb[i] for i in range(6))
    dJ = indicator_slopes(qs, joint_slopes(qs, arm), pose.r, q7, arm)
    phi, dphi = soft_max(Js, dJ, gen.indicators, tau)
    return phi, dphi, (q, ok, J, Jt)


def soft_max(J, dJ, enabled, tau):
    """``Φ = τ·log Σ exp(J_i/τ)`` over the enabled indicators and ``Σ w_i ∂J_i`` (``w`` its
    weights), from six scalars each (elementwise: no reduction over a size-6 axis);
    ``dJ = ((m1, ..., m6), d)``, ``∂J_i = m_i / d`` (:func:`jaxik.core._indicators.indicator_slopes`),
    so that the slope is one division with one user: one XLA CPU kernel."""
    m, d = dJ
    ninf = jnp.asarray(-jnp.inf, J[0].dtype)
    inv_tau = 1 / tau  # one division: J_i / τ has two users, and each would be a kernel
    z = [jnp.where(enabled[..., i], J[i] * inv_tau, ninf) for i in range(6)]
    top = z[0]
    for zi in z[1:]:
        top = jnp.maximum(top, zi)
    top = jnp.where(jnp.isfinite(top), top, 0)  # as jax.nn.logsumexp: none enabled gives -inf
    w = [jnp.exp(zi - top) for zi in z]
    num, den = w[0] * m[0], w[0]
    for i in range(1, 6):
        num, den = num + w[i] * m[i], den + w[i]
    return tau * (top + jnp.log(den)), num / (den * d)


def update(state: GradientState, pose: Pose, settings: Settings, dt, params: GradientParams):
    """One step of the gradient law for one pose, one setting and one ``GradientParams``."""
    dtype = state.q7.dtype
    gen = cast_floats(settings.gen, dtype)
    p = cast_floats(params, dtype)
    q7 = state.q7
    phi, dphi, (q, ok, J, Jt) = potential_and_slope(pose, q7, settings.arm, gen, p.tau)
    w = jnp.where(p.width > 0, p.width, 1)
    x = jnp.clip((Jt - gen.J_th) / w, 0, 1)
    act = jnp.where(p.width > 0, x * x * (3 - 2 * x), (Jt > gen.J_th).astype(dtype))
    active = gen.enabled & ~state.stopped & ok
    v = jnp.clip(-p.k * act * dphi, -gen.q7_dot, gen.q7_dot)
    v = jnp.where(active & jnp.isfinite(v), v, 0)
    unreachable = ~state.stopped & ~ok
    stop_reason = jnp.where(unreachable, STOP_UNREACHABLE, STOP_NONE).astype(jnp.int32)
    stopped = state.stopped | unreachable
    out = GeneratorOutput(
        q=q, q7=q7, reachable=ok, J=J, J_total=Jt, J_plus=phi, J_minus=dphi,
        direction=jnp.sign(v).astype(jnp.int32), emitted=~state.stopped & ok,
        stop_reason=stop_reason, stopped=stopped,
    )
    new = GradientState(q7=q7 + v * jnp.asarray(dt, dtype), stopped=stopped, dphi=dphi)
    return new, out


def _method_update(state: GradientState, pose: Pose, settings: Settings, dt):
    """The registry's step: the parameters are ``settings.params`` (a :class:`GradientParams`)."""
    return update(state, pose, settings, dt, settings.params)


def simulate_gradient(traj: Trajectory, settings: Settings | None = None, params: GradientParams | None = None):
    """Run the gradient resolver along one trajectory: ``(Metrics, Run)``.

    Kept for phase-1 callers: ``jaxik.simulate(traj, Settings(method="gradient", params=...))``
    is the same run (the registry's shared step and metrics); the :class:`jaxik.Run`'s
    ``J_plus`` is Φ and ``J_minus`` is ∂Φ/∂q7 at each step.
    """
    settings = Settings() if settings is None else settings
    params = GradientParams() if params is None else params
    run = simulate(traj, dataclasses.replace(settings, method="gradient", params=params))
    return run.metrics, run


GRADIENT = Method(
    "gradient",
    "A Liégeois-type gradient resolver: q̇7 = clip(−k·a(J)·∂Φ/∂q7, ±q̇7*), Φ a soft max of the "
    "enabled indicators (jaxik.methods._gradient); the run's Φ and ∂Φ/∂q7 are GeneratorOutput.J_plus / J_minus.",
    params=GradientParams, init=init, update=_method_update, shared_pose=True)

__all__ = ["GRADIENT", "GradientParams", "GradientState", "init", "potential", "potential_and_slope", "soft_max",
           "update", "simulate_gradient"]
