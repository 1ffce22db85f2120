"""Run metrics, defined once as a streaming ``init``/``update``/``finalize`` triple.

The single-trajectory :func:`jaxik.simulate` and the batch engine both fold this same
``update`` over time, so a metric means the same thing everywhere. Only emitted steps
(programs actually issued, see :mod:`jaxik.methods._relay`) count; after a stop nothing does.

Definitions (per joint i; Δ is between consecutive emitted steps):
- jump: ``|Δq_i|/dt > jump_speed`` (the seed's "unpredictable reversal"), joints 1..6;
- reversal: the sign of ``Δq_i`` flips, ignoring steps with ``|Δq_i|/dt ≤ reversal_band``;
- limit violation: a step with ``|q_i| ≥ q_i,max``, joints 1..7 (q7 against q7,max);
  an entry is a violating step whose predecessor did not violate;
- time above J_th: ``dt`` × steps with ``J_i > J_th``, per indicator;
- base: travel ``Σ|Δq7|``, fraction of steps the relay moved, direction changes of
  ``Δq7`` (relay chatter), ``max |q7|``;
- contour error under real drives: each joint follows its program through a rate
  limiter ``q_act += clip(q* − q_act, ±ω_max·dt)`` (the base at ``v7_max``), starting
  on the first program; the error is ``|FK(q_act, q7_act) − r*|`` (max and RMS) and the
  angle between the drawn and desired approach vectors ``a`` (max);
- path time: the time of the first step at which the tool is at the end of its path
  (``s`` stops growing: the sampled ``L/v``); the run's last step if the path is longer
  than the run. Rates per second divide by the *rate time* ``min(path time, stop time)``
  (at least ``dt``): the time over which the run issued programs along its path, so a
  run that stopped early is not credited with the seconds it never ran;
- reversal rate: reversals of joint i per second of rate time;
- base: max ``|Δq7|/dt``; switches between moving and hovering (``direction != 0``
  changes between consecutive emitted steps) and switches per second of rate time.

Success levels, each the previous one and more (docs/method.md, "Success levels"):
- completed: no stop;
- clean: completed, no jump and no limit violation;
- smooth: clean, and every joint's reversal rate ``<= max_reversal_rate``;
- drivable: smooth, every program speed within its drive (``|Δq_i|/dt <= ω_i,max``,
  ``|Δq7|/dt <= v7_max`` at every step, up to ``DRIVE_SLACK``) and
  ``contour_max <= contour_tol``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from jaxik.core import _fastmath as fm
from jaxik.core._program import STOP_NONE, GeneratorOutput
from jaxik.core._kinematics import fk_parts
from jaxik.core._params import ArmParams, DriveParams, MetricParams, cast_floats
from jaxik.core._registry import LEVELS  # noqa: F401 - the success levels, declared beside Method.levels

# A program speed within 0.1 % of its drive limit counts as within it: Δq/dt carries the
# rounding of q (float32: ~5e-5 relative for Δq7 at |q7| ~ 3 m), so a relay set to exactly
# v7_max must not read as over it; 0.1 % is far below any excess a drive would notice.
DRIVE_SLACK = 1e-3

# LEVELS (imported above): the success levels, weakest first; each is the previous one and
# more (finalize). Declared beside the method registry: a method says which it assesses.


class MetricState(NamedTuple):
    n_emitted: Int[Array, ""]
    stop_reason: Int[Array, ""]
    stop_step: Int[Array, ""]
    stop_time: Float[Array, ""]
    s_done: Float[Array, ""]
    prev_q: Float[Array, "7"]
    jumps: Int[Array, "6"]
    reversals: Int[Array, "6"]
    last_dir: Int[Array, "6"]
    max_qdot: Float[Array, "6"]
    limit_steps: Int[Array, "7"]
    limit_entries: Int[Array, "7"]
    prev_violation: Bool[Array, "7"]
    max_limit_ratio: Float[Array, "7"]
    above_steps: Int[Array, "6"]
    max_J: Float[Array, "6"]
    base_travel: Float[Array, ""]
    base_moving_steps: Int[Array, ""]
    base_direction_changes: Int[Array, ""]
    base_last_dir: Int[Array, ""]
    max_abs_q7: Float[Array, ""]
    q_act: Float[Array, "7"]
    contour_max: Float[Array, ""]
    contour_sq_sum: Float[Array, ""]
    orientation_max: Float[Array, ""]
    s_prev: Float[Array, ""]
    path_time: Float[Array, ""]
    max_q7dot: Float[Array, ""]
    base_switches: Int[Array, ""]
    prev_moving: Bool[Array, ""]


class StepSample(NamedTuple):
    """What one step contributed (for histories, event logs and recordings)."""

    q_act: Float[Array, "7"]  # q1..q6, q7 as the drives reached them
    r_act: Float[Array, "3"]  # the tool point actually drawn
    contour_error: Float[Array, ""]
    orientation_error: Float[Array, ""]
    jump: Bool[Array, "6"]  # this step is a jump of joint i
    reversal: Bool[Array, "6"]  # this step reverses joint i's direction
    violation: Bool[Array, "7"]  # |q_i| >= q_i,max at this step
    limit_entry: Bool[Array, "7"]  # a violation that the previous step did not have


class Metrics(NamedTuple):
    """End-of-run summary of one (trajectory, setting)."""

    completed: Bool[Array, ""]
    clean: Bool[Array, ""]
    smooth: Bool[Array, ""]
    drivable: Bool[Array, ""]
    stop_reason: Int[Array, ""]
    stop_step: Int[Array, ""]  # -1 if the run completed
    stop_time: Float[Array, ""]  # time of the stop step; the last step's time if completed
    progress: Float[Array, ""]  # fraction of the path done (arc length) when the run ended
    n_emitted: Int[Array, ""]
    jumps: Int[Array, "6"]
    reversals: Int[Array, "6"]
    max_qdot: Float[Array, "6"]
    limit_steps: Int[Array, "7"]
    limit_entries: Int[Array, "7"]
    max_limit_ratio: Float[Array, "7"]
    time_above: Float[Array, "6"]
    max_J: Float[Array, "6"]
    base_travel: Float[Array, ""]
    base_moving_fraction: Float[Array, ""]
    base_direction_changes: Int[Array, ""]
    max_abs_q7: Float[Array, ""]
    contour_max: Float[Array, ""]
    contour_rms: Float[Array, ""]
    orientation_max: Float[Array, ""]
    path_time: Float[Array, ""]  # when the tool reaches the end of its path (s stops growing)
    reversal_rate: Float[Array, "6"]  # reversals per second of min(path_time, stop_time)
    max_q7dot: Float[Array, ""]
    base_switches: Int[Array, ""]  # moving <-> hovering transitions
    base_switch_rate: Float[Array, ""]  # per second of min(path_time, stop_time)


def init(dtype=jnp.float32) -> MetricState:
    f = lambda *s: jnp.zeros(s, dtype)  # noqa: E731
    i = lambda *s: jnp.zeros(s, jnp.int32)  # noqa: E731
    return MetricState(
        n_emitted=i(), stop_reason=i(), stop_step=jnp.asarray(-1, jnp.int32), stop_time=f(), s_done=f(),
        prev_q=f(7), jumps=i(6), reversals=i(6), last_dir=i(6), max_qdot=f(6),
        limit_steps=i(7), limit_entries=i(7), prev_violation=jnp.zeros(7, bool),
        max_limit_ratio=f(7), above_steps=i(6), max_J=jnp.full(6, -jnp.inf, dtype),
        base_travel=f(), base_moving_steps=i(), base_direction_changes=i(),
        base_last_dir=i(), max_abs_q7=f(), q_act=f(7), contour_max=f(),
        contour_sq_sum=f(), orientation_max=f(),
        s_prev=jnp.full((), -jnp.inf, dtype), path_time=f(), max_q7dot=f(), base_switches=i(),
        prev_moving=jnp.zeros((), bool),
    )


def _isign(x, band):
    return jnp.where(x > band, 1, jnp.where(x < -band, -1, 0)).astype(jnp.int32)


def update(
    state: MetricState,
    out: GeneratorOutput,
    r_des: Float[Array, "3"],
    a_des: Float[Array, "3"],
    s: Float[Array, ""],
    k: Int[Array, ""],
    t: Float[Array, ""],
    J_th: Float[Array, ""],
    arm: ArmParams,
    drive: DriveParams,
    metric: MetricParams,
    dt,
) -> tuple[MetricState, StepSample]:
    """Fold one step of the generator's output into the running metrics."""
    dtype = state.contour_max.dtype
    drive, metric, arm = (cast_floats(x, dtype) for x in (drive, metric, arm))
    dt = jnp.asarray(dt, dtype)
    e = out.emitted
    first = state.n_emitted == 0
    has_prev = e & ~first
    q_full = jnp.concatenate([jnp.where(e, out.q, state.prev_q[:6]), out.q7[None]])
    dq = q_full - state.prev_q
    speed = jnp.abs(dq) / dt

    jump = has_prev & (speed[:6] > metric.jump_speed)
    jumps = state.jumps + jump
    d = jnp.where(has_prev, _isign(dq[:6], metric.reversal_band * dt), 0)
    rev = (d != 0) & (state.last_dir != 0) & (d != state.last_dir)
    reversals = state.reversals + rev
    last_dir = jnp.where(d != 0, d, state.last_dir)
    max_qdot = jnp.where(has_prev, jnp.maximum(state.max_qdot, speed[:6]), state.max_qdot)

    limits = jnp.concatenate([arm.q_max, jnp.asarray(arm.q7_max, dtype)[None]])
    ratio = jnp.abs(q_full) / limits
    viol = e & (ratio >= 1)
    limit_steps = state.limit_steps + viol
    entry = viol & ~state.prev_violation
    limit_entries = state.limit_entries + entry
    max_limit_ratio = jnp.where(e, jnp.maximum(state.max_limit_ratio, ratio), state.max_limit_ratio)

    above_steps = state.above_steps + (e & (out.J > J_th))
    max_J = jnp.where(e, jnp.maximum(state.max_J, out.J), state.max_J)

    dq7 = jnp.where(has_prev, dq[6], 0)
    bdir = _isign(dq7, 0)
    base_direction_changes = state.base_direction_changes + (
        (bdir != 0) & (state.base_last_dir != 0) & (bdir != state.base_last_dir)
    )
    base_last_dir = jnp.where(bdir != 0, bdir, state.base_last_dir)
    max_q7dot = jnp.where(has_prev, jnp.maximum(state.max_q7dot, speed[6]), state.max_q7dot)
    moving = out.direction != 0
    base_switches = state.base_switches + (has_prev & (moving != state.prev_moving))
    # The path's own time: the last step whose arc length grew (s = min(v·t, L) is flat
    # after the end), whether or not the run still emits.
    s = jnp.asarray(s, dtype)
    path_time = jnp.where(s > state.s_prev, jnp.asarray(t, dtype), state.path_time)

    # Drives: start on the first program, then rate-limited towards each new one.
    lim = jnp.concatenate([drive.omega_max, jnp.asarray(drive.v7_max, dtype)[None]]) * dt
    stepped = state.q_act + jnp.clip(q_full - state.q_act, -lim, lim)
    q_act = jnp.where(first, q_full, jnp.where(e, stepped, state.q_act))
    # Component-wise (fk_parts): each error is one kernel that evaluates the chain once,
    # where stacked vectors made XLA recompute it per component (benchmarks/README.md).
    r_act, a_act, _ = fk_parts(q_act[:6], q_act[6], arm)
    d_r = [r_act[i] - r_des[i] for i in range(3)]
    d_a = [a_act[i] - a_des[i] for i in range(3)]
    err = jnp.sqrt(d_r[0] ** 2 + d_r[1] ** 2 + d_r[2] ** 2)
    # _fastmath.arcsin: XLA's arcsin is a slow select chain; within its ulp bounds
    # (tests/test_fastmath.py), -8 % per step (benchmarks/README.md, ori_asin).
    ori = 2 * fm.arcsin(jnp.clip(jnp.sqrt(d_a[0] ** 2 + d_a[1] ** 2 + d_a[2] ** 2) / 2, 0, 1))
    err = jnp.where(e, err, 0)
    ori = jnp.where(e, ori, 0)

    raised = out.stop_reason != STOP_NONE
    new = MetricState(
        n_emitted=state.n_emitted + e,
        stop_reason=jnp.where(raised, out.stop_reason, state.stop_reason),
        stop_step=jnp.where(raised, k, state.stop_step).astype(jnp.int32),
        stop_time=jnp.where(raised, jnp.asarray(t, dtype), state.stop_time),
        s_done=jnp.where(e, s, state.s_done),
        prev_q=jnp.where(e, q_full, state.prev_q),
        jumps=jumps, reversals=reversals, last_dir=last_dir, max_qdot=max_qdot,
        limit_steps=limit_steps, limit_entries=limit_entries,
        prev_violation=jnp.where(e, viol, state.prev_violation),
        max_limit_ratio=max_limit_ratio, above_steps=above_steps, max_J=max_J,
        base_travel=state.base_travel + jnp.abs(dq7),
        base_moving_steps=state.base_moving_steps + (e & (out.direction != 0)),
        base_direction_changes=base_direction_changes, base_last_dir=base_last_dir,
        max_abs_q7=jnp.where(e, jnp.maximum(state.max_abs_q7, jnp.abs(out.q7)), state.max_abs_q7),
        q_act=q_act,
        contour_max=jnp.maximum(state.contour_max, err),
        contour_sq_sum=state.contour_sq_sum + err * err,
        orientation_max=jnp.maximum(state.orientation_max, ori),
        s_prev=jnp.maximum(state.s_prev, s), path_time=path_time, max_q7dot=max_q7dot,
        base_switches=base_switches, prev_moving=jnp.where(e, moving, state.prev_moving),
    )
    return new, StepSample(
        q_act=q_act, r_act=jnp.stack(r_act), contour_error=err, orientation_error=ori,
        jump=jump, reversal=rev, violation=viol, limit_entry=entry,
    )


