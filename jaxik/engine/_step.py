"""The one step shared by :func:`jaxik.simulate` and the batch engine.

Per pose and per setting: the method (a :class:`jaxik.methods.Method`, handed in by the
caller, never looked up here) resolves q7 and emits the program, then the metric/drive
update. Batching (``vmap``) and time (``scan``) are applied by the callers, never here.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxik.core._params import Settings
from jaxik.core._program import Ahead, GeneratorOutput, Pose
from jaxik.core._registry import Method
from jaxik.engine import _metrics as metrics


class Carry(NamedTuple):
    gen: Any  # the method's state
    metrics: metrics.MetricState


def init(dtype, q7_0, method: Method) -> Carry:
    """The carry at the start of a run of a per-sample ``method`` (``ValueError`` for a
    solver, which steps only from the state its ``replay_init`` builds)."""
    if method.init is None:
        raise ValueError(f"method {method.name!r} steps only from a given state (its replay_init): "
                         "simulate(traj, settings) builds it")
    return Carry(gen=method.init(dtype, q7_0), metrics=metrics.init(dtype))


def step(carry: Carry, pose: Pose, s, t, k, settings: Settings, dt, method: Method, program=None):
    """Advance one time step: returns the new carry, the method's output and the step sample.

    ``program(j)``: the program pose of step ``j`` (any step; the caller clips it to the
    path's sampled steps), needed by a look-ahead method only (``method.lookahead``)."""
    if method.shared_pose:
        pose = shared(pose, k)
    if method.lookahead is None:
        gen_state, out = method.update(carry.gen, pose, settings, dt)
    else:
        if program is None:
            raise ValueError(f"method {method.name!r} reads the program path ahead: its caller must give program(j)")
        gen_state, out = method.update(carry.gen, pose, settings, dt, ahead(program, k, method.lookahead(settings, dt)))
    return advance(carry, gen_state, out, pose, s, t, k, settings, dt)


def shared(pose: Pose, k) -> Pose:
    """``pose`` as computed arrays, for :attr:`jaxik.core._registry.Method.shared_pose`: the
    operand of a ``cond`` on the step index (always true, not folded), which XLA CPU
    computes once for all its readers (an ``optimization_barrier`` there changed neither
    the compiled kernels nor the cost: measured, benchmarks/README.md)."""
    return jax.lax.cond(jnp.asarray(k) >= 0, lambda p: p, lambda p: jax.tree.map(jnp.zeros_like, p), pose)


def ahead(program, k, reach) -> Ahead:
    """What a look-ahead step may read at step ``k``: the program up to ``k + reach`` only
    (an index past it reads step ``k + reach``), so the step is causal by construction."""
    reach = jnp.maximum(jnp.asarray(reach, jnp.int32), 0)
    k = jnp.asarray(k, jnp.int32)
    return Ahead(k=k, pose=lambda i: program(k + jnp.clip(jnp.asarray(i, jnp.int32), 0, reach)))


def advance(carry: Carry, gen_state, out: GeneratorOutput, pose: Pose, s, t, k, settings: Settings, dt):
    """The metric/drive half of :func:`step`, once the method has produced ``out``."""
    m_state, sample = metrics.update(
        carry.metrics, out, pose.r, pose.a, s, k, t, settings.gen.J_th,
        settings.arm, settings.drive, settings.metric, dt,
    )
    return Carry(gen=gen_state, metrics=m_state), out, sample


def finish(carry: Carry, s_end, t_end, dt, settings: Settings) -> metrics.Metrics:
    return metrics.finalize(carry.metrics, jnp.asarray(s_end), jnp.asarray(t_end), dt, settings.drive, settings.metric)


def extras(carry: Carry, method: Method) -> dict:
    """The method's extra metrics of one finished run (``{}`` for fixed and relay)."""
    return dict(method.finish(carry.gen)) if method.finish is not None else {}
