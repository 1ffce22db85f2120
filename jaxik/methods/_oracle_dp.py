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
from jaxik.core._indicators import combine, indicators
from jaxik.core._kinematics import ik_joints
from jaxik.core._program import Pose, probe
from jaxik.core._trajectory import Trajectory
from jaxik.engine._metrics import DRIVE_SLACK
from jaxik.paths._geometry import Path, pose_at as path_pose

# Blocking codes: 0 none (feasible), 1 reach, 2..7 the limit of q1..q6, 8 jump, 9 q7 limit.
BLOCK_NONE, BLOCK_REACH, BLOCK_JUMP, BLOCK_Q7_LIMIT = 0, 1, 8, 9
BLOCKING = ("none", "reach", "q1 limit", "q2 limit", "q3 limit", "q4 limit", "q5 limit",
            "q6 limit", "jump", "q7 limit")
DEFAULT_BLOCK = 112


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


# ---------------------------------------------------------------- the cells of a block
def _rows(op, xs):
    """``op`` folded over a sequence (the 6 joints' (B,) rows), elementwise: XLA CPU turned
    the same as a reduction over a (6, B) array's major axis into a slow loop that fused
    the whole IK into it (~0.5 µs a cell, benchmarks/README.md, "The oracle")."""
    out = xs[0]
    for x in xs[1:]:
        out = op(out, x)
    return out


def _probe_cells(pose: Pose, q7, arm, gen):
    """:func:`jaxik.core._program.probe` at each base position of ``q7`` (B,), joints-major:
    ``(q (6, B), reachable (B,), J (B,))``: ``ik`` is ``ik_joints`` then NaN where
    unreachable, ``indicators`` runs unbatched on the (6, B) joints, and ``combine``'s max
    over the enabled indicators is folded row by row (a max is exact in any order), so the
    numbers are probe's (tests/test_oracle_equivalence.py), without the (B, 6) stack whose
    size-6 minor axis XLA does not vectorize."""
    qs, ok = jax.vmap(ik_joints, in_axes=(None, None, None, 0, None))(pose.r, pose.a, pose.b, q7, arm)
    q = tuple(jnp.where(ok, x, jnp.nan) for x in qs)
    J = indicators(jnp.stack(q), pose.r, pose.a, q7, arm)
    Jt = _rows(jnp.maximum, [jnp.where(gen.indicators[i], J[i], -jnp.inf) for i in range(6)])
    return q, ok, jnp.where(ok, Jt, jnp.inf)


# The DP's whole state is one (ROWS, P) array, ``buf``: two value tables (the step before,
# read, and the step being computed, written: in turn) and the probes of the round's
# AHEAD steps. One array threaded through every loop, each of which updates it in place:
# a table that one loop only reads and a later one updates is copied by XLA CPU at every
# loop entry (68 KB a step), and a 1-D dynamic slice fused into its consumer is a scalar
# loop (~5x slower), so a block reads its window as one 2-D slice.
#
# A value table's rows: the joints q1..q6 at each cell (read only where V < inf), V (the
# best peak J of a clean sequence ending in the cell, +inf where none) and VD (the same
# for the drive-limited sequences). A probe row block: q1..q6 (NaN where unreachable),
# J and reachable (1/0). Slot p is cell p − m: m never-clean slots on the left, and on
# the right B + m so that a block may start at the last cell (blocks never overlap).
ROW_Q, ROW_V, ROW_VD = 0, 6, 7
TABLE_ROWS = PROBE_ROWS = 8
TABLE = (0, TABLE_ROWS)  # first rows of the two value tables
# Steps whose probes are computed together (:func:`_probe_ahead`); even (two steps an iteration).
AHEAD = 8
PROBES = 2 * TABLE_ROWS  # first row of the probes of a round's step 0
ROWS = PROBES + AHEAD * PROBE_ROWS
# Cells x steps of one probe kernel: XLA CPU splits a kernel estimated at over ~2e5
# cycles (flops + 10·bytes) over two threads, which costs more than it saves when both
# cores are busy (benchmarks/README.md, "The oracle").
PROBE_CELLS = 384


