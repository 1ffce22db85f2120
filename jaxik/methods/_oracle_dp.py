"""The feasibility oracle's dynamic programme: the grid, the per-step cell update, the forward
DP, the backward plan recovery and :func:`oracle_batch` (the API and the registry entry:
:mod:`jaxik.methods._oracle`; the plan follower: :mod:`jaxik.methods._plan`).

Definition (issue 9, section 1), followed exactly for the defaults:

- **Grid and moves.** ``q7 = j·h`` with ``h = q̇7*·dt / m`` (``m = refine``, default 1),
  ``|q7| < q7_max``, starting at ``q7(0) = 0`` like the relay; each step the base moves by
  up to ``m`` cells (−1, 0, +1 for ``m = 1``). Every motion of the relay is on this grid,
  so *relay clean ⇒ oracle feasible* (up to the rounding of the relay's summed ``q7``).
- **Clean step** at cell j: reachable, ``|q_i| < q_i,max`` (i = 1..6) and ``|q7| < q7_max``,
  written as :mod:`jaxik.engine._metrics` writes them (a violation is ``|q|/q_max >= 1``).
- **Clean transition** j → j': no jump, i.e. not ``|Δq_i|/dt > jump_speed`` (the metrics'
  jump) for any of q1..q6.
- ``feasible``: some move sequence is clean at every step of the run;
  ``progress``: the fraction of the path (arc length, as the metrics' ``progress``) up to
  the last step that some clean sequence reaches; ``J_star``: the min over clean
  sequences of the peak over the run of ``J`` (the enabled indicators' max, the
  generator's ``J_total``), by a min-max dynamic programme, ``+inf`` if infeasible.
- ``drive_feasible`` (issue 18, item 2): the same on the same grid with the drives' rate
  limits on every transition too: ``|Δq_i|/dt <= ω_i,max`` (i = 1..6) and
  ``|Δq7|/dt <= v7_max``, each up to :data:`jaxik.engine._metrics.DRIVE_SLACK` as the
  drivable level judges them; ``drive_progress`` and ``drive_J_star`` likewise. It is the
  drivable level without its reversal-rate and contour criteria (no plan-free bound can
  check those), so *relay drivable ⇒ drive_feasible* (on the grid) and *drive_feasible ⇒
  feasible*. Its value table ``VD`` runs in the same pass, on the same cells and IK: its
  transitions are a subset of the clean ones, so its alive cells lie inside the clean band.
- ``blocking`` (where infeasible): at the first step where no clean sequence survives,
  the constraint that stopped the candidate that got furthest. Candidates are the cells
  within ``m`` of a cell alive at the step before; each is checked in the order
  reach → joint limits → jump → q7 limit, and the candidate that passed the most checks
  names the blocking constraint (for joint limits: the joint of the candidate nearest to
  its limits). To tell "q7 limit" from the others the grid carries ``m`` guard cells
  beyond ``±q7_max`` on each side, which are never clean.

The kernel (per path): ``lax.scan`` over time with the value table ``V`` (the best peak
J of a clean sequence ending in each cell, ``+inf`` where none) and the previous step's
joints, both of size ``cells``: memory is flat in the number of steps. Pruning: the next
alive set lies within ``m`` cells of the current one, so each step evaluates the IK only
on blocks of ``block`` cells covering the band ``[lo − m, hi + m]`` of the alive cells'
bounding interval (a ``while`` loop of dynamic trip count); once a path is dead its steps
cost nothing. The IK and indicators are :func:`jaxik.core._program.probe`, the generator's own.

Plan recovery (single paths only, :func:`oracle_trajectory`, which
:func:`jaxik.methods._oracle.oracle` calls): a backward pass over the stored value table
(``T × cells`` floats: 24 MB at the defaults in float32), which recomputes the IK at the
``2m + 1`` candidate predecessors of each step. Chosen over recomputation from
checkpoints because it is one forward and one cheap backward scan; batches never store
the table (:func:`oracle_batch`).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from jaxik.core._params import Settings, cast_floats
from jaxik.core._program import Pose, probe
from jaxik.core._trajectory import Trajectory
from jaxik.engine._metrics import DRIVE_SLACK
from jaxik.paths._geometry import Path, pose_at as path_pose

# Blocking codes: 0 none (feasible), 1 reach, 2..7 the limit of q1..q6, 8 jump, 9 q7 limit.
BLOCK_NONE, BLOCK_REACH, BLOCK_JUMP, BLOCK_Q7_LIMIT = 0, 1, 8, 9
BLOCKING = ("none", "reach", "q1 limit", "q2 limit", "q3 limit", "q4 limit", "q5 limit",
            "q6 limit", "jump", "q7 limit")
DEFAULT_BLOCK = 128


class OracleSummary(NamedTuple):
    """Per-path results of the oracle (batched: leading axis = path)."""

    feasible: Bool[Array, "*b"]
    progress: Float[Array, "*b"]
    J_star: Float[Array, "*b"]  # +inf if infeasible
    blocking: Int[Array, "*b"]  # BLOCKING code, 0 where feasible
    blocking_step: Int[Array, "*b"]  # first step with no clean sequence, -1 where feasible
    last_step: Int[Array, "*b"]  # last step some clean sequence reaches, -1 if none
    cells_evaluated: Int[Array, "*b"]  # IK solutions computed (work done after pruning)
    drive_feasible: Bool[Array, "*b"]  # feasible within the drives' rate limits too
    drive_progress: Float[Array, "*b"]
    drive_J_star: Float[Array, "*b"]  # +inf if not drive_feasible


# ---------------------------------------------------------------- grid
def half_width(q7_dot, q7_max, dt, refine: int) -> int:
    """Static number of cells each side of q7 = 0 for the largest grid of a (batch of)
    setting(s): ``max(N) + m + 1`` with ``N = ceil(q7_max / h) − 1`` (the ``m`` guard cells,
    and one spare in case the kernel's float32 ``N`` rounds one higher than this float64 one)."""
    q7_dot, q7_max = np.asarray(q7_dot, np.float64), np.asarray(q7_max, np.float64)
    h = q7_dot * float(dt) / refine
    n = np.where(h > 0, np.ceil(q7_max / np.where(h > 0, h, 1)) - 1, 0)
    return int(np.max(n)) + int(refine) + 1


def _row_grid(settings: Settings, dt, refine: int, dtype):
    h = (settings.gen.q7_dot * dt / refine).astype(dtype)
    n = jnp.where(h > 0, jnp.ceil(settings.arm.q7_max / jnp.where(h > 0, h, 1)) - 1, 0).astype(jnp.int32)
    return h, n


# ---------------------------------------------------------------- one step over the cells
class _Carry(NamedTuple):
    V: Float[Array, "C"]  # padded by m inf cells each side
    Q: Float[Array, "C 6"]
    last_step: Int[Array, ""]
    blocking: Int[Array, ""]
    blocking_step: Int[Array, ""]
    work: Int[Array, ""]
    VD: Float[Array, "C"]  # the value table of the drive-limited sequences (padded like V)
    d_last_step: Int[Array, ""]


def _step(carry: _Carry, pose: Pose, k, settings: Settings, h, n, dt, *, half: int, refine: int, block: int):
    m, B = refine, block
    cells = carry.V.shape[0] - 2 * m  # padded to a multiple of B
    c0 = half  # index of q7 = 0
    dtype = carry.V.dtype
    V = carry.V
    inf = jnp.asarray(jnp.inf, dtype)
    alive = V < inf
    any_alive = jnp.any(alive)
    idx = jnp.arange(V.shape[0], dtype=jnp.int32) - m  # cell index of each padded slot
    lo = jnp.min(jnp.where(alive, idx, cells))
    hi = jnp.max(jnp.where(alive, idx, -1))
    cand_lo = jnp.clip(lo - m, 0, cells - 1)
    cand_hi = jnp.clip(hi + m, 0, cells - 1)
    nb = jnp.where(any_alive, (cand_hi - cand_lo + B) // B, 0)
    jump_speed = settings.metric.jump_speed
    arm, gen = settings.arm, settings.gen
    iota = jnp.arange(B, dtype=jnp.int32)
    omega = settings.drive.omega_max * (1 + DRIVE_SLACK)
    v7 = settings.drive.v7_max * (1 + DRIVE_SLACK)

    def body(b, acc):
        V_new, Q_new, tier_best, ratio_best, joint_best, VD_new = acc
        s = jnp.minimum(cand_lo + b * B, cells - B).astype(jnp.int32)
        z = jnp.zeros((), jnp.int32)
        i = s + iota
        j = i - c0
        q7 = j.astype(dtype) * h
        q, ok, _, Jt = jax.vmap(probe, in_axes=(None, 0, None, None))(pose, q7, arm, gen)
        exists = (jnp.abs(j) <= n + m) & ((h > 0) | (j == 0))
        ratio = jnp.abs(q) / arm.q_max
        limit_ok = jnp.all(ratio < 1, axis=-1)  # NaN (unreachable) is not < 1
        q7_ok = (jnp.abs(j) <= n) & ~(jnp.abs(q7) / arm.q7_max >= 1)
        Vw = jax.lax.dynamic_slice(V, (s,), (B + 2 * m,))
        Qw = jax.lax.dynamic_slice(carry.Q, (s, z), (B + 2 * m, 6))
        VDw = jax.lax.dynamic_slice(carry.VD, (s,), (B + 2 * m,))
        best = jnp.full(B, inf)
        best_d = jnp.full(B, inf)
        has_pred = jnp.zeros(B, bool)
        for d in range(-m, m + 1):  # static: 2m + 1 shifted views
            Vd, Qd = Vw[m + d:m + d + B], Qw[m + d:m + d + B]
            live = Vd < inf
            if d != 0:
                live = live & (k > 0)  # step 0 starts at q7 = 0 only
            speed = jnp.abs(q - Qd) / dt
            jump = jnp.any(speed > jump_speed, axis=-1)
            best = jnp.minimum(best, jnp.where(live & ~jump, Vd, inf))
            has_pred = has_pred | live
            # The drive-limited table: the same move also within every drive's rate limit.
            VDd = VDw[m + d:m + d + B]
            # (step 0 has no step before it: the metrics judge no speed there either)
            within = (jnp.all(speed <= omega, axis=-1) | (k == 0)) & (abs(d) * h / dt <= v7)
            live_d = (VDd < inf) & ((k > 0) if d != 0 else True)
            best_d = jnp.minimum(best_d, jnp.where(live_d & ~jump & within, VDd, inf))
        smooth = best < inf
        clean = exists & ok & limit_ok & q7_ok & smooth
        Vb = jnp.where(clean, jnp.maximum(best, Jt), inf)
        VDb = jnp.where(clean & (best_d < inf), jnp.maximum(best_d, Jt), inf)
        # How far each candidate got: reach → joint limits → jump → q7 limit → clean.
        tier = jnp.where(~ok, 0, jnp.where(~limit_ok, 1, jnp.where(~smooth, 2, jnp.where(~q7_ok, 3, 4))))
        tier = tier.astype(jnp.int32)
        cand = exists & has_pred
        tier = jnp.where(cand, tier, -1).astype(jnp.int32)
        worst = jnp.where(cand & (tier == 1), jnp.max(jnp.where(jnp.isnan(ratio), jnp.inf, ratio), -1), jnp.inf)
        c = jnp.argmin(worst)
        acc_ratio = jnp.where(worst[c] < ratio_best, worst[c], ratio_best)
        acc_joint = jnp.where(worst[c] < ratio_best, jnp.argmax(ratio[c]).astype(jnp.int32), joint_best)
        V_new = jax.lax.dynamic_update_slice(V_new, Vb, (s + m,))
        Q_new = jax.lax.dynamic_update_slice(Q_new, q, (s + m, z))
        VD_new = jax.lax.dynamic_update_slice(VD_new, VDb, (s + m,))
        return V_new, Q_new, jnp.maximum(tier_best, jnp.max(tier)), acc_ratio, acc_joint, VD_new

    acc0 = (jnp.full_like(V, inf), carry.Q, jnp.asarray(-1, jnp.int32), inf, jnp.asarray(0, jnp.int32),
            jnp.full_like(V, inf))
    V_new, Q_new, tier, _, joint, VD_new = jax.lax.fori_loop(0, nb, body, acc0)
    alive_now = jnp.any(V_new < inf)
    died = any_alive & ~alive_now & (carry.blocking == BLOCK_NONE)
    code = jnp.select([tier <= 0, tier == 1, tier == 2], [BLOCK_REACH, 2 + joint, BLOCK_JUMP], BLOCK_Q7_LIMIT)
    return _Carry(
        V=V_new, Q=Q_new,
        last_step=jnp.where(alive_now, k, carry.last_step).astype(jnp.int32),
        blocking=jnp.where(died, code, carry.blocking).astype(jnp.int32),
        blocking_step=jnp.where(died, k, carry.blocking_step).astype(jnp.int32),
        work=(carry.work + nb * B).astype(jnp.int32),
        VD=VD_new, d_last_step=jnp.where(jnp.any(VD_new < inf), k, carry.d_last_step).astype(jnp.int32),
    )


def _init(dtype, half: int, refine: int, block: int) -> _Carry:
    cells = math.ceil((2 * half + 1) / block) * block
    V = jnp.full(cells + 2 * refine, jnp.inf, dtype).at[half + refine].set(-jnp.inf)
    Q = jnp.full((cells + 2 * refine, 6), jnp.nan, dtype)
    m1 = jnp.asarray(-1, jnp.int32)
    return _Carry(V=V, Q=Q, last_step=m1, blocking=jnp.asarray(BLOCK_NONE, jnp.int32),
                  blocking_step=m1, work=jnp.asarray(0, jnp.int32), VD=V, d_last_step=m1)


def _solve(pose_at, steps: int, settings: Settings, dt, dtype, *, half, refine, block, keep=False):
    """Forward DP for one path; ``pose_at(k) -> (Pose, s)``. Returns (summary, V history or None)."""
    settings = cast_floats(settings, dtype)
    dt = jnp.asarray(dt, dtype)
    h, n = _row_grid(settings, dt, refine, dtype)
    kw = dict(half=half, refine=refine, block=block)

    def body(carry, k):
        pose, _ = pose_at(k)
        carry = _step(carry, pose, k, settings, h, n, dt, **kw)
        return carry, (carry.V if keep else None)

    carry, hist = jax.lax.scan(body, _init(dtype, half, refine, block), jnp.arange(steps, dtype=jnp.int32))
    J_star = jnp.min(carry.V)
    feasible = carry.last_step == steps - 1
    d_feasible = carry.d_last_step == steps - 1
    _, s_end = pose_at(jnp.asarray(steps - 1, jnp.int32))

    def progress(last):
        # The metrics' progress: s at the last step done over s at the end (1 for a still path).
        _, s_last = pose_at(jnp.maximum(last, 0))
        prog = jnp.where(s_end > 0, s_last / jnp.where(s_end > 0, s_end, 1), 1.0)
        return jnp.where(last >= 0, jnp.clip(prog, 0, 1), 0.0).astype(dtype)

    summary = OracleSummary(
        feasible=feasible, progress=progress(carry.last_step),
        J_star=jnp.where(feasible, J_star, jnp.inf).astype(dtype),
        blocking=jnp.where(feasible, BLOCK_NONE, carry.blocking),
        blocking_step=jnp.where(feasible, -1, carry.blocking_step),
        last_step=carry.last_step, cells_evaluated=carry.work,
        drive_feasible=d_feasible, drive_progress=progress(carry.d_last_step),
        drive_J_star=jnp.where(d_feasible, jnp.min(carry.VD), jnp.inf).astype(dtype),
    )
    return summary, hist


# ---------------------------------------------------------------- plan recovery
def _backward(pose_at, hist, summary: OracleSummary, settings: Settings, dt, dtype, *, half, refine):
    """A plan (cell per step) achieving the optimum of the stored value table ``hist``."""
    m = refine
    settings = cast_floats(settings, dtype)
    dt = jnp.asarray(dt, dtype)
    h, _ = _row_grid(settings, dt, refine, dtype)
    steps = hist.shape[0]
    inf = jnp.asarray(jnp.inf, dtype)
    k_end = jnp.maximum(summary.last_step, 0)
    i_end = jnp.argmin(hist[k_end])  # padded slot
    offs = jnp.arange(-m, m + 1)

    def q_at(k, slots):
        pose, _ = pose_at(k)
        q7 = (slots - m - half).astype(dtype) * h
        return jax.vmap(probe, in_axes=(None, 0, None, None))(pose, q7, settings.arm, settings.gen)[0]

    def body(i_next, k):
        # Predecessor at step k of slot i_next at step k + 1.
        active = k < k_end
        cand = i_next + offs
        Vk = hist[k][cand]
        q_next = q_at(k + 1, i_next[None])[0]
        qc = q_at(k, cand)
        smooth = ~jnp.any(jnp.abs(qc - q_next) / dt > settings.metric.jump_speed, axis=-1)
        ok = (Vk < inf) & (Vk <= hist[k + 1][i_next])
        # The forward pass's choice: the smooth predecessor of least V within the bound
        # (rounding aside there always is one; else the least live one, then any).
        big = jnp.asarray(1e30, dtype)
        score = jnp.where(ok & smooth, Vk, jnp.where(Vk < inf, big, 2 * big))
        i_k = cand[jnp.argmin(score)]
        i_k = jnp.where(active, i_k, i_next)
        return i_k, i_k

    ks = jnp.arange(steps - 2, -1, -1, dtype=jnp.int32)
    _, slots = jax.lax.scan(body, i_end, ks)
    slots = jnp.concatenate([slots[::-1], i_end[None]])
    q7 = (slots - m - half).astype(dtype) * h
    return jnp.where(jnp.arange(steps) <= summary.last_step, q7, jnp.nan)


def _traj_pose_at(traj: Trajectory):
    s_all = traj.arc_length.astype(traj.r.dtype)
    return lambda k: (Pose(traj.r[k], traj.a[k], traj.b[k]), s_all[k])


@functools.partial(jax.jit, static_argnames=("half", "refine", "block"))
def oracle_trajectory(traj: Trajectory, settings: Settings, *, half, refine, block):
    """The forward DP and the plan recovery on one trajectory: ``(summary, plan q7 (T,))``."""
    dtype = traj.r.dtype
    dt = traj.t[1] - traj.t[0]
    pose_at = _traj_pose_at(traj)
    steps = traj.t.shape[0]
    summary, hist = _solve(pose_at, steps, settings, dt, dtype, half=half, refine=refine, block=block, keep=True)
    plan = _backward(pose_at, hist, summary, settings, dt, dtype, half=half, refine=refine)
    return summary, plan

# ---------------------------------------------------------------- batches
def oracle_batch(paths: Path, settings: Settings, steps: int, dt, *, half: int, refine: int = 1,
                 block: int = DEFAULT_BLOCK, batch_size: int | None = None, shared=None) -> OracleSummary:
    """Oracle summaries of rows i = (path i, setting i), like :func:`jaxik.engine._kernel.pair_metrics`.

    ``paths`` and ``settings`` are batched (leading axis B); the pose at step k is
    ``evaluate(path, min(v·k·dt, L))`` as in the batch engine (``pose_at``; a ``file``
    family's rows read its ``shared`` table). ``half`` is static:
    :func:`half_width` of the whole settings table. Rows run one after another
    (``lax.map``; ``batch_size`` rows vmapped together), so each row's pruned band sets
    its own cost; shard rows over devices outside. No value table is stored.
    """
    dtype = paths.orientation.a0.dtype
    dt = jnp.asarray(dt, dtype)

    def one(row):
        path, st = row
        st = cast_floats(st, dtype)

        def pose_at(k):
            s, pose = path_pose(path, k, k.astype(dtype) * dt, st.tool_speed, shared)
            return pose, s

        return _solve(pose_at, steps, st, dt, dtype, half=half, refine=refine, block=block)[0]

    return jax.lax.map(one, (paths, settings), batch_size=batch_size)
