"""The one step shared by :func:`jaxik.simulate` and the batch engine.

Per pose and per setting: the setting's method (:mod:`jaxik._methods`, chosen
statically by ``Settings.method``) resolves q7 and emits the program, then the
metric/drive update. Batching (``vmap``) and time (``scan``) are applied by the
callers, never here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp

from . import _generator as G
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
    return advance(carry, gen_state, out, pose, s, t, k, settings, dt)


def advance(carry: Carry, gen_state, out: G.GeneratorOutput, pose: Pose, s, t, k, settings: Settings, dt):
    """The metric/drive half of :func:`step`, once the method has produced ``out``."""
    m_state, sample = metrics.update(
        carry.metrics, out, pose.r, pose.a, s, k, t, settings.gen.J_th,
        settings.arm, settings.drive, settings.metric, dt,
    )
    return Carry(gen=gen_state, metrics=m_state), out, sample


class Stages(NamedTuple):
    """A method's update split where a batch may skip work (the relay's J± probes).

    ``update(state, pose, settings, dt)`` equals ``decide(state, here, *side(state, pose,
    settings), settings, dt)``, and where ``needs(state, here, settings)`` is False the
    result of ``decide`` does not depend on what ``side`` returned (only the output's
    J± fields, which no metric reads). The batch engine therefore evaluates ``side``
    only when some row of its tile needs it (benchmarks/README.md, "skip_probes")."""

    here: Callable[..., Any]
    needs: Callable[..., Any]
    side: Callable[..., Any]
    decide: Callable[..., Any]


_RELAY_STAGES = Stages(
    here=lambda state, pose, st: G.probe_here(state, pose, st.arm, st.gen),
    needs=lambda state, here, st: G.needs_side_probes(state, here, st.gen),
    side=lambda state, pose, st: G.side_probes(state, pose, st.arm, st.gen),
    decide=lambda state, here, jp, jm, st, dt: G.decide(state, here, jp, jm, st.gen, dt),
)


def stages(method: _methods.Method) -> Stages | None:
    """The split update of ``method`` (the registry entry itself), or None: only the
    shipped relay has one (``generator.update`` is these stages composed)."""
    return _RELAY_STAGES if method is _methods.RELAY else None


def finish(carry: Carry, s_end, t_end, dt, settings: Settings) -> metrics.Metrics:
    return metrics.finalize(carry.metrics, jnp.asarray(s_end), jnp.asarray(t_end), dt, settings.drive, settings.metric)


def extras(carry: Carry, method: str) -> dict:
    """The method's extra metrics of one finished run (``{}`` for fixed and relay)."""
    m = _step_method(method)
    return dict(m.finish(carry.gen)) if m.finish is not None else {}