class _Round(NamedTuple):
    """Where a round's steps work: ``lo``, ``hi``, the alive cells' bounds before its first
    step (exact; lo > hi: none), and ``plo``, ``phi``, the cells its first two steps must
    also cover: those the round before wrote last (``[lo − AHEAD·m, hi + AHEAD·m]`` of
    its own bounds), whose stale finite values they overwrite."""

    lo: Int[Array, ""]
    hi: Int[Array, ""]
    plo: Int[Array, ""]
    phi: Int[Array, ""]


class _Path(NamedTuple):
    """A path's counters: the last step with an alive cell (a drive-limited one), the step
    at which every cell died (-1: none), the cells whose probes were computed."""

    last_step: Int[Array, ""]
    d_last_step: Int[Array, ""]
    blocking_step: Int[Array, ""]
    work: Int[Array, ""]


def _range(rnd: _Round, t, half: int, refine: int):
    """The cells that step ``t`` of a round computes (first, last): those within (t + 1)·m
    of the round's alive cells, which contain the step's alive cells and their
    candidates; for t < 2 also the round before's last cells. Every step's table is so
    +inf outside its alive cells (a cell without an alive predecessor is +inf whatever
    its probes) and no step's bounds need a reduction (one a round: _next_round)."""
    m, cells = refine, 2 * half + 1
    lo, hi = rnd.lo - (t + 1) * m, rnd.hi + (t + 1) * m
    early = t < 2
    lo = jnp.where(early, jnp.minimum(lo, rnd.plo), lo)
    hi = jnp.where(early, jnp.maximum(hi, rnd.phi), hi)
    return jnp.clip(lo, 0, cells - 1), jnp.clip(hi, 0, cells - 1)


def _slots(half: int, refine: int, block: int) -> int:
    """Slots of a row of ``buf``: the ``2·half + 1`` cells, ``m`` guard slots on the left
    and ``block + m`` on the right."""
    return 2 * half + 1 + block + 2 * refine


class _Drive(NamedTuple):
    """A row's drive limits as the DP reads them, computed once per path: a scalar computed
    inside the loop is fused into every cell's computation (~10x the DP's cost)."""

    omega: tuple  # ω_i,max (1 + DRIVE_SLACK), i = 1..6
    # For each move d = −m..m: −inf if |d|·h/dt <= v7_max (1 + DRIVE_SLACK), else +inf (a
    # floor on the move's VD)
    move_floor: tuple


def _drive(settings: Settings, h, dt, m: int) -> _Drive:
    omega = settings.drive.omega_max * (1 + DRIVE_SLACK)
    v7 = settings.drive.v7_max * (1 + DRIVE_SLACK)
    return _Drive(tuple(omega[a] for a in range(6)),
                  tuple(jnp.where(abs(d) * h / dt <= v7, -jnp.inf, jnp.inf).astype(h.dtype) for d in range(-m, m + 1)))


def _cells(W, pb, j, k, settings: Settings, drive: _Drive, h, n, dt, m: int):
    """The DP at one block of cells ``j`` (B,): ``pb`` its probes (PROBE_ROWS, B), ``W`` the
    table of the step before at its cells and ``m`` each side (TABLE_ROWS, B + 2m).
    Returns ``(V, VD)`` of the block and the masks the blocking diagnosis reads."""
    dtype = W.dtype
    B = j.shape[0]
    inf = jnp.asarray(jnp.inf, dtype)
    arm = settings.arm
    q, Jt, ok = [pb[a] for a in range(6)], pb[6], pb[7] > 0
    q7 = j.astype(dtype) * h
    exists = (jnp.abs(j) <= n + m) & ((h > 0) | (j == 0))
    ratio = [jnp.abs(q[a]) / arm.q_max[a] for a in range(6)]
    limit_ok = _rows(jnp.logical_and, [r < 1 for r in ratio])  # NaN (unreachable) is not < 1
    q7_ok = (jnp.abs(j) <= n) & ~(jnp.abs(q7) / arm.q7_max >= 1)
    best = jnp.full(B, inf)
    best_d = jnp.full(B, inf)
    has_pred = jnp.zeros(B, bool)
    for d in range(-m, m + 1):  # static: 2m + 1 shifted views
        Vd = W[ROW_V, m + d:m + d + B]
        live = Vd < inf
        if d != 0:
            live = live & (k > 0)  # step 0 starts at q7 = 0 only
        speed = [jnp.abs(q[a] - W[ROW_Q + a, m + d:m + d + B]) / dt for a in range(6)]
        jump = _rows(jnp.logical_or, [v > settings.metric.jump_speed for v in speed])
        best = jnp.minimum(best, jnp.where(live & ~jump, Vd, inf))
        has_pred = has_pred | live
        # The drive-limited table: the same move also within every drive's rate limit
        # (step 0 has no step before it: the metrics judge no speed there either).
        within = _rows(jnp.logical_and, [v <= drive.omega[a] for a, v in enumerate(speed)]) | (k == 0)
        VDd = jnp.maximum(W[ROW_VD, m + d:m + d + B], drive.move_floor[d + m])  # +inf: the base's drive forbids it
        live_d = (VDd < inf) & ((k > 0) if d != 0 else True)
        best_d = jnp.minimum(best_d, jnp.where(live_d & ~jump & within, VDd, inf))
    smooth = best < inf
    clean = exists & ok & limit_ok & q7_ok & smooth
    V = jnp.where(clean, jnp.maximum(best, Jt), inf)
    VD = jnp.where(clean & (best_d < inf), jnp.maximum(best_d, Jt), inf)
    return V, VD, (ok, limit_ok, smooth, q7_ok, exists & has_pred, ratio)


