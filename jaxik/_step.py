"""The one step shared by :func:`jaxik.simulate` and the batch engine.

Per pose and per setting: the generator (three IK solutions, indicators, relay
decision), then the metric/drive update. Batching (``vmap``) and time (``scan``) are
applied by the callers, never here.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from . import _generator as generator
from . import _metrics as metrics
from ._generator import Pose
from ._params import Settings


class Carry(NamedTuple):
    gen: generator.GeneratorState
    metrics: metrics.MetricState


def init(dtype, q7_0=0.0) -> Carry:
    return Carry(gen=generator.init(q7_0, dtype), metrics=metrics.init(dtype))


def step(carry: Carry, pose: Pose, s, t, k, settings: Settings, dt):
    """Advance one time step: returns the new carry, the generator output and the step sample."""
    gen_state, out = generator.update(carry.gen, pose, settings.arm, settings.gen, dt)
    m_state, sample = metrics.update(
        carry.metrics, out, pose.r, pose.a, s, k, t, settings.gen.J_th,
        settings.arm, settings.drive, settings.metric, dt,
    )
    return Carry(gen=gen_state, metrics=m_state), out, sample


def finish(carry: Carry, s_end, t_end, dt, settings: Settings) -> metrics.Metrics:
    return metrics.finalize(carry.metrics, jnp.asarray(s_end), jnp.asarray(t_end), dt, settings.drive, settings.metric)
