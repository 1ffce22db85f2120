"""The fixed base: q7 stays at q7_0 (the seed's section 2 baseline)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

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


def _as_relay(settings):
    """The setting as the relay with its generator off, whose rows are the fixed base's: the
    same probe at q7_0, never a move, a stop only out of reach. The batch engine runs the
    fixed base's float32 rows in the relay's kernel with it (a sweep with both compiles one
    kernel), and ``jaxik.simulate`` its float32 replays on the relay's program: there they
    equal the fixed step's bit for bit but for J±, which the relay probes and the fixed
    base leaves NaN; in float64 not in a few rows' last bit (tests/test_batch.py)."""
    off = np.zeros(np.shape(settings.gen.enabled), bool)
    return dataclasses.replace(settings, method="relay", gen=dataclasses.replace(settings.gen, enabled=off))


FIXED = Method("fixed", "The fixed base: q7 stays at q7_0 (the seed's section 2 baseline).",
               init=_init, update=_update, legacy_fusion=FLOAT_DTYPES,
               batch_as=("relay", _as_relay, ("float32",), ("J_plus", "J_minus")))
