"""The plan follower: a step that issues ``IK(pose_k, plan[k])`` for a given q7 plan.

Any method whose solver recovers a plan per trajectory replays it through this step
(the oracle's ``replay_init``, :mod:`jaxik.methods._oracle`; ``jaxik.batch._replay.plan_run``),
so the shared metrics score a plan exactly as they score a step method's run.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from jaxik.core._params import Settings, cast_floats
from jaxik.core._program import STOP_DEAD_END, STOP_NONE, STOP_UNREACHABLE, GeneratorOutput, Pose, probe


class PlanState(NamedTuple):
    """The plan follower's state: the index of the next step into ``plan``."""

    k: Int[Array, ""]
    plan: Float[Array, "T"]
    stopped: Bool[Array, ""]


def plan_init(plan, dtype=jnp.float32) -> PlanState:
    return PlanState(k=jnp.asarray(0, jnp.int32), plan=jnp.asarray(plan, dtype), stopped=jnp.asarray(False))


def plan_update(state: PlanState, pose: Pose, settings: Settings, dt, params=None) -> tuple[PlanState, GeneratorOutput]:
    """One step of "follow the given q7 plan": the program is ``IK(pose_k, plan[k])``.

    The same contract as the relay (:func:`jaxik.methods._relay.update`) so every metric
    scores it. A NaN in the plan (no clean continuation exists) stops the run as a dead
    end at that step, unemitted; an unreachable pose stops it as "unreachable". There
    are no probes: ``J_plus``/``J_minus`` are NaN.
    """
    dtype = state.plan.dtype
    gen = cast_floats(settings.gen, dtype)
    T = state.plan.shape[0]
    k = jnp.minimum(state.k, T - 1)
    q7 = state.plan[k]
    has_plan = ~jnp.isnan(q7)
    q7s = jnp.where(has_plan, q7, 0)
    q, ok, J, Jt = probe(pose, q7s, settings.arm, gen)
    nxt = state.plan[jnp.minimum(k + 1, T - 1)]
    direction = jnp.where((k + 1 < T) & ~jnp.isnan(nxt), jnp.sign(nxt - q7s), 0).astype(jnp.int32)
    dead = ~state.stopped & ~has_plan
    unreachable = ~state.stopped & has_plan & ~ok
    stop_reason = jnp.where(unreachable, STOP_UNREACHABLE, jnp.where(dead, STOP_DEAD_END, STOP_NONE)).astype(jnp.int32)
    stopped = state.stopped | (stop_reason != STOP_NONE)
    emitted = ~state.stopped & has_plan & ok
    nan = jnp.asarray(jnp.nan, dtype)
    out = GeneratorOutput(
        q=q, q7=q7s, reachable=ok, J=J, J_total=Jt, J_plus=nan, J_minus=nan,
        direction=jnp.where(stopped, 0, direction).astype(jnp.int32), emitted=emitted,
        stop_reason=stop_reason, stopped=stopped,
    )
    return PlanState(k=state.k + 1, plan=state.plan, stopped=stopped), out
