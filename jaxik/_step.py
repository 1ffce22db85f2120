"""The one step shared by :func:`jaxik.simulate` and the batch engine.

Per pose and per setting: the setting's method (:mod:`jaxik._methods`, chosen
statically by ``Settings.method``) resolves q7 and emits the program, then the
metric/drive update. Batching (``vmap``) and time (``scan``) are applied by the
callers, never here.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from . import _methods
from . import _metrics as metrics
from ._generator import Pose
from ._params import Settings


class Carry(NamedTuple):
    gen: Any  # the method's state
    metrics: metrics.MetricState


def _step_method(name: str) -> _methods.Method:
    # A whole-path solver with a replay step (the oracle's plan follower) steps too, from
    # a state the caller builds (``Method.replay_init``): the same step and metrics score it.
    m = _methods.get(name)
    if m.update is None:
        raise ValueError(f"method {name!r} is a whole-path solver: it has no per-sample step "
                         "(run it through the batch engine)")
    return m


def init(dtype, q7_0=0.0, method: str = "relay") -> Carry:
    m = _step_method(method)
    if m.init is None:
        raise ValueError(f"method {method!r} steps only from a given state (its replay_init): "
                         "simulate(traj, settings) builds it")
    return Carry(gen=m.init(dtype, q7_0), metrics=metrics.init(dtype))


def step(carry: Carry, pose: Pose, s, t, k, settings: Settings, dt):
    """Advance one time step: returns the new carry, the method's output and the step sample."""
    gen_state, out = _step_method(settings.method).update(carry.gen, pose, settings, dt)
    m_state, sample = metrics.update(
        carry.metrics, out, pose.r, pose.a, s, k, t, settings.gen.J_th,
        settings.arm, settings.drive, settings.metric, dt,
    )
    return Carry(gen=gen_state, metrics=m_state), out, sample


def finish(carry: Carry, s_end, t_end, dt, settings: Settings) -> metrics.Metrics:
    return metrics.finalize(carry.metrics, jnp.asarray(s_end), jnp.asarray(t_end), dt, settings.drive, settings.metric)


def extras(carry: Carry, method: str) -> dict:
    """The method's extra metrics of one finished run (``{}`` for fixed and relay)."""
    m = _step_method(method)
    return dict(m.finish(carry.gen)) if m.finish is not None else {}
