"""What a method emits at one step: the program, its stop codes, and the probe every method shares.

The contract between a method (:mod:`jaxik.methods`) and the metrics (:mod:`jaxik.engine._metrics`):
a method's step returns a :class:`GeneratorOutput` for each pose, and the metrics read only
that. :func:`probe` is the IK and the indicators at one base position, the one definition
the relay, the gradient resolver and the oracle all evaluate (docs/method.md, "The q7 generator").
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from jaxtyping import Array, Bool, Float, Int

from jaxik.core._indicators import combine, combine_values, indicator_values, indicators
from jaxik.core._kinematics import ik, ik_joints
from jaxik.core._params import ArmParams, GeneratorParams

STOP_NONE, STOP_DEAD_END, STOP_UNREACHABLE = 0, 1, 2
STOP_REASONS = ("none", "dead end", "unreachable")


class Pose(NamedTuple):
    """A desired pose of the tool in ``Oxyz``: the program point and orientation."""

    r: Float[Array, "3"]
    a: Float[Array, "3"]
    b: Float[Array, "3"]


class Ahead(NamedTuple):
    """The program path ahead of step ``k``, as a look-ahead method reads it
    (:attr:`jaxik.core._registry.Method.lookahead`).

    ``pose(i)`` is the program pose of step ``k + i`` with ``i`` clipped to ``[0, reach]``
    (the method's declared look-ahead, in steps) and to the path's last sampled step: the
    step cannot read the path beyond ``k + reach``, whatever it asks (docs/method.md,
    "The preview generator"). ``k`` is the current step's index (the same for every row of
    a batch, so a decision schedule on it branches instead of masking)."""

    k: Int[Array, ""]
    pose: Callable[[Int[Array, ""]], Pose]


class GeneratorOutput(NamedTuple):
    """What a method decided at one step."""

    q: Float[Array, "6"]  # program q1..q6 at q7_k (NaN where unreachable)
    q7: Float[Array, ""]  # program q7_k
    reachable: Bool[Array, ""]
    J: Float[Array, "6"]  # J1..J6 at q7_k
    J_total: Float[Array, ""]  # J = max over enabled (+inf if unreachable)
    J_plus: Float[Array, ""]
    J_minus: Float[Array, ""]
    direction: Int[Array, ""]  # -1, 0 (hover) or +1: the move towards q7_{k+1}
    emitted: Bool[Array, ""]  # the program of this step was issued to the drives
    stop_reason: Int[Array, ""]  # STOP_* raised at this step (0 if none)
    stopped: Bool[Array, ""]  # True from the stop step on
    # A method's own score of holding still beside J_plus / J_minus (the preview's predicted
    # peak J over its window); NaN for the methods that have none.
    J_hold: Float[Array, ""] = float("nan")


def probe(pose: Pose, q7, arm: ArmParams, gen: GeneratorParams):
    """IK and indicators at one base position: ``(q, reachable, J1..J6, J)``."""
    q, ok = ik(pose.r, pose.a, pose.b, q7, arm)
    J = indicators(q, pose.r, pose.a, q7, arm)
    return q, ok, J, combine(J, gen.indicators, ok)


def probe_total(pose: Pose, q7, arm: ArmParams, gen: GeneratorParams):
    """The ``J`` of :func:`probe` alone (the same number), for a probe whose program is not
    emitted (the relay's ``J±``): the joints and indicators stay separate scalars, so
    under ``vmap`` the whole probe is one XLA CPU kernel with one output, where the
    stacked ``q`` and ``J`` of :func:`probe` recompute the IK per joint and per indicator
    (benchmarks/README.md)."""
    q, ok = ik_joints(pose.r, pose.a, pose.b, q7, arm)
    return combine_values(indicator_values(q, pose.r, pose.a, q7, arm), gen.indicators, ok)