def finalize(
    state: MetricState, s_end: Float[Array, ""], t_end: Float[Array, ""], dt,
    drive: DriveParams, metric: MetricParams,
) -> Metrics:
    """The summary of a run whose last step is at time ``t_end`` and arc length ``s_end``.

    ``drive`` and ``metric`` are the setting's drive limits and thresholds: the smooth and
    drivable levels are judged against them."""
    dtype = state.contour_max.dtype
    drive, metric = (cast_floats(x, dtype) for x in (drive, metric))
    dt = jnp.asarray(dt, dtype)
    n = jnp.maximum(state.n_emitted, 1).astype(dtype)
    completed = state.stop_reason == STOP_NONE
    progress = jnp.where(s_end > 0, state.s_done / jnp.where(s_end > 0, s_end, 1), 1.0)
    progress = jnp.where(state.n_emitted > 0, jnp.clip(progress, 0, 1), 0.0).astype(dtype)
    stop_time = jnp.where(completed, jnp.asarray(t_end, dtype), state.stop_time)
    rate_time = jnp.maximum(jnp.minimum(state.path_time, stop_time), dt)
    reversal_rate = state.reversals.astype(dtype) / rate_time
    clean = completed & (jnp.sum(state.jumps) == 0) & (jnp.sum(state.limit_steps) == 0)
    smooth = clean & jnp.all(reversal_rate <= metric.max_reversal_rate)
    drivable = (
        smooth & jnp.all(state.max_qdot <= drive.omega_max * (1 + DRIVE_SLACK))
        & (state.max_q7dot <= drive.v7_max * (1 + DRIVE_SLACK))
        & (state.contour_max <= metric.contour_tol)
    )
    return Metrics(
        completed=completed, clean=clean, smooth=smooth, drivable=drivable, stop_reason=state.stop_reason,
        stop_step=state.stop_step, stop_time=stop_time, progress=progress,
        n_emitted=state.n_emitted, jumps=state.jumps, reversals=state.reversals,
        max_qdot=state.max_qdot, limit_steps=state.limit_steps,
        limit_entries=state.limit_entries, max_limit_ratio=state.max_limit_ratio,
        time_above=state.above_steps.astype(dtype) * dt,
        max_J=jnp.where(jnp.isfinite(state.max_J), state.max_J, 0.0).astype(dtype),
        base_travel=state.base_travel,
        base_moving_fraction=state.base_moving_steps.astype(dtype) / n,
        base_direction_changes=state.base_direction_changes, max_abs_q7=state.max_abs_q7,
        contour_max=state.contour_max,
        contour_rms=jnp.sqrt(state.contour_sq_sum / n),
        orientation_max=state.orientation_max,
        path_time=state.path_time, reversal_rate=reversal_rate, max_q7dot=state.max_q7dot,
        base_switches=state.base_switches, base_switch_rate=state.base_switches.astype(dtype) / rate_time,
    )


def layout(dtype=jnp.float32) -> Metrics:
    """The shape and dtype of each field of one run's :class:`Metrics` (``jax.ShapeDtypeStruct``).

    Read off :func:`finalize` on :func:`init` (``jax.eval_shape``: nothing is computed), so
    code that builds a ``Metrics`` by other means (a whole-path solver's rows) needs no
    table of its own to keep in step with this one. Not cached: the answer depends on the
    x64 mode as well as on ``dtype`` (without x64 a float64 request traces in float32)."""
    dtype = jnp.dtype(dtype)
    zero = jnp.zeros((), dtype)
    return jax.eval_shape(lambda: finalize(init(dtype), zero, zero, 1.0, DriveParams(), MetricParams()))