def _diagnose(masks, acc):
    """Fold one block's candidates into ``acc = (tier, ratio, joint)``: how far the furthest
    candidate got (reach → joint limits → jump → q7 limit → clean) and, among those
    stopped by a joint limit, the one nearest to its limits."""
    ok, limit_ok, smooth, q7_ok, cand, ratio = masks
    tier_best, ratio_best, joint_best = acc
    tier = jnp.where(~ok, 0, jnp.where(~limit_ok, 1, jnp.where(~smooth, 2, jnp.where(~q7_ok, 3, 4))))
    tier = jnp.where(cand, tier, -1).astype(jnp.int32)
    worst = jnp.where(cand & (tier == 1), _rows(jnp.maximum, [jnp.where(jnp.isnan(r), jnp.inf, r) for r in ratio]),
                      jnp.inf)
    c = jnp.argmin(worst)
    better = worst[c] < ratio_best
    return (jnp.maximum(tier_best, jnp.max(tier)), jnp.where(better, worst[c], ratio_best),
            jnp.where(better, jnp.argmax(jnp.stack([r[c] for r in ratio])).astype(jnp.int32), joint_best))


def _probe_ahead(buf, poses: Pose, lo, hi, settings: Settings, h, *, half: int, refine: int):
    """The probes of the round's AHEAD steps (``poses``: (AHEAD,) each) at every cell within
    AHEAD·m of ``[lo, hi]`` (the band these steps can reach) into ``buf``'s probe rows;
    returns ``buf`` and the cells computed. A round's probes together, so that each IK
    kernel covers PROBE_CELLS cells x steps (one step's block of cells is too small for
    the cost of dispatching its ~25 kernels), each block of them stored one iteration
    later from the loop's carry: XLA CPU fuses a value into every consumer of it within
    an iteration (the IK into each stored row, ~8 times over, benchmarks/README.md)."""
    m, S = refine, AHEAD
    B = max(1, PROBE_CELLS // S)
    cells = 2 * half + 1
    dtype = buf.dtype
    lo_s = jnp.clip(lo - S * m, 0, cells - 1)
    hi_s = jnp.clip(hi + S * m, 0, cells - 1)
    nb = jnp.where(lo <= hi, (hi_s - lo_s + B) // B, 0)
    iota = jnp.arange(B, dtype=jnp.int32)
    at = jax.vmap(_probe_cells, in_axes=(0, None, None, None))
    row0 = jnp.asarray(PROBES, jnp.int32)

    def store(buf, rows, slot):
        return jax.lax.dynamic_update_slice(buf, jnp.stack(rows, axis=1).reshape(S * PROBE_ROWS, B), (row0, slot))

    def one(b, c):
        buf, rows, slot = c
        buf = store(buf, rows, slot)
        # The block's first cell, made to depend on the store just done (through a slot
        # that is never written, so +0): the new rows are then computed after the old
        # ones are stored, into the same buffers (XLA CPU copied both in and out, ~16
        # kernels a block, where it could not order them).
        s = lo_s + b * B + (buf[0, -1] > 0).astype(jnp.int32)
        q, ok, Jt = at(poses, (s + iota - half).astype(dtype) * h, settings.arm, settings.gen)
        return buf, (*q, Jt, ok.astype(dtype)), s + m

    rows0 = (jnp.full((S, B), jnp.nan, dtype),) * PROBE_ROWS  # stored at the first block's place, then overwritten
    buf, rows, slot = jax.lax.fori_loop(0, nb, one, (buf, rows0, lo_s + m))
    return store(buf, rows, slot), nb * B * S


def _step(buf, src: int, t, rnd: _Round, k, active, settings: Settings, drive: _Drive, h, n, dt, *,
          half: int, refine: int, block: int):
    """One step of the DP: reads the value table at row ``src`` of ``buf`` (step k − 1) and
    the probes of the round's step ``t``, and writes step k into the other table, in
    blocks of ``B`` cells over :func:`_range`. Returns ``buf`` and whether a cell (a
    drive-limited one) is alive after it; an inactive step (``active`` False) evaluates
    nothing and none is."""
    m, B = refine, block
    dst = TABLE[1] if src == TABLE[0] else TABLE[0]
    c0 = half  # cell of q7 = 0
    dtype = buf.dtype
    inf = jnp.asarray(jnp.inf, dtype)
    first, last = _range(rnd, t, half, refine)
    nb = jnp.where(active, (last - first + B) // B, 0)
    iota = jnp.arange(B, dtype=jnp.int32)
    rows = functools.partial(jnp.asarray, dtype=jnp.int32)

    def dp_block(b, buf):
        s = first + b * B
        W = jax.lax.dynamic_slice(buf, (rows(src), s), (TABLE_ROWS, B + 2 * m))
        pb = jax.lax.dynamic_slice(buf, (PROBES + t * PROBE_ROWS, s + m), (PROBE_ROWS, B))
        V, VD, _ = _cells(W, pb, s + iota - c0, k, settings, drive, h, n, dt, m)
        return jax.lax.dynamic_update_slice(buf, jnp.concatenate([pb[:6], V[None], VD[None]]), (rows(dst), s + m))

    buf = jax.lax.fori_loop(0, nb, dp_block, buf)
    # The new table is +inf outside its alive cells: one reduction over its whole V and VD rows.
    least = jnp.min(buf[dst + ROW_V:dst + ROW_VD + 1], axis=1)
    return buf, active & (least[0] < inf), active & (least[1] < inf)


def _next_round(buf, table: int, rnd: _Round, half: int, refine: int) -> _Round:
    """The round after ``rnd``: the exact bounds of the alive cells of the value table at
    row ``table`` (+inf outside them: one reduction over its whole V row), and the cells
    ``rnd``'s last step wrote."""
    m, cells = refine, 2 * half + 1
    i = jnp.arange(buf.shape[1], dtype=jnp.int32) - m
    alive = buf[table + ROW_V] < jnp.inf
    marks = jnp.max(jnp.stack([jnp.where(alive, i, -1), jnp.where(alive, cells - 1 - i, -1)]), axis=1)
    plo, phi = _range(rnd, AHEAD - 1, half, refine)
    return _Round(jnp.where(marks[1] >= 0, cells - 1 - marks[1], cells).astype(jnp.int32),
                  marks[0].astype(jnp.int32), plo, phi)


def _blocking(buf, rnd: _Round, path: _Path, settings: Settings, drive: _Drive, h, n, dt, *, half: int, refine: int,
              block: int):
    """The blocking code of a path that died (BLOCK_NONE where none did): its death step
    (step t of round ``rnd``, the last round: its table and probes are still in ``buf``)
    again, its candidates' blocks, for how far each candidate got."""
    m, B = refine, block
    iota = jnp.arange(B, dtype=jnp.int32)
    rows = functools.partial(jnp.asarray, dtype=jnp.int32)
    k = path.blocking_step
    t = jnp.mod(k, AHEAD)
    src = jnp.where(jnp.mod(t, 2) == 0, TABLE[1], TABLE[0])  # an even step reads TABLE[1]
    first, last = _range(rnd, t, half, refine)

    def one(b, acc):
        s = first + b * B
        W = jax.lax.dynamic_slice(buf, (src, s), (TABLE_ROWS, B + 2 * m))
        pb = jax.lax.dynamic_slice(buf, (PROBES + t * PROBE_ROWS, s + m), (PROBE_ROWS, B))
        return _diagnose(_cells(W, pb, s + iota - half, k, settings, drive, h, n, dt, m)[2], acc)

    tier, _, joint = jax.lax.fori_loop(0, jnp.where(k >= 0, (last - first + B) // B, 0), one,
                                       (rows(-1), jnp.asarray(jnp.inf, buf.dtype), rows(0)))
    code = jnp.select([tier <= 0, tier == 1, tier == 2], [BLOCK_REACH, 2 + joint, BLOCK_JUMP], BLOCK_Q7_LIMIT)
    return jnp.where(k >= 0, code, BLOCK_NONE).astype(jnp.int32)


def _init(dtype, half: int, refine: int, block: int):
    """``buf`` before step 0 (the table TABLE[1], which step 0 reads: only q7 = 0 alive, at
    V = −inf), the first round and the path's counters."""
    buf = jnp.full((ROWS, _slots(half, refine, block)), jnp.inf, dtype)
    for r in TABLE:
        buf = buf.at[r + ROW_Q:r + ROW_Q + 6].set(jnp.nan)
    buf = buf.at[TABLE[1] + ROW_V:TABLE[1] + ROW_VD + 1, half + refine].set(-jnp.inf)
    m1, c0, none = (jnp.asarray(x, jnp.int32) for x in (-1, half, 2 * half + 1))
    path = _Path(last_step=m1, d_last_step=m1, blocking_step=m1, work=jnp.asarray(0, jnp.int32))
    return buf, _Round(c0, c0, none, m1), path


def _solve(pose_at, steps: int, settings: Settings, dt, dtype, *, half, refine, block, keep=False):
    """Forward DP for one path; ``pose_at(k) -> (Pose, s)``. Returns (summary, V history or None).

    In rounds of AHEAD steps: the round's probes (:func:`_probe_ahead`), then its steps,
    two an iteration (step k reads the table TABLE[(k + 1) % 2] and writes the other), a
    step past the last one or after a death being inactive, then the counters and the
    next round's bounds (:func:`_next_round`). Without ``keep`` the rounds end once no
    cell is alive (a dead path's later steps would change nothing). A round runs in a
    conditional's branch (always taken), whose kernels XLA CPU does not split over
    threads."""
    settings = cast_floats(settings, dtype)
    dt = jnp.asarray(dt, dtype)
    h, n = _row_grid(settings, dt, refine, dtype)
    kw = dict(half=half, refine=refine, block=block)
    drive = _drive(settings, h, dt, refine)
    S = AHEAD
    i32 = functools.partial(jnp.asarray, dtype=jnp.int32)

    def pair(buf, k0, t, rnd, alive):
        # Steps k0 + t (even: reads TABLE[1], writes TABLE[0]) and k0 + t + 1 (the other way);
        # the number of them after which a cell (a drive-limited one) is alive.
        k = k0 + t
        on = alive & (k < steps)
        buf, a1, d1 = _step(buf, TABLE[1], t, rnd, k, on, settings, drive, h, n, dt, **kw)
        on2 = a1 & (k + 1 < steps)
        buf, a2, d2 = _step(buf, TABLE[0], t + 1, rnd, k + 1, on2, settings, drive, h, n, dt, **kw)
        alive = jnp.where(on2, a2, jnp.where(on, a1, alive))
        return buf, alive, a1.astype(jnp.int32) + a2, d1.astype(jnp.int32) + d2

    def close(buf, k0, rnd, path, alive, count, d_count):
        # The round's counters (cells alive after its first ``count`` steps: once none is,
        # none is after), and the next round.
        died = (count < S) & (k0 + count < steps)
        path = _Path(last_step=jnp.where(count > 0, k0 + count - 1, path.last_step),
                     d_last_step=jnp.where(d_count > 0, k0 + d_count - 1, path.d_last_step),
                     blocking_step=jnp.where(died & (path.blocking_step < 0), k0 + count, path.blocking_step),
                     work=path.work)
        return path, _next_round(buf, TABLE[1], rnd, half, refine), died

    def probes(buf, k0, rnd, path):
        poses = jax.vmap(lambda t: pose_at(jnp.minimum(k0 + t, steps - 1))[0])(jnp.arange(S, dtype=jnp.int32))
        buf, work = _probe_ahead(buf, poses, rnd.lo, rnd.hi, settings, h, half=half, refine=refine)
        return buf, path._replace(work=(path.work + work).astype(jnp.int32))

    buf, rnd, path = _init(dtype, half, refine, block)
    if keep:
        def round_(c, k0):
            buf, rnd, path, dead_rnd = c
            buf, path = probes(buf, k0, rnd, path)

            def one(c, t):
                buf, alive, count, d_count = c
                buf, alive, a, d = pair(buf, k0, 2 * t, rnd, alive)
                return (buf, alive, count + a, d_count + d), jnp.stack([buf[TABLE[0] + ROW_V], buf[TABLE[1] + ROW_V]])

            (buf, alive, count, d_count), hist = jax.lax.scan(one, (buf, rnd.lo <= rnd.hi, i32(0), i32(0)),
                                                              jnp.arange(S // 2, dtype=jnp.int32))
            path, nxt, died = close(buf, k0, rnd, path, alive, count, d_count)
            dead_rnd = jax.tree.map(lambda a, b: jnp.where(died & (path.blocking_step == k0 + count), a, b), rnd,
                                    dead_rnd)
            return (buf, nxt, path, dead_rnd), hist

        rounds = -(-steps // S)
        (buf, _, path, rnd), hist = jax.lax.scan(round_, (buf, rnd, path, rnd), S * jnp.arange(rounds, dtype=jnp.int32))
        hist = hist.reshape(rounds * S, -1)[:steps]
    else:
        hist = None

        def steps_of(buf, k0, rnd, path):
            buf, path = probes(buf, k0, rnd, path)

            def body(c):
                buf, t, alive, count, d_count = c
                buf, alive, a, d = pair(buf, k0, t, rnd, alive)
                return buf, t + 2, alive, count + a, d_count + d

            buf, _, alive, count, d_count = jax.lax.while_loop(
                lambda c: (c[1] < S) & c[2] & (k0 + c[1] < steps), body, (buf, i32(0), jnp.asarray(True), i32(0), i32(0)))
            path, nxt, died = close(buf, k0, rnd, path, alive, count, d_count)
            # The round a path died in is its last: its bounds stay, for the diagnosis.
            return buf, jax.tree.map(lambda a, b: jnp.where(died, a, b), rnd, nxt), path, ~died & alive

        def round_(c):
            buf, k0, rnd, path, _ = c
            buf, rnd, path, going = jax.lax.cond(rnd.lo <= rnd.hi, steps_of,
                                                 lambda buf, k0, rnd, path: (buf, rnd, path, jnp.asarray(False)),
                                                 buf, k0, rnd, path)
            return buf, k0 + S, rnd, path, going

        buf, _, rnd, path, _ = jax.lax.while_loop(lambda c: (c[1] < steps) & c[4], round_,
                                                  (buf, i32(0), rnd, path, jnp.asarray(True)))
    # The last step's table (the only one read: J* is +inf unless the last step has an alive cell).
    last = TABLE[0] if (steps - 1) % 2 == 0 else TABLE[1]
    V, VD = buf[last + ROW_V], buf[last + ROW_VD]
    st = path
    J_star = jnp.min(V)
    feasible = st.last_step == steps - 1
    d_feasible = st.d_last_step == steps - 1
    _, s_end = pose_at(jnp.asarray(steps - 1, jnp.int32))

    def progress(last):
        # The metrics' progress: s at the last step done over s at the end (1 for a still path).
        _, s_last = pose_at(jnp.maximum(last, 0))
        prog = jnp.where(s_end > 0, s_last / jnp.where(s_end > 0, s_end, 1), 1.0)
        return jnp.where(last >= 0, jnp.clip(prog, 0, 1), 0.0).astype(dtype)

    summary = OracleSummary(
        feasible=feasible, progress=progress(st.last_step),
        J_star=jnp.where(feasible, J_star, jnp.inf).astype(dtype),
        blocking=jnp.where(feasible, BLOCK_NONE, _blocking(buf, rnd, path, settings, drive, h, n, dt, **kw)),
        blocking_step=jnp.where(feasible, -1, st.blocking_step),
        last_step=st.last_step, cells_evaluated=st.work,
        drive_feasible=d_feasible, drive_progress=progress(st.d_last_step),
        drive_J_star=jnp.where(d_feasible, jnp.min(VD), jnp.inf).astype(dtype),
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
