"""The fixed base: q7 stays at q7_0 (the seed's section 2 baseline)."""

from __future__ import annotations

import jax.numpy as jnp

from jaxik.core._params import cast_floats
from jaxik.core._program import STOP_NONE, STOP_UNREACHABLE, GeneratorOutput, Pose, probe
from jaxik.core._registry import FLOAT_DTYPES, Method
from jaxik.methods._relay import GeneratorState, init


def _init(dtype, q7_0=0.0) -> GeneratorState:
    return init(q7_0, dtype)


def _update(state: GeneratorState, pose: Pose, settings, dt):
    """One probe at q7_0 (no J+ / J− probes); never moves, stops only where the pose is
    out of reach. J± are NaN: nothing probed them."""
    dtype = state.q7.dtype
    gen = cast_floats(settings.gen, dtype)
    q, ok, J, Jt = probe(pose, state.q7, settings.arm, gen)
    unreachable = ~state.stopped & ~ok
    stop_reason = jnp.where(unreachable, STOP_UNREACHABLE, STOP_NONE).astype(jnp.int32)
    stopped = state.stopped | unreachable
    nan = jnp.full((), jnp.nan, dtype)
    out = GeneratorOutput(
        q=q, q7=state.q7, reachable=ok, J=J, J_total=Jt, J_plus=nan, J_minus=nan,
        direction=jnp.zeros((), jnp.int32), emitted=~state.stopped & ok, stop_reason=stop_reason, stopped=stopped,
    )
    return GeneratorState(q7=state.q7, stopped=stopped), out


FIXED = Method("fixed", "The fixed base: q7 stays at q7_0 (the seed's section 2 baseline).",
               init=_init, update=_update, legacy_fusion=FLOAT_DTYPES)
