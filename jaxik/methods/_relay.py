"""The q7 generator: the seed's relay rule of fig. 7, as an ``init``/``update`` pair.

docs/method.md, "The q7 generator": at step k with base ``q7_k``,
1. solve the IK and compute ``J = J(q7_k)``, ``J+ = J(q7_k + Δq7)``, ``J− = J(q7_k − Δq7)``;
2. ``J ≤ J_th``: hover, ``q7_{k+1} = q7_k``;
3. else if ``min(J+, J−) < J``: move towards the smaller, ``q7_{k+1} = q7_k ± q̇7*·dt``;
4. else: dead end, the operation stops at step k.

Readings that the paper leaves open, decided here (docs/method.md, "Readings the paper leaves open"):
- the program emitted at step k is ``IK(pose_k, q7_k)``; if that pose is out of reach
  there is no program to emit, so the run stops at k with reason "unreachable" (with the
  generator on or off) and step k is not emitted. At a dead end step k is emitted;
- a tie ``J+ == J−`` moves towards +x;
- after a stop the generator holds: nothing more is emitted, q7 stays.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from jaxik.core._params import ArmParams, GeneratorParams, cast_floats
from jaxik.core._program import (STOP_DEAD_END, STOP_NONE, STOP_UNREACHABLE, GeneratorOutput, Pose, probe,
                                 probe_total)
from jaxik.core._registry import FLOAT_DTYPES, Method, Stages


class GeneratorState(NamedTuple):
    q7: Float[Array, ""]
    stopped: Bool[Array, ""]


def init(q7: Float[Array, ""] | float = 0.0, dtype=jnp.float32) -> GeneratorState:
    """The generator's state at the start of a run: base at ``q7``, not stopped."""
    return GeneratorState(q7=jnp.asarray(q7, dtype), stopped=jnp.asarray(False))


class Probe(NamedTuple):
    """The probe at the base's own position ``q7_k`` (what a step emits)."""

    q: Float[Array, "6"]
    reachable: Bool[Array, ""]
    J: Float[Array, "6"]
    J_total: Float[Array, ""]


def probe_here(state: GeneratorState, pose: Pose, arm: ArmParams, gen: GeneratorParams) -> Probe:
    """Stage 1 of :func:`update`: IK and indicators at ``q7_k``."""
    return Probe(*probe(pose, state.q7, arm, cast_floats(gen, state.q7.dtype)))


def needs_side_probes(state: GeneratorState, here: Probe, gen: GeneratorParams) -> Bool[Array, ""]:
    """Whether ``J±`` can change this step's decision: the relay is active, the pose
    reachable and ``J > J_th``. Where False, :func:`decide` gives the same result for any
    ``J±``, so a batch in which no row needs them may skip their two IK solutions."""
    gen = cast_floats(gen, state.q7.dtype)
    return gen.enabled & ~state.stopped & here.reachable & (here.J_total > gen.J_th)


def side_probes(state: GeneratorState, pose: Pose, arm: ArmParams, gen: GeneratorParams):
    """Stage 2 of :func:`update`: ``(J+, J−)``, the combined J at ``q7_k ± Δq7``."""
    gen = cast_floats(gen, state.q7.dtype)
    return (probe_total(pose, state.q7 + gen.dq7, arm, gen), probe_total(pose, state.q7 - gen.dq7, arm, gen))


def update(
    state: GeneratorState, pose: Pose, arm: ArmParams, gen: GeneratorParams, dt
) -> tuple[GeneratorState, GeneratorOutput]:
    """One step of the relay rule for one pose and one setting."""
    # Three separate probes, not a vmap over them: batched at the edge, a size-3 axis
    # would be innermost and stop XLA vectorizing the IK (benchmarks/README.md).
    here = probe_here(state, pose, arm, gen)
    Jp, Jm = side_probes(state, pose, arm, gen)
    return decide(state, here, Jp, Jm, gen, dt)


def decide(
    state: GeneratorState, here: Probe, Jp, Jm, gen: GeneratorParams, dt
) -> tuple[GeneratorState, GeneratorOutput]:
    """Stage 3 of :func:`update`: the relay rule from the three probes' results."""
    dtype = state.q7.dtype
    gen = cast_floats(gen, dtype)
    q7 = state.q7
    q, ok, J, Jt = here

    over = Jt > gen.J_th
    better = jnp.minimum(Jp, Jm) < Jt
    active = gen.enabled & ~state.stopped
    move = active & ok & over & better
    direction = jnp.where(move, jnp.where(Jp <= Jm, 1, -1), 0).astype(jnp.int32)
    dead_end = active & ok & over & ~better
    unreachable = ~state.stopped & ~ok
    stop_reason = jnp.where(
        unreachable, STOP_UNREACHABLE, jnp.where(dead_end, STOP_DEAD_END, STOP_NONE)
    ).astype(jnp.int32)
    stopped = state.stopped | (stop_reason != STOP_NONE)
    emitted = ~state.stopped & ok

    new_q7 = q7 + direction.astype(dtype) * gen.q7_dot * jnp.asarray(dt, dtype)
    out = GeneratorOutput(
        q=q, q7=q7, reachable=ok, J=J, J_total=Jt, J_plus=Jp, J_minus=Jm,
        direction=direction, emitted=emitted, stop_reason=stop_reason, stopped=stopped,
    )
    return GeneratorState(q7=new_q7, stopped=stopped), out


# ---------------------------------------------------------------- the registry entry
def _init(dtype, q7_0=0.0) -> GeneratorState:
    return init(q7_0, dtype)


def _update(state: GeneratorState, pose: Pose, settings, dt):
    return update(state, pose, settings.arm, settings.gen, dt)


# update() as its three stages, so the batch kernel can skip the J± probes in a tile where
# no row needs them (:class:`jaxik.core._registry.Stages`).
_STAGES = Stages(
    here=lambda state, pose, st: probe_here(state, pose, st.arm, st.gen),
    needs=lambda state, here, st: needs_side_probes(state, here, st.gen),
    side=lambda state, pose, st: side_probes(state, pose, st.arm, st.gen),
    decide=lambda state, here, jp, jm, st, dt: decide(state, here, jp, jm, st.gen, dt),
)

RELAY = Method("relay", "The seed's relay generator of fig. 7 (jaxik.methods._relay.update); reads Settings.gen.",
               init=_init, update=_update, stages=_STAGES, legacy_fusion=FLOAT_DTYPES)
