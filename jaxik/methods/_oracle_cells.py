"""The feasibility oracle's kernel: one path's forward DP over its alive band, on one
buffer (the definition, the rounds and the API: :mod:`jaxik.methods._oracle_dp`).

A step's cost is mostly XLA CPU's per-kernel dispatch, not arithmetic (profile:
benchmarks/README.md, "The oracle"): so the probes (IK and indicators) of AHEAD steps
are computed together over the cells those steps can reach (:func:`_probe_ahead`),
and each step then only reads them (:func:`_step`), in blocks over its alive band.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Int

from jaxik.core._indicators import indicators
from jaxik.core._kinematics import ik_joints
from jaxik.core._params import Settings
from jaxik.core._program import Pose
from jaxik.engine._metrics import DRIVE_SLACK


# ---------------------------------------------------------------- the cells of a block
def _rows(op, xs):
    """``op`` folded over a sequence (the 6 joints' (B,) rows), elementwise (exact for and,
    or and max in any order): the same as a reduction over a (6, B) array was, on XLA CPU,
    a loop of its own into which the whole IK was fused (found by this kernel's author)."""
    out = xs[0]
    for x in xs[1:]:
        out = op(out, x)
    return out


def _probe_cells(pose: Pose, q7, arm, gen):
    """:func:`jaxik.core._program.probe` at each base position of ``q7`` (B,), joints-major:
    ``(q (6, B), reachable (B,), J (B,))``: ``ik`` is ``ik_joints`` then NaN where
    unreachable, ``indicators`` runs unbatched on the (6, B) joints, and ``combine``'s max
    over the enabled indicators is folded row by row (a max is exact in any order), so the
    formulas are probe's, without the (B, 6) stack whose size-6 minor axis XLA does not
    vectorize. The numbers are probe's up to the last bits (XLA CPU rounds the IK
    differently in different fusions: tests/test_oracle.py, the NumPy DP)."""
    qs, ok = jax.vmap(ik_joints, in_axes=(None, None, None, 0, None))(pose.r, pose.a, pose.b, q7, arm)
    q = tuple(jnp.where(ok, x, jnp.nan) for x in qs)
    J = indicators(jnp.stack(q), pose.r, pose.a, q7, arm)
    Jt = _rows(jnp.maximum, [jnp.where(gen.indicators[i], J[i], -jnp.inf) for i in range(6)])
    return q, ok, jnp.where(ok, Jt, jnp.inf)


# The DP's whole state is one (ROWS, P) array, ``buf``: two value tables (the step before,
# read, and the step being computed, written: in turn) and the probes of the round's
# AHEAD steps. One array threaded through every loop, each of which updates it in place:
# a table that one loop only reads and a later one updates is copied by XLA CPU at every
# loop entry, and a 1-D dynamic slice fused into its consumer became a scalar loop, so a
# block reads its window as one 2-D slice (both seen in this kernel's XLA CPU profiles).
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
# Cells x steps of one probe kernel: XLA CPU splits a large kernel over threads, which
# costs more than it saves when both cores already run a device each (the value was
# chosen among variants by this kernel's author; benchmarks/README.md, "The oracle").
PROBE_CELLS = 384
PROBE_BLOCK = max(1, PROBE_CELLS // AHEAD)  # cells of a probe block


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
    and, on the right, ``m`` and room for a block (a step's or the probes') starting at
    the last cell."""
    return 2 * half + 1 + max(block, PROBE_BLOCK) + 2 * refine


class _Drive(NamedTuple):
    """A row's drive limits as the DP reads them, computed once per path: a scalar computed
    inside the loop is fused into every cell's computation."""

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
    the cost of dispatching its kernels), each block of them stored one iteration
    later from the loop's carry: XLA CPU fuses a value into every consumer of it within
    an iteration (the IK into each stored row)."""
    m, S = refine, AHEAD
    B = PROBE_BLOCK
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
    """How far the furthest candidate got at a dead path's death step (step t of round
    ``rnd``, the last round: its table and probes are still in ``buf``), its candidates'
    blocks again: ``(tier, joint)``, tier 0 reach .. 3 q7 limit (-1: no candidate, or the
    path did not die), joint the one nearest to its limit among those stopped by one."""
    m, B = refine, block
    iota = jnp.arange(B, dtype=jnp.int32)
    rows = functools.partial(jnp.asarray, dtype=jnp.int32)
    k = path.blocking_step
    t = jnp.mod(k, AHEAD)
    src = jnp.where(jnp.mod(t, 2) == 0, TABLE[1], TABLE[0]).astype(jnp.int32)  # an even step reads TABLE[1]
    first, last = _range(rnd, t, half, refine)

    def one(b, acc):
        s = first + b * B
        W = jax.lax.dynamic_slice(buf, (src, s), (TABLE_ROWS, B + 2 * m))
        pb = jax.lax.dynamic_slice(buf, (PROBES + t * PROBE_ROWS, s + m), (PROBE_ROWS, B))
        return _diagnose(_cells(W, pb, s + iota - half, k, settings, drive, h, n, dt, m)[2], acc)

    tier, _, joint = jax.lax.fori_loop(0, jnp.where(k >= 0, (last - first + B) // B, 0), one,
                                       (rows(-1), jnp.asarray(jnp.inf, buf.dtype), rows(0)))
    return tier, joint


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
